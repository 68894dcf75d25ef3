"""Study files: a base :class:`~riskdr_core.experiment.config.RunConfig` plus a ``[study]`` table.

A study file has every key of a run config (the *base* experiment) and a ``[study]`` table
that says which fields to sweep and over which seeds::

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

Rules:

* ``X.name`` axes apply first; giving a plugin another name than the base's drops the base's
  ``X.config`` (it belonged to the other plugin): the new plugin starts from its defaults,
  plus any ``X.config.*`` axis.
* In a value list that holds floats, integers become floats (``[0.5, 1]`` sweeps 0.5 and
  1.0), so cells that differ only in that float share one compiled episode.
* The base ``seed`` is replaced by ``study.seeds``; ``seed`` cannot be a grid axis.

Every cell is validated as a run config, with its plugins' own configs and planner/episode
sizes, before anything runs; errors name the cell and the field.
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
from importlib import resources
from itertools import product
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError

from riskdr_core.errors import ConfigError, RiskdrError
from riskdr_core.experiment import config as cfgmod
from riskdr_core.experiment.config import PluginRef, RunConfig, _Model

PLUGIN_GROUPS = cfgmod.PLUGIN_GROUPS

DOMAINS_AXIS = "episode.domains"
MAX_SEEDS = 1_000_000
"""Most seeds ``study.seeds = S`` may ask for (an explicit list may hold any valid seeds)."""


# ------------------------------------------------------------------------------ schema
class StudySpec(_Model):
    """The ``[study]`` table: what to sweep, over which seeds."""

    description: str = Field("", description="one line shown by `riskdr study --list-presets`")
    seeds: int | list[int] | None = Field(
        None, description="S (seeds 1..S) or an explicit list of seeds >= 1; default: the "
                          "base config's seed")
    grid: dict[str, list[Any]] = Field(
        default_factory=dict,
        description="dotted RunConfig path -> list of values; the study runs the full "
                    "cartesian product, in the order the axes are written")
    figure_domains: list[int] | None = Field(
        None, description="R values (episode.domains) shown as panels of fig2b_position_error "
                          "(default: up to three of the grid's R values)")
    reference: dict[str, Any] | None = Field(
        None, description="grid axis -> value naming each cell's reference for paired.csv: "
                          "the cell with these values and the same values on the other axes "
                          "(default: the first value of the risk axis, if any; {} for none)")
    seed_batch: int | None = Field(
        None, ge=1, description="run at most this many seeds per call (bounds memory; "
                                "default: all seeds of a cell in one vmapped call)")
    cells_per_call: int = Field(
        1, ge=1, description="run up to this many cells of one compiled group in one call "
                             "(Episode.run_cells; fewer sequential steps on a GPU, no gain "
                             "on a CPU); results then match one cell per call only to float "
                             "round-off")
    devices: int | None = Field(
        None, ge=1, description="split each call's seeds over the first N local devices "
                                "(jax.sharding; default: all); results then match one "
                                "device only to float round-off")
    executor: str = Field(
        "local", description="where the study runs: an executor plugin (riskdr.executors: "
                             "local, ray); `riskdr study --executor` overrides it")


class StudyConfig(RunConfig):
    """A study file: the keys of a run config (the base experiment) plus ``[study]``."""

    study: StudySpec = Field(default_factory=StudySpec,
                             description="the grid, seeds and figure options of the study")

    @property
    def base(self) -> RunConfig:
        """The base run config (without the ``[study]`` table)."""
        return RunConfig.model_validate(self.model_dump(exclude={"study"}))

    def seed_list(self) -> list[int]:
        """The trial seeds of every cell."""
        s = self.study.seeds
        if s is None:
            return [self.seed]
        if isinstance(s, int):
            return list(range(1, s + 1))
        return list(s)

    def axes(self) -> list[tuple[str, list[Any]]]:
        """Grid axes ``(path, normalized values)`` in file order."""
        return [(p, normalize_values(p, v)) for p, v in self.study.grid.items()]

    def file_dict(self) -> dict[str, Any]:
        """The study as a file would hold it (JSON-safe); ``load_study`` reads it back."""
        return self.model_dump(mode="json")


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


def config_hash(cfg: RunConfig) -> str:
    """A stable hash of a resolved run config, ignoring its seed."""
    d = cfg.model_dump(mode="json")
    d.pop("seed", None)
    if not d["planner"].get("shard_rollouts"):
        # a device-layout option added after 0.2.0: at its default it leaves the hash, and so
        # the cell ids of results computed before it existed, unchanged
        d["planner"].pop("shard_rollouts", None)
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
    for i, part in enumerate(parts):
        fields = model.model_fields
        if part not in fields:
            close = difflib.get_close_matches(path, _all_paths(), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"study.grid: unknown grid field {path!r}{hint}; grid fields "
                              "are dotted RunConfig paths such as 'episode.domains', "
                              "'risk.name' or 'risk.config.alpha'")
        if model is PluginRef and part == "config":
            return  # plugin options: checked per cell against the plugin's own config model
        sub = _model_in(fields[part].annotation)
        if sub is None:
            if i != len(parts) - 1:
                raise ConfigError(f"study.grid: {'.'.join(parts[:i + 1])!r} is a value, not "
                                  f"a table, in grid field {path!r}")
            return
        model = sub


def plugin_field(path: str) -> str | None:
    """The plugin field (``risk``) when ``path`` names a whole plugin ref, else None."""
    return path if path in PLUGIN_GROUPS else None


parse_plugin_spec = cfgmod.parse_plugin_spec


def format_plugin_spec(spec: dict[str, Any]) -> str:
    """``{name: cvar, config: {alpha: 0.2}}`` -> ``cvar:alpha=0.2``."""
    opts = ",".join(f"{k}={v}" for k, v in sorted(spec.get("config", {}).items()))
    return spec["name"] + (f":{opts}" if opts else "")


def normalize_values(path: str, values: list[Any]) -> list[Any]:
    """Plugin specs as dicts; integers as floats in a list that holds floats."""
    if plugin_field(path):
        return [parse_plugin_spec(v, f"study.grid.{path!r}") for v in values]
    has_float = any(isinstance(v, float) for v in values)
    if has_float and all(isinstance(v, int | float) and not isinstance(v, bool)
                         for v in values):
        return [float(v) for v in values]
    return list(values)


_LABELS = {"episode.domains": "R{}", "planner.samples": "K{}", "planner.horizon": "T{}",
           "planner.knots": "n{}", "episode.seconds": "{}s", "planner.iterations": "it{}"}


def value_label(path: str, value: Any) -> str:
    """A short display label of one grid value (``R16``, ``max``, ``alpha0.1``)."""
    if plugin_field(path):
        return format_plugin_spec(value)
    if path in _LABELS:
        return _LABELS[path].format(value)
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
_CONFIG_MODELS: dict[tuple[str, str], type] = {}


def _config_model(group: str, name: str) -> type:
    from riskdr_core import registry

    key = (group, name)
    if key not in _CONFIG_MODELS:
        _CONFIG_MODELS[key] = registry.config_model(group, name)
    return _CONFIG_MODELS[key]


@functools.lru_cache(maxsize=256)
def _check_spc(algorithm: str, task: str, samples: int, knots: int, dt: float) -> None:
    """:func:`riskdr_core.experiment.build.check_spc` once per (algorithm, task, K, knots, dt)."""
    from riskdr_core import registry
    from riskdr_core.experiment import build
    alg, tsk = PluginRef.model_validate_json(algorithm), PluginRef.model_validate_json(task)
    spc = registry.load("spc", alg.name, **alg.config)
    model = build.check_task_model(registry.load("tasks", tsk.name, **tsk.config), dt)
    build.check_spc(spc, samples, knots, int(model.nu))


def validate_plugins(cfg: RunConfig) -> None:
    """Validate each plugin's own config and the planner / episode sizes of ``cfg``."""
    from riskdr_core import registry
    from riskdr_core.experiment import build
    for fld, group in PLUGIN_GROUPS.items():
        ref = getattr(cfg, fld)
        if ref is None:
            continue
        model = _config_model(group, ref.name)
        try:
            model(**ref.config)
        except ValidationError as exc:
            msg = registry.format_validation_error(
                registry.plugin_label(group, ref.name), exc, model)
            raise ConfigError(msg.replace("invalid config for", f"{fld}.config: invalid "
                                          "config for", 1)) from None
    build.planner_spec(cfg)
    build.episode_spec(cfg)
    _check_spc(cfg.algorithm.model_dump_json(), cfg.task.model_dump_json(),
               cfg.planner.samples, cfg.planner.knots, cfg.planner.dt)
    if cfg.planner.shard_rollouts:  # a host backend is refused before anything runs
        backend = registry.load("backends", cfg.backend.name, **cfg.backend.config)
        build.check_shard_rollouts(cfg, backend)


def overlaps(a: str, b: str) -> bool:
    """Whether two dotted paths touch the same field (equal, or one inside the other)."""
    return a == b or a.startswith(b + ".") or b.startswith(a + ".")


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


def expand(study: StudyConfig, *, check_plugins: bool = True) -> list[Cell]:
    """The grid's cells (cartesian product in axis order), each validated.

    Raises:
      ConfigError: naming the cell (its grid values) and the bad field.
    """
    axes = study.axes()
    for path, _ in axes:
        check_path(path)
    check_axes([p for p, _ in axes])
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
    combos = product(*[values for _, values in axes]) if axes else [()]
    for i, combo in enumerate(combos):
        values = {path: v for (path, _), v in zip(axes, combo, strict=True)}
        labels = {path: value_label(path, v) for path, v in values.items()}
        name = _slug("-".join(labels.values())) if labels else "base"
        where = (f"grid cell #{i + 1} ({', '.join(f'{p}={labels[p]}' for p in values)})"
                 if values else "the base config")
        try:
            cfg = RunConfig.model_validate(_apply(base, values))
        except ValidationError as exc:
            raise ConfigError(cfgmod.format_errors(exc, f"{where}", RunConfig)) from None
        if check_plugins:
            try:
                validate_plugins(cfg)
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
        raise ConfigError(f"study.figure_domains: {bad} not among the study's R values "
                          f"(episode.domains = {have})")


def _check_seeds(study: StudyConfig) -> None:
    s = study.study.seeds
    if s is None:
        return
    if isinstance(s, int):
        if not 1 <= s <= MAX_SEEDS:
            raise ConfigError(f"study.seeds={s}: the number of seeds S must be in "
                              f"1..{MAX_SEEDS} (or give a list of seeds)")
        return
    if not s:
        raise ConfigError("study.seeds=[]: give at least one seed")
    bad = [x for x in s if not 1 <= x <= cfgmod.SEED_MAX]
    if bad:
        raise ConfigError(f"study.seeds: seeds must be >= 1 and <= {cfgmod.SEED_MAX} "
                          f"(2**32-1), got {bad[:5]}")
    if len(set(s)) != len(s):
        raise ConfigError(f"study.seeds: duplicate seeds in {s}")


# ------------------------------------------------------------------------------ loading
def _split_overrides(overrides: list[str]) -> tuple[list[str], list[tuple[str, Any]]]:
    plain, grid = [], []
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key.startswith("study.grid.") and "=" in item:
            path = key.removeprefix("study.grid.")
            value = cfgmod.parse_value(item.split("=", 1)[1].strip())
            grid.append((path, value if isinstance(value, list) else [value]))
        else:
            plain.append(item)
    return plain, grid


def _check_set_vs_axes(data: dict[str, Any], plain: list[str],
                       grid: list[tuple[str, Any]]) -> None:
    """Refuse a ``--set`` of a field that a grid axis sets in every cell (it would be lost)."""
    st = data.get("study")
    axes = list(st.get("grid", {})) if isinstance(st, dict) and isinstance(
        st.get("grid"), dict) else []
    axes += [p for p, _ in grid]
    for item in plain:
        key = item.split("=", 1)[0].strip()
        for axis in axes:
            if overlaps(key, axis):
                inner = max(key, axis, key=len)
                raise ConfigError(
                    f"--set {item!r}: the grid axis {axis!r} sets {inner!r} in every cell, "
                    "so this override would be lost; change the axis "
                    f"instead (--set 'study.grid.{axis}=[...]', plugin options as "
                    "'cvar:alpha=0.2')")


def load_study(source: str | Path | dict[str, Any] | StudyConfig,
               overrides: list[str] | tuple[str, ...] = ()) -> StudyConfig:
    """A validated :class:`StudyConfig` from a file, a dict or a config (plus overrides).

    Overrides are ``path=value``: ``risk.config.alpha=0.1`` changes the base,
    ``study.seeds=3`` the study, ``study.grid.risk.name=[mean,max]`` sets (or adds) a grid
    axis (the rest of the key after ``study.grid.`` is the axis path).
    """
    if isinstance(source, StudyConfig):
        data = source.file_dict()
    elif isinstance(source, dict):
        data = json.loads(json.dumps(source))
    else:
        data = cfgmod.read_file(source)
    plain, grid = _split_overrides(list(overrides))
    _check_set_vs_axes(data, plain, grid)
    data = cfgmod.apply_overrides(data, plain)
    if grid:
        st = data.setdefault("study", {})
        if not isinstance(st, dict):
            raise ConfigError("study: must be a table")
        g = st.setdefault("grid", {})
        if not isinstance(g, dict):
            raise ConfigError("study.grid: must be a table")
        for path, values in grid:
            g[path] = values
    if "study" in data and not isinstance(data["study"], dict):
        raise ConfigError("study: must be a table ([study] with seeds and [study.grid])")
    try:
        study = StudyConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(cfgmod.format_errors(exc, "study config", StudyConfig)) from None
    _check_seeds(study)
    return study


# ------------------------------------------------------------------------------ presets
PRESET_GROUP = "riskdr.presets"
"""Entry-point group: each entry point names a package whose ``*.toml`` files are presets."""


def _preset_files() -> dict[str, Any]:
    """Preset name -> file: ``riskdr_core/presets`` first, then every package registered in
    the ``riskdr.presets`` entry-point group (a name already taken keeps its first file; a
    package that fails to import is skipped, so it cannot hide the others)."""
    import importlib.metadata as md

    roots = [resources.files("riskdr_core.presets")]
    for ep in sorted(md.entry_points(group=PRESET_GROUP), key=lambda e: e.name):
        try:
            roots.append(resources.files(ep.value))
        except (ImportError, TypeError, ValueError):
            continue
    files: dict[str, Any] = {}
    for root in roots:
        for p in sorted(root.iterdir(), key=lambda p: p.name):
            if p.name.endswith(".toml"):
                files.setdefault(p.name[:-5], p)
    return files


def preset_names() -> list[str]:
    """Names of the shipped presets (``riskdr_core/presets`` and ``riskdr.presets`` packages)."""
    return sorted(_preset_files())


def list_presets() -> list[tuple[str, str]]:
    """``(name, one-line description)`` of every shipped preset."""
    import tomllib

    out = []
    for name, path in sorted(_preset_files().items()):
        try:
            desc = tomllib.loads(path.read_text()).get("study", {}).get("description", "")
        except (OSError, tomllib.TOMLDecodeError) as exc:  # a broken preset must not hide others
            desc = f"(unreadable: {exc})"
        out.append((name, desc))
    return out


def preset_path(name: str) -> Path:
    """The file of a shipped preset; unknown names raise with the available ones."""
    files = _preset_files()
    if name not in files:
        close = difflib.get_close_matches(name, list(files), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown preset {name!r}; available: {', '.join(sorted(files))}"
                          f"{hint}")
    return Path(str(files[name]))


def load_preset(name: str, overrides: list[str] | tuple[str, ...] = ()) -> StudyConfig:
    """A shipped preset as a validated :class:`StudyConfig`."""
    return load_study(preset_path(name), overrides)
