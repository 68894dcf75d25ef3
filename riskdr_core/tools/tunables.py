"""The traced params of a run a user may change live, named and bounded by the plugins'
declared configs (:func:`tunables`), and the static sizes that recompile
(:func:`static_sizes`). :mod:`riskdr_core.tools.tuning` applies and records changes."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from riskdr_core import registry
from riskdr_core.errors import ConfigError
from riskdr_core.experiment.config import RunConfig
from riskdr_core.experiment.resolve import ResolvedRun
from riskdr_core.spc.planner import PlannerParams

_GROUPS = {"risk": "risk", "spc": "spc", "task": "tasks"}
"""PlannerParams fields that hold plugin params -> the plugin's registry group."""


@dataclass(frozen=True)
class Tunable:
    """One traced scalar param a user may change while the episode runs.

    Attributes:
      path: ``risk.<leaf>`` (the *active* risk operator's params), ``spc.<leaf path>``
        (``spc.sigma``, ``spc.weight.temperature``, ``spc.tx.learning_rate``) or
        ``task.<leaf path>``: the leaf's path in :class:`PlannerParams`, dot-joined.
      group: ``"risk"``, ``"spc"`` or ``"task"``.
      plugin: ``"risk:cvar"``, ``"spc:mppi"``, ``"task:pusht"``.
      value: the current value.
      low, high: the bounds the plugin's config field declares (None: unbounded), and
        whether each is exclusive (``gt``/``lt``) or inclusive (``ge``/``le``).
      description: the config field's description.
      dtype: the leaf's dtype (a value is checked as the leaf will hold it).
      leaf: the leaf's ``jax.tree_util.keystr`` in the params (internal address).
    """

    path: str
    group: str
    plugin: str
    value: float
    low: float | None = None
    high: float | None = None
    low_exclusive: bool = False
    high_exclusive: bool = False
    description: str = ""
    dtype: str = "float32"
    leaf: str = ""

    def allowed(self) -> str:
        """The allowed range as an interval: ``(0, 1]``, ``[0, inf)``."""
        lo = "(-inf" if self.low is None else f"{'(' if self.low_exclusive else '['}{self.low:g}"
        hi = "inf)" if self.high is None else f"{self.high:g}{')' if self.high_exclusive else ']'}"
        return f"{lo}, {hi}"

    def _outside(self, x: float) -> bool:
        below = self.low is not None and (x < self.low or (self.low_exclusive and x == self.low))
        above = self.high is not None and (x > self.high
                                           or (self.high_exclusive and x == self.high))
        return below or above

    def check(self, value: Any) -> float:
        """``value`` as a float, if the plugin's config allows it (as given and as the
        leaf's dtype rounds it).

        Raises:
          ConfigError: not a finite number, or outside :meth:`allowed` (one line, naming
            the path, the plugin and the range).
        """
        where = f"{self.path}={value!r}"
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ConfigError(f"{where}: a number is needed; {self.plugin} allows "
                              f"{self.allowed()}")
        v = float(value)
        with np.errstate(over="ignore"):
            held = float(np.asarray(v, self.dtype))
        if not (math.isfinite(v) and math.isfinite(held)):
            raise ConfigError(f"{where}: a finite {self.dtype} number is needed; "
                              f"{self.plugin} allows {self.allowed()}")
        for x in (v, held):
            if self._outside(x):
                rounded = f" ({self.dtype} holds it as {held!r})" if x != v else ""
                raise ConfigError(f"{where} is out of range{rounded}: {self.plugin} allows "
                                  f"{self.allowed()}")
        return v


@dataclass(frozen=True)
class StaticSize:
    """A size that changes array shapes: changing it recompiles (not a :class:`Tunable`)."""

    path: str
    value: float
    description: str


def static_sizes(cfg: RunConfig) -> list[StaticSize]:
    """K (``planner.samples``), R (``episode.domains``) and ``planner.horizon`` of ``cfg``:
    static, so changing one recompiles (a new run, not a live change)."""
    note = "static: changing it recompiles"
    return [StaticSize("planner.samples", cfg.planner.samples, f"K sampled tapes; {note}"),
            StaticSize("episode.domains", cfg.episode.domains,
                       f"R randomized domains; {note}"),
            StaticSize("planner.horizon", cfg.planner.horizon,
                       f"planning horizon T [s]; {note}")]


def _number_schema(prop: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The numeric branch of a field's JSON schema (``float``, ``float | None``), or None."""
    if prop.get("type") in ("number", "integer"):
        return prop
    for branch in prop.get("anyOf", ()):
        if isinstance(branch, Mapping) and branch.get("type") in ("number", "integer"):
            return {**branch, "description": prop.get("description", "")}
    return None


def _config_fields(group: str, name: str) -> tuple[dict[str, Mapping[str, Any]], str | None]:
    """The numeric fields of a plugin's config, from its JSON schema (name -> schema), and
    why there are none where its schema cannot be read.

    A plugin whose config has no JSON schema declares nothing: its leaves are left out,
    the run itself is not affected, and the reason names the plugin.
    """
    try:
        model = registry.config_model(group, name)
    except Exception:  # not a registered plugin (an operator object passed in): no fields
        return {}, None
    try:
        schema = model.model_json_schema()
    except Exception as exc:  # a plugin's own code: any failure is its own
        first = (str(exc).strip().splitlines() or [""])[0]
        return {}, (f"{registry.plugin_label(group, name)}: its params are not tunable (reading "
                    f"its config's JSON schema failed: {type(exc).__name__}: {first})")
    props = schema.get("properties", {}) if isinstance(schema, Mapping) else {}
    out = {}
    for field, prop in props.items():
        num = _number_schema(prop) if isinstance(prop, Mapping) else None
        if num is not None:
            out[field] = num
    return out, None


def _tunable(group: str, plugin: str, path: str, leaf_key: str, name: str, value: Any,
             fields: Mapping[str, Mapping[str, Any]]) -> Tunable | None:
    if np.shape(value) != () or not np.issubdtype(np.asarray(value).dtype, np.floating):
        return None  # non-scalar or non-float leaves are not tunable
    prop = fields.get(name)
    if prop is None:
        return None
    lo_x, hi_x = prop.get("exclusiveMinimum"), prop.get("exclusiveMaximum")
    lo = lo_x if lo_x is not None else prop.get("minimum")
    hi = hi_x if hi_x is not None else prop.get("maximum")
    return Tunable(path=path, group=group, plugin=plugin, value=held_value(value),
                   low=None if lo is None else float(lo), high=None if hi is None else float(hi),
                   low_exclusive=lo_x is not None, high_exclusive=hi_x is not None,
                   description=str(prop.get("description", "")),
                   dtype=str(np.asarray(value).dtype), leaf=leaf_key)


def held_value(leaf: Any) -> float:
    """A scalar leaf's value as the shortest float that its dtype holds the same (a float32
    ``0.4`` reads ``0.4``, not ``0.4000000059604645``)."""
    x = np.asarray(leaf)
    return float(str(x.dtype.type(x)))


def _key_name(key: Any) -> str:
    if isinstance(key, jax.tree_util.DictKey):
        return str(key.key)
    if isinstance(key, jax.tree_util.GetAttrKey):
        return key.name
    if isinstance(key, jax.tree_util.SequenceKey):
        return str(key.idx)
    return str(key)


def tunables(cfg: RunConfig, params: PlannerParams, comps: ResolvedRun | None = None,
             *, notes: list[str] | None = None) -> list[Tunable]:
    """The traced params of a run that a user may change live, in params order.

    A leaf of ``params.risk[params.risk_index]`` (the active operator), ``params.spc`` or
    ``params.task`` is tunable when it is a float scalar and the plugin's config declares a
    numeric field of the leaf's name (``spc.tx.learning_rate`` -> the algorithm's
    ``learning_rate``): its bounds (``gt``/``ge``/``lt``/``le``) and description come from
    that field's JSON schema, the declared contract of the plugin. Leaves no field declares
    are left out rather than shown unbounded: such a leaf may encode a choice (``cvar``'s
    ``sign`` is its ``tail``, ``upper`` or ``lower``; no value between means anything), and
    no bound the plugin was validated for is known. Non-scalar leaves (vectors of targets)
    are left out too. The static sizes are :func:`static_sizes`.

    Args:
      cfg: the run config (names the plugins).
      params: the planner params the run starts from (``Planner.default_params()``).
      comps: the resolved run; with a risk bank of several operators it names the active
        one (else ``cfg.risk``).
      notes: if given, gets one line per plugin whose params are left out because its
        config's JSON schema cannot be read (naming the plugin and the error).
    """
    index = int(np.asarray(params.risk_index))
    refs = {"risk": cfg.risk.name, "spc": cfg.algorithm.name, "task": cfg.task.name}
    if comps is not None and len(comps.risks) > 1:
        refs["risk"] = comps.risks[index].name
    fields = {}
    for group, name in refs.items():
        fields[group], problem = _config_fields(_GROUPS[group], name)
        if problem is not None and notes is not None:
            notes.append(problem)
    out = []
    for keypath, value in jax.tree_util.tree_flatten_with_path(params)[0]:
        group = _key_name(keypath[0])
        if group not in _GROUPS:
            continue  # risk_index
        rel = keypath[1:]
        if group == "risk":
            if _key_name(rel[0]) != str(index):
                continue  # an operator of the bank the run does not use
            rel = rel[1:]
        if not rel:
            continue
        path = ".".join([group, *(_key_name(k) for k in rel)])
        t = _tunable(group, f"{group}:{refs[group]}", path,
                     jax.tree_util.keystr(keypath), _key_name(rel[-1]), value, fields[group])
        if t is not None:
            out.append(t)
    return out


__all__ = ["StaticSize", "Tunable", "held_value", "static_sizes", "tunables"]
