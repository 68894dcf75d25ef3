"""Declarative domain randomization over any MuJoCo model field: the rule schema.

A sampler config is an ordered list of **rules**; each rule draws numbers from one
distribution and writes them into (part of) one float field of the ``mjx.Model`` /
``MjModel``, optionally scaling coupled fields by the same factor::

    [[rules]]                      # TOML; YAML / JSON / Python dicts work the same way
    field = "pair_friction"        # any 1-D or 2-D float model field
    rows = ["bar_floor", 1]        # first-axis entries: ints or object names (default: all)
    cols = [0, 1]                  # second-axis entries of 2-D fields (default: all)
    mode = "set"                   # "set": u ; "scale": current * u ; "add": current + u
    low = 0.5                      # dist = "uniform" (default): U(low, high)
    high = 1.5
    per = "row"                    # one u per "element", per "row" (shared by its cols),
                                   # or one per "field" (shared by all selected entries)

    [[rules]]
    field = "body_mass"
    mode = "scale"
    dist = "loguniform"            # exp U(log low, log high), 0 < low <= high
    low = 0.5
    high = 2.0
    also_scale = [{ field = "body_inertia" }]   # same per-row factor (fixed geometry)

    [[rules]]
    field = "dof_damping"
    dist = "normal"                # mean + std * N(0, 1), optionally clipped
    mean = 0.1
    std = 0.02
    clip = [0.0, inf]

Semantics:

* Draws are independent per domain (and per element / row as ``per`` says); rule ``i``
  uses ``jax.random.fold_in(key, i)``, so the same key gives the same domains.
* Rules apply in order to a running copy of each field, starting from the nominal value;
  a later rule on the same entries overrides (``set``) or composes (``scale``, ``add``).
* ``scale`` of a zero entry stays zero (e.g. the world body's mass).
* ``also_scale`` multiplies the selected ``cols`` (default all) of the *same rows* of
  other fields by the rule's per-row factor: ``u`` for ``scale`` (needs ``per`` of ``"row"``
  or ``"field"``, or a single selected entry per row); for ``set`` and ``add`` the implied
  factor ``new / current`` of the rule's single entry per row (1-D field or one col), and 1
  where the current value is 0. So a mass change of factor ``s`` scales the inertia by
  ``s`` (the consistent change for fixed geometry), and a servo's ``biasprm[2] = -kv``
  follows ``gainprm[0] = kv``.
* Names in ``rows`` are resolved with the model's name table of the field's object type
  (``pair_*`` → pairs, ``body_*`` → bodies, ``geom_*`` → geoms, ``actuator_*``, ``jnt_*``,
  ...).
* ``theta`` holds exactly the fields a rule (or ``also_scale``) touches, each with shape
  ``(num, *field.shape)``; untouched entries of those fields keep their nominal values.
* Fields, rows, cols and couplings are checked against the model when the sampler first
  runs on it; a mismatch raises :class:`riskdr_core.ConfigError` naming ``rules[i]``.

The rules engine is core API: :func:`riskdr_core.rules_sampler` makes a task's sampler of
rules (:mod:`riskdr_core.spc.task_sampler`), :func:`riskdr_core.sample_rules` draws them
(:mod:`riskdr_core.spc.dr_sample`); the ``riskdr.samplers: uniform`` plugin is a thin
plugin over it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from riskdr_core.errors import ConfigError
from riskdr_core.validation import format_errors

Dist = Literal["uniform", "loguniform", "normal"]
Mode = Literal["set", "scale", "add"]
Per = Literal["element", "row", "field"]


class Coupled(BaseModel):
    """A field scaled by the same per-row factor as its rule (e.g. inertia with mass)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    field: str = Field(description="model field to scale along (same rows as the rule)")
    cols: tuple[int, ...] | None = Field(
        None, min_length=1, description="second-axis entries (default: all)")


class Rule(BaseModel):
    """One randomization rule: a draw ``u ~ dist`` written into part of one model field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    field: str = Field(description="mjx.Model / MjModel float field name, e.g. 'pair_friction'")
    rows: tuple[int | str, ...] | None = Field(
        None, min_length=1, description="first-axis entries: indices or names (default: all)")
    cols: tuple[int, ...] | None = Field(
        None, min_length=1, description="second-axis entries of 2-D fields (default: all)")
    mode: Mode = Field(
        "set", description="'set': value = u; 'scale': value = current * u; "
                           "'add': value = current + u")
    dist: Dist = Field(
        "uniform", description="'uniform' U(low, high), 'loguniform' exp U(log low, log high), "
                               "'normal' N(mean, std²) optionally clipped")
    low: float | None = Field(None, description="lower bound (uniform, loguniform)")
    high: float | None = Field(None, description="upper bound (uniform, loguniform)")
    mean: float | None = Field(None, description="mean (normal)")
    std: float | None = Field(None, ge=0.0, description="standard deviation (normal)")
    clip: tuple[float, float] | None = Field(
        None, description="[min, max] the normal draw is clipped to (±inf allowed)")
    per: Per = Field(
        "row", description="independent draw per element, per row (shared by the row's "
                           "selected cols) or one per field")
    also_scale: tuple[Coupled, ...] = Field(
        (), description="fields scaled by the rule's per-row factor: u for 'scale', the "
                        "implied new/current ratio for 'set' and 'add'")

    @field_validator("low", "high", "mean", "std")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @field_validator("clip")
    @classmethod
    def _clip(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and (math.isnan(v[0]) or math.isnan(v[1]) or v[1] < v[0]):
            raise ValueError("must be [min, max] with min <= max (±inf allowed)")
        return v

    @model_validator(mode="after")
    def _check(self) -> Rule:
        given = {k for k in ("low", "high", "mean", "std", "clip") if getattr(self, k) is not None}
        needed = {"normal": {"mean", "std"}}.get(self.dist, {"low", "high"})
        allowed = needed | ({"clip"} if self.dist == "normal" else set())
        if needed - given:
            raise ValueError(f"{self.field}: dist {self.dist!r} needs "
                             f"{' and '.join(sorted(needed - given))}")
        if given - allowed:
            extra = ", ".join(sorted(given - allowed))
            raise ValueError(f"{self.field}: dist {self.dist!r} takes "
                             f"{', '.join(sorted(allowed))}, not {extra}")
        if self.dist != "normal":
            if self.high < self.low:
                raise ValueError(f"{self.field}: high ({self.high}) < low ({self.low})")
            if self.dist == "loguniform" and self.low <= 0:
                raise ValueError(f"{self.field}: loguniform needs 0 < low (got {self.low})")
        names = [c.field for c in self.also_scale]
        if self.field in names or len(set(names)) != len(names):
            raise ValueError(f"{self.field}: also_scale fields must be distinct from each "
                             "other and from the rule's field")
        return self

    def describe_dist(self) -> str:
        """The distribution in words, e.g. ``U(0.5, 1.5)`` or ``N(1, 0.1²) clipped to [0, 2]``."""
        if self.dist == "uniform":
            return f"U({self.low:g}, {self.high:g})"
        if self.dist == "loguniform":
            return f"logU({self.low:g}, {self.high:g})"
        text = f"N({self.mean:g}, {self.std:g}²)"
        if self.clip is not None:
            text += f" clipped to [{self.clip[0]:g}, {self.clip[1]:g}]"
        return text

    def describe(self) -> str:
        """One line: what the rule writes where and how often it draws."""
        sel = []
        if self.rows is not None:
            sel.append("rows " + ", ".join(map(str, self.rows)))
        if self.cols is not None:
            sel.append("cols " + ", ".join(map(str, self.cols)))
        where = f"{self.field}[{'; '.join(sel) or 'all'}]"
        op = {"set": "=", "scale": "*=", "add": "+="}[self.mode]
        per = {"element": "independent per element", "row": "one draw per row",
               "field": "one draw shared by all entries"}[self.per]
        text = f"{where} {op} {self.describe_dist()}, {per}"
        for c in self.also_scale:
            cols = "all cols" if c.cols is None else "cols " + ", ".join(map(str, c.cols))
            text += f"; {c.field}[same rows, {cols}] scaled by the same factor"
        return text


class _Rules(BaseModel):
    """Rules as a sampler's config holds them (for their one-line errors)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rules: tuple[Rule, ...] = ()


def parse_rules(rules: Sequence[Rule | Mapping[str, Any]], where: str = "rules"
                ) -> tuple[Rule, ...]:
    """Typed rules from rules or mappings of the :class:`Rule` schema.

    Raises:
      ConfigError: one line naming ``rules.<i>`` and the bad key (``where`` leads it).
    """
    items = [r if isinstance(r, Rule) else dict(r) for r in rules]
    try:
        return _Rules.model_validate({"rules": items}).rules
    except ValidationError as exc:
        raise ConfigError(format_errors(exc, where, _Rules)) from None
