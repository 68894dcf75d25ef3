"""Study grids: the cells of a study file, each a validated run config.

A study file (:mod:`riskdr_core.experiment.study_file`) has every key of a run config (the
*base* experiment) and a ``[study]`` table that says which fields to sweep and over which
seeds::

    [episode]
    seconds = 7.0

    [study]
    description = "Fig. 2: R x risk operator"
    seeds = 20                      # seeds 1..20, or an explicit list [3, 7, 11]
    figure_domains = [0, 16, 64]    # R values shown in fig2b (default: up to three)
    [study.grid]                    # dotted RunConfig paths -> values; cartesian product
    "episode.domains" = [0, 4, 16, 32, 64]
    "risk.name" = ["mean", "max", "min"]

Grid paths are any field of a run config (``planner.samples``, ``algorithm.config.sigma``,
``risk.config.alpha``, ``task.name``, ...). A path that names a whole plugin (``risk``,
``algorithm``, ``task``, ``backend``, ``sampler``) takes plugin specs: a name, a table
``{name = "cvar", config = {alpha = 0.2}}`` or the shorthand ``"cvar:alpha=0.2,tail=lower"``.
A path may reach into a table of named entries the base defines (``mismatch.friction.value``).

Rules:

* ``X.name`` axes apply first; giving a plugin another name than the base's drops the base's
  ``X.config`` (it belonged to the other plugin): the new plugin starts from its defaults,
  plus any ``X.config.*`` axis.
* In a value list that holds floats, integers become floats (``[0.5, 1]`` sweeps 0.5 and
  1.0), so cells that differ only in that float share one compiled episode.
* The base ``seed`` is replaced by ``study.seeds``; ``seed`` cannot be a grid axis.

Every cell is validated as a run config, with its plugins' own configs and planner/episode
sizes, before anything runs; errors name the cell and the field. :func:`plan_study` does
it once and returns a :class:`StudyPlan` (the study, its cells, how they run) that is
passed down.
"""

from __future__ import annotations

import difflib
import functools
import hashlib
import json
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ValidationError

from riskdr_core.errors import ConfigError, RiskdrError
from riskdr_core.experiment.config import (
    PLUGIN_GROUPS,
    ExecutionConfig,
    PluginRef,
    RunConfig,
)
from riskdr_core.experiment.presets import (
    PRESET_GROUP,
    list_presets,
    load_preset,
    preset_names,
    preset_path,
)
from riskdr_core.experiment.resolve import PluginCache, resolve
from riskdr_core.experiment.study_file import (
    MAX_SEEDS,
    StudyConfig,
    StudySpec,
    check_entries,
    entry_model,
    load_study,
    normalize_values,
    overlaps,
    plugin_field,
)
from riskdr_core.validation import format_errors, format_plugin_spec, parse_plugin_spec

DOMAINS_AXIS = "episode.domains"


# ------------------------------------------------------------------------------ cells
@dataclass(frozen=True)
class Cell:
    """One grid point: a resolved run config run for every seed of the study.

    Attributes:
      id: ``<readable name>-<hash>``, stable as long as the resolved config is unchanged.
      name: the readable part (``R16-max``).
      hash: sha256 prefix of the resolved config without its seed.
      values: grid path -> value of this cell (plugin specs as ``{name, config}`` dicts).
      labels: grid path -> short display label.
      config: the resolved run config (its ``seed`` is the study's first seed).
    """

    id: str
    name: str
    hash: str
    values: dict[str, Any]
    labels: dict[str, str]
    config: RunConfig = field(compare=False)

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, "hash": self.hash, "values": self.values,
                "labels": self.labels, "config": self.config.model_dump(mode="json")}


HASH_NEUTRAL: tuple[tuple[str, ...], ...] = (
    ("planner", "shard_rollouts"), ("episode", "mode"), ("episode", "latency"),
    ("episode", "latency_jitter"), ("episode", "observers"), ("episode", "true_model"),
    ("mismatch",))
"""Paths (``(table, key)`` or a top-level ``(key,)``) of the run options added after riskdr
0.2.0 that :func:`config_hash` leaves out while they are at their defaults."""


@functools.cache
def _neutral_defaults() -> tuple[tuple[tuple[str, ...], Any], ...]:
    """The JSON default of each :data:`HASH_NEUTRAL` path, from the config models."""
    out = []
    for path in HASH_NEUTRAL:
        value = RunConfig.model_fields[path[0]].get_default(call_default_factory=True)
        if isinstance(value, BaseModel):
            value = value.model_dump(mode="json")
        for part in path[1:]:
            value = value[part]
        out.append((path, value))
    return tuple(out)


def config_hash(cfg: RunConfig) -> str:
    """A stable hash of a resolved run config, ignoring its seed."""
    d = cfg.model_dump(mode="json")
    d.pop("seed", None)
    # options added after 0.2.0 leave the hash (and so the cell ids of results computed
    # before they existed) unchanged while at their defaults
    for path, default in _neutral_defaults():
        table = d
        for part in path[:-1]:
            table = table[part]
        if table.get(path[-1], default) == default:
            table.pop(path[-1], None)
    text = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:10]


# ------------------------------------------------------------------------- grid paths
def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            m = _model_in(arg)
            if m is not None:
                return m
    return None


def _all_paths(model: type[BaseModel] = RunConfig, prefix: str = "") -> list[str]:
    out = []
    for name, info in model.model_fields.items():
        path = prefix + name
        sub = _model_in(info.annotation)
        if sub is not None:
            out.append(path)
            out.extend(_all_paths(sub, path + "."))
        else:
            out.append(path)
    return out


def check_path(path: str) -> None:
    """Raise :class:`ConfigError` unless ``path`` is a RunConfig field (or a plugin option)."""
    if path == "seed":
        raise ConfigError("study.grid: 'seed' cannot be a grid axis; set study.seeds instead")
    parts = path.split(".")
    model: type[BaseModel] = RunConfig
    i = -1
    while i + 1 < len(parts):
        i += 1
        part = parts[i]
        fields = model.model_fields
        if part not in fields:
            close = difflib.get_close_matches(path, _all_paths(), n=1) or [
                ".".join([*parts[:i], c]) for c in difflib.get_close_matches(part, fields, n=1)]
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"study.grid: unknown grid field {path!r}{hint}; grid fields "
                              "are dotted RunConfig paths such as 'episode.domains', "
                              "'risk.name' or 'risk.config.alpha'")
        if model is PluginRef and part == "config":
            return  # plugin options: checked per cell against the plugin's own config model
        sub = _model_in(fields[part].annotation)
        entry = entry_model(fields[part].annotation) if sub is None else None
        if entry is not None and i + 1 < len(parts):  # a table of named entries
            i += 1  # parts[i] names the entry (``mismatch.friction``): checked per study
            if i == len(parts) - 1:
                return
            sub = entry
        if sub is None:
            if i != len(parts) - 1:
                raise ConfigError(f"study.grid: {'.'.join(parts[:i + 1])!r} is a value, not "
                                  f"a table, in grid field {path!r}")
            return
        model = sub


_LABELS = {"episode.domains": "R{}", "planner.samples": "K{}", "planner.horizon": "T{}",
           "planner.knots": "n{}", "episode.seconds": "{}s", "planner.iterations": "it{}"}


def value_label(path: str, value: Any) -> str:
    """A short display label of one grid value (``R16``, ``max``, ``alpha0.1``)."""
    if plugin_field(path):
        return format_plugin_spec(value)
    if path in _LABELS:
        return _LABELS[path].format(value)
    parts = path.split(".")
    if len(parts) == 3 and parts[0] == "mismatch" and isinstance(value, int | float):
        return f"{parts[1]}{value:g}" if parts[2] == "value" else f"{parts[1]}-{parts[2]}{value}"
    if path.endswith(".name"):
        return str(value)
    if isinstance(value, str | int | float | bool):
        return f"{path.rsplit('.', 1)[-1]}{value}"
    return f"{path.rsplit('.', 1)[-1]}{json.dumps(value, sort_keys=True)}"


def _slug(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._-")
    return s[:60] or "cell"


def _set(data: dict[str, Any], path: str, value: Any) -> None:
    keys = path.split(".")
    node = data
    for k in keys[:-1]:
        nxt = node.get(k)
        if not isinstance(nxt, dict):
            nxt = node[k] = {}
        node = nxt
    node[keys[-1]] = json.loads(json.dumps(value))


def _apply(base: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """Set grid values on a copy of ``base``: whole plugins, then plugin names, then the rest."""
    data = json.loads(json.dumps(base))

    def rank(path: str) -> int:
        if path in PLUGIN_GROUPS:
            return 0
        if path.endswith(".name") and path.rsplit(".", 1)[0] in PLUGIN_GROUPS:
            return 1
        return 2

    for path, value in sorted(values.items(), key=lambda kv: rank(kv[0])):
        if rank(path) == 1:  # a new plugin name drops the other plugin's options
            ref = path.rsplit(".", 1)[0]
            if not isinstance(data.get(ref), dict) or data[ref].get("name") != value:
                data[ref] = {"name": value, "config": {}}
                continue
        _set(data, path, value)
    return data


# ------------------------------------------------------------------------- validation
def check_axes(paths: list[str]) -> None:
    """Refuse grid axes that set the same field twice (``risk`` and ``risk.name``)."""
    for i, a in enumerate(paths):
        for b in paths[i + 1:]:
            if overlaps(a, b):
                outer, inner = sorted((a, b), key=len)
                raise ConfigError(
                    f"study.grid: axes {a!r} and {b!r} overlap (both set {inner!r}); keep "
                    f"one, e.g. put the options into the {outer!r} values "
                    "('cvar:alpha=0.2' for a plugin axis)")


def expand(study: StudyConfig, *, check_plugins: bool = True,
           cache: PluginCache | None = None) -> list[Cell]:
    """The grid's cells (cartesian product in axis order), each validated.

    Each cell's config is validated by the run config model; with ``check_plugins`` it is
    also resolved (:func:`~riskdr_core.experiment.resolve.resolve`: its plugins loaded
    through ``cache``, each distinct one once, and their checks run).

    Raises:
      ConfigError: naming the cell (its grid values) and the bad field.
    """
    cache = cache if cache is not None else PluginCache()
    axes = study.axes()
    for path, _ in axes:
        check_path(path)
    check_axes([p for p, _ in axes])
    check_entries(study.base, [p for p, _ in axes])
    for path, values in axes:
        if not values:
            raise ConfigError(f"study.grid.{path!r}: empty list of values (give at least one)")
        labels = [json.dumps(v, sort_keys=True) for v in values]
        dup = sorted({v for v in labels if labels.count(v) > 1})
        if dup:
            raise ConfigError(f"study.grid.{path!r}: duplicate values {', '.join(dup)}")
    base = study.base.model_dump(mode="json")
    base["seed"] = study.seed_list()[0]
    cells: list[Cell] = []
    seen: dict[str, str] = {}
    for i, values in enumerate(study.cell_values()):
        labels = {path: value_label(path, v) for path, v in values.items()}
        name = _slug("-".join(labels.values())) if labels else "base"
        where = (f"grid cell #{i + 1} ({', '.join(f'{p}={labels[p]}' for p in values)})"
                 if values else "the base config")
        try:
            cfg = RunConfig.model_validate(_apply(base, values))
        except ValidationError as exc:
            raise ConfigError(format_errors(exc, f"{where}", RunConfig)) from None
        if check_plugins:
            try:
                resolve(cfg, cache=cache)
            except RiskdrError as exc:
                raise ConfigError(f"{where}: {exc}") from None
        h = config_hash(cfg)
        if h in seen:
            raise ConfigError(f"{where} resolves to the same config as cell {seen[h]!r}; "
                              "remove the duplicate grid value")
        cell = Cell(id=f"{name}-{h}", name=name, hash=h, values=values, labels=labels,
                    config=cfg)
        seen[h] = cell.id
        cells.append(cell)
    _check_figure_domains(study, cells)
    return cells


def _check_figure_domains(study: StudyConfig, cells: list[Cell]) -> None:
    fd = study.study.figure_domains
    if not fd:
        return
    have = sorted({c.config.episode.domains for c in cells})
    bad = [r for r in fd if r not in have]
    if bad:
        keep = [r for r in fd if r in have] or have[:3]
        raise ConfigError(f"study.figure_domains: {bad} not among the study's R values "
                          f"(episode.domains = {have}); pick among them, e.g. "
                          f"--set 'study.figure_domains={keep}'")


# ------------------------------------------------------------------------------ the plan
@dataclass(frozen=True, eq=False)
class StudyPlan:
    """A study resolved once: its config, its validated cells and how they run.

    Attributes:
      config: the study config (its identity, axes, seeds and figure options).
      cells: every cell of the grid, in grid order, each resolved once.
      execution: how the cells are batched and where they run (the study file's keys, or
        what ``riskdr study``'s flags made of them).
      cache: the plugins the cells were resolved with (reused by who runs them here).
    """

    config: StudyConfig
    cells: tuple[Cell, ...]
    execution: ExecutionConfig
    cache: PluginCache = field(repr=False)

    @property
    def seeds(self) -> list[int]:
        """The trial seeds of every cell."""
        return self.config.seed_list()


def plan_study(study: StudyConfig, execution: ExecutionConfig | None = None) -> StudyPlan:
    """Expand and resolve ``study`` once (:func:`expand`); ``execution`` replaces the study
    file's execution keys (default: ``study.execution``).

    Raises:
      ConfigError: naming the cell and the bad field.
    """
    cache = PluginCache()
    cells = tuple(expand(study, cache=cache))
    return StudyPlan(study, cells, execution if execution is not None else study.execution,
                     cache)


__all__ = ["DOMAINS_AXIS", "MAX_SEEDS", "PLUGIN_GROUPS", "PRESET_GROUP", "Cell",
           "StudyConfig", "StudyPlan", "StudySpec", "check_axes", "check_path",
           "config_hash", "expand", "format_plugin_spec", "list_presets", "load_preset",
           "load_study", "normalize_values", "overlaps", "parse_plugin_spec", "plan_study",
           "plugin_field", "preset_names", "preset_path", "value_label"]
