"""Model mismatch beyond the randomization: named changes of every seed's true model.

Each seed's true model θ* is drawn as today (the sampler's ``sample_true``, else one more
draw of its ``sample``, from a key of its own, so it is never one of the planner's
domains). A run config's ``[mismatch]`` tables then scale or set parameters of that draw,
in the order they are written; the planner's domains are unchanged, so the true model can
leave the randomization the planner plans with::

    [mismatch.friction]                # a name of your choice
    field = "geom_friction"            # any 1-D or 2-D float model field
    rows = ["floor", "stem", "bar", "pusher"]   # indices or names (default: all rows)
    cols = [0]                         # second-axis entries of 2-D fields (default: all)
    mode = "scale"                     # "scale": drawn value * value; "set": = value
    value = 2.0

    [mismatch.mass]
    field = "body_mass"
    value = 0.5
    also_scale = [{ field = "body_inertia" }]   # the same factor per row (fixed geometry)

A study sweeps one with the grid axis ``mismatch.<name>.value`` (``docs/study.md``). The
rows, cols and ``also_scale`` rules are the domain-randomization rules'
(:class:`~riskdr_core.spc.dr_rules.Rule`); a scale must be > 0. The values are static:
each distinct mismatch is its own compiled episode (as each ``R`` is).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal

import jax
from pydantic import Field, model_validator

from riskdr_core.errors import ConfigError
from riskdr_core.protocols import DomainSampler
from riskdr_core.spc.dr_rules import Coupled, Rule
from riskdr_core.spc.dr_sample import sample_rules
from riskdr_core.validation import StrictModel

NAME_PATTERN = r"^[A-Za-z_][A-Za-z0-9_-]*$"
"""A mismatch's name: it is a part of the grid path ``mismatch.<name>.value``."""


class Mismatch(StrictModel):
    """One change of every seed's true model (after it is drawn): ``field[rows, cols]``
    scaled by, or set to, ``value``."""

    field: str = Field(description="mjx.Model / MjModel float field, e.g. 'geom_friction'")
    rows: list[int | str] | None = Field(
        None, min_length=1, description="first-axis entries: indices or names (default: all)")
    cols: list[int] | None = Field(
        None, min_length=1, description="second-axis entries of 2-D fields (default: all)")
    mode: Literal["scale", "set"] = Field(
        "scale", description="'scale': the drawn value times `value` (> 0); 'set': `value`")
    value: float = Field(1.0, description="the scale factor or the value set; a grid axis "
                                          "`mismatch.<name>.value` sweeps it")
    also_scale: list[Coupled] = Field(
        default_factory=list,
        description="fields scaled by the same factor per row (e.g. body_inertia with "
                    "body_mass): the value for 'scale', new/current for 'set'")

    @model_validator(mode="after")
    def _positive_scale(self) -> Mismatch:
        if self.mode == "scale" and not self.value > 0:
            raise ValueError(f"value={self.value!r} is a scale of {self.field!r} (mode "
                             "'scale') and must be > 0; use mode = 'set' to set the field "
                             "to a value")
        return self

    def rule(self) -> Rule:
        """The change as a randomization rule whose draw is always ``value``."""
        return Rule(field=self.field, mode=self.mode, dist="uniform", low=self.value,
                    high=self.value, per="field", also_scale=tuple(self.also_scale),
                    rows=None if self.rows is None else tuple(self.rows),
                    cols=None if self.cols is None else tuple(self.cols))

    def describe(self, name: str) -> str:
        """One line, e.g. ``friction: geom_friction[rows floor, stem; cols 0] *= 2``."""
        sel = []
        if self.rows is not None:
            sel.append("rows " + ", ".join(map(str, self.rows)))
        if self.cols is not None:
            sel.append("cols " + ", ".join(map(str, self.cols)))
        op = "*=" if self.mode == "scale" else "="
        text = f"{name}: {self.field}[{'; '.join(sel) or 'all'}] {op} {self.value:g}"
        for c in self.also_scale:
            text += f"; {c.field} scaled alike"
        return text


def apply_mismatch(mismatch: Mapping[str, Mismatch], theta: Mapping[str, Any], model: Any,
                   num: int) -> dict[str, jax.Array]:
    """``theta`` (``{field: (num, *shape)}``, ``num`` drawn true models) with ``mismatch``
    applied in order; a field a change touches that ``theta`` lacks starts from ``model``'s
    nominal value. Jittable.

    Raises:
      ConfigError: a field, row, col or coupling the model does not have (one line naming
        ``mismatch.<name>`` and the key).
    """
    out = dict(theta)
    key = jax.random.PRNGKey(0)  # unused: each change's draw is its constant value
    for name, m in mismatch.items():
        where = f"mismatch.{name}"
        try:
            out.update(sample_rules((m.rule(),), key, model, num, label=where, start=out))
        except ConfigError as exc:
            raise ConfigError(str(exc).replace(f"{where}[0]", where)) from None
    return out


def mismatch_sampler(sampler: DomainSampler, mismatch: Mapping[str, Mismatch]
                     ) -> DomainSampler:
    """``sampler`` with ``mismatch`` applied to every true model it draws
    (``sample_true``); its planner domains (``sample``) are unchanged."""
    if not mismatch:
        return sampler
    changes = dict(mismatch)
    draw = sampler.sample_true or sampler.sample

    def sample_true(key: Any, model: Any, num: int) -> Mapping[str, Any]:
        return apply_mismatch(changes, draw(key, model, num), model, num)

    inner = sampler.describe

    def describe() -> str:
        lines = [inner() if inner is not None else sampler.name,
                 "true model per seed, then (mismatch):"]
        lines += [f"  {m.describe(n)}" for n, m in changes.items()]
        return "\n".join(lines)

    return dataclasses.replace(sampler, sample_true=sample_true, describe=describe)


__all__ = ["NAME_PATTERN", "Mismatch", "apply_mismatch", "mismatch_sampler"]
