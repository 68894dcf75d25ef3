"""The study file's schema and loading: a run config plus a ``[study]`` table.

:class:`StudyConfig` is a :class:`~riskdr_core.experiment.config.RunConfig` (the *base*
experiment) with a ``[study]`` table (:class:`StudySpec`): what to sweep, over which
seeds, and how the cells run (:class:`~riskdr_core.experiment.config.ExecutionConfig`'s
keys, which are not part of the study's identity). :func:`load_study` reads one from a
file, a dict or a config, with ``--set`` overrides; the grid itself is expanded by
:func:`riskdr_core.experiment.grid.expand` (see there for the grid rules).
"""

from __future__ import annotations

import json
import typing
from itertools import product
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.config import (
    PLUGIN_GROUPS,
    SEED_MAX,
    ExecutionConfig,
    RunConfig,
    apply_overrides,
)
from riskdr_core.experiment.frontier import BUDGET_AXES, BudgetSpec, budget_axes, in_budget
from riskdr_core.experiment.paths import resolve_paths
from riskdr_core.validation import (
    StrictModel,
    format_errors,
    parse_plugin_spec,
    parse_value,
    read_file,
)

MAX_SEEDS = 1_000_000
"""Most seeds ``study.seeds = S`` may ask for (an explicit list may hold any valid seeds)."""


class _StudyTable(StrictModel):
    """The ``[study]`` keys that say what the study is (and how it is shown)."""

    description: str = Field("", description="one line shown by `riskdr study --list-presets`")
    seeds: int | list[int] | None = Field(
        None, description="S (seeds 1..S) or an explicit list of seeds >= 1; default: the "
                          "base config's seed")
    grid: dict[str, list[Any]] = Field(
        default_factory=dict,
        description="dotted RunConfig path -> list of values; the study runs the full "
                    "cartesian product, in the order the axes are written")
    figure_domains: list[int] | None = Field(
        None, description="R values (episode.domains) shown as panels of the "
                          "fig2b_<name>_error figures (default: up to three of the grid's "
                          "R values)")
    reference: dict[str, Any] | None = Field(
        None, description="grid axis -> value naming each cell's reference for paired.csv: "
                          "the cell with these values and the same values on the other axes "
                          "(default: the first value of the risk axis, if any; {} for none)")
    budget: BudgetSpec | None = Field(
        None, description="compute-budget frontiers: K x R pairs at fixed K·R "
                          "(planner.samples and episode.domains axes that run only those "
                          "pairs, plus R = 0 at each K; docs/study.md)")


class StudySpec(ExecutionConfig, _StudyTable):
    """The ``[study]`` table: what to sweep, over which seeds, and how the cells run.

    Its last keys (``seed_batch``, ``cells_per_call``, ``devices``, ``executor``) are
    :class:`~riskdr_core.experiment.config.ExecutionConfig`'s: they change only how the
    cells are batched and where they run, not the study's identity.
    """


class StudyConfig(RunConfig):
    """A study file: the keys of a run config (the base experiment) plus ``[study]``."""

    study: StudySpec = Field(default_factory=StudySpec,
                             description="the grid, seeds and figure options of the study")

    @property
    def base(self) -> RunConfig:
        """The base run config (without the ``[study]`` table)."""
        return RunConfig.model_validate(self.model_dump(exclude={"study"}))

    @property
    def execution(self) -> ExecutionConfig:
        """How the cells run: the ``[study]`` table's execution keys."""
        return ExecutionConfig.model_validate(
            {k: getattr(self.study, k) for k in ExecutionConfig.model_fields})

    def seed_list(self) -> list[int]:
        """The trial seeds of every cell."""
        s = self.study.seeds
        if s is None:
            return [self.seed]
        if isinstance(s, int):
            return list(range(1, s + 1))
        return list(s)

    def axes(self) -> list[tuple[str, list[Any]]]:
        """Grid axes ``(path, normalized values)``: ``study.budget``'s two
        (:func:`~riskdr_core.experiment.frontier.budget_axes`), then the grid's in file
        order."""
        grid = self.study.grid
        lead = budget_axes(self.study.budget, grid) if self.study.budget is not None else []
        return lead + [(p, normalize_values(p, v)) for p, v in grid.items()]

    def cell_values(self) -> list[dict[str, Any]]:
        """Each cell's grid values (path -> value), in grid order: the cartesian product of
        :meth:`axes`, less the (K, R) pairs that ``study.budget`` does not run."""
        axes = self.axes()
        cells = [dict(zip([p for p, _ in axes], combo, strict=True))
                 for combo in product(*[v for _, v in axes])]
        if self.study.budget is not None:
            cells = [c for c in cells if in_budget(self.study.budget, c)]
        return cells

    def file_dict(self) -> dict[str, Any]:
        """The study as a file would hold it (JSON-safe); ``load_study`` reads it back."""
        return self.model_dump(mode="json")


# ------------------------------------------------------------------------- grid values
def plugin_field(path: str) -> str | None:
    """The plugin field (``risk``) when ``path`` names a whole plugin ref, else None."""
    return path if path in PLUGIN_GROUPS else None


def normalize_values(path: str, values: list[Any]) -> list[Any]:
    """Plugin specs as dicts; integers as floats in a list that holds floats."""
    if plugin_field(path):
        return [parse_plugin_spec(v, f"study.grid.{path!r}") for v in values]
    has_float = any(isinstance(v, float) for v in values)
    if has_float and all(isinstance(v, int | float) and not isinstance(v, bool)
                         for v in values):
        return [float(v) for v in values]
    return list(values)


def entry_model(annotation: Any) -> type[BaseModel] | None:
    """The model of the entries of a ``dict[str, Model]`` field (``mismatch``), else None."""
    args = typing.get_args(annotation) if typing.get_origin(annotation) is dict else ()
    entry = args[1] if len(args) == 2 else None
    return entry if isinstance(entry, type) and issubclass(entry, BaseModel) else None


def check_entries(base: RunConfig, paths: list[str]) -> None:
    """Refuse axes into a named entry the base config lacks (``mismatch.frction.value``):
    a table of named entries (``[mismatch.<name>]``) is defined in the base, and an axis
    sweeps one of its keys."""
    for path in paths:
        parts = path.split(".")
        info = RunConfig.model_fields.get(parts[0])
        if len(parts) < 3 or info is None or entry_model(info.annotation) is None:
            continue
        have = base.model_dump()[parts[0]]
        if parts[1] not in have:
            known = ", ".join(sorted(have)) or "none"
            raise ConfigError(
                f"study.grid.{path!r}: the base config has no [{parts[0]}.{parts[1]}] table "
                f"(its {parts[0]} entries: {known}); define it in the study file (field, "
                f"mode, value) or sweep one of those")


def overlaps(a: str, b: str) -> bool:
    """Whether two dotted paths touch the same field (equal, or one inside the other)."""
    return a == b or a.startswith(b + ".") or b.startswith(a + ".")


# ------------------------------------------------------------------------------ loading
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
    bad = [x for x in s if not 1 <= x <= SEED_MAX]
    if bad:
        raise ConfigError(f"study.seeds: seeds must be >= 1 and <= {SEED_MAX} "
                          f"(2**32-1), got {bad[:5]}")
    if len(set(s)) != len(s):
        raise ConfigError(f"study.seeds: duplicate seeds in {s}")


def _split_overrides(overrides: list[str]) -> tuple[list[str], list[tuple[str, Any]]]:
    plain, grid = [], []
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key.startswith("study.grid.") and "=" in item:
            path = key.removeprefix("study.grid.")
            value = parse_value(item.split("=", 1)[1].strip(), f"--set {key}")
            grid.append((path, value if isinstance(value, list) else [value]))
        else:
            plain.append(item)
    return plain, grid


def _table_keeps_axis(item: str, key: str, axis: str) -> bool:
    """Whether ``--set key={...}`` sets a table above the axis without the axis's own field
    (``--set 'mismatch.friction={field = "pair_friction"}'`` beside the axis
    ``mismatch.friction.value``): nothing of it is lost, the axis fills that field in."""
    if not axis.startswith(key + ".") or "=" not in item:
        return False
    node = parse_value(item.split("=", 1)[1].strip(), f"--set {key}")
    for part in axis[len(key) + 1:].split("."):
        if not isinstance(node, dict):
            return False
        if part not in node:
            return True
        node = node[part]
    return False


def _check_set_vs_axes(data: dict[str, Any], plain: list[str],
                       grid: list[tuple[str, Any]]) -> None:
    """Refuse a ``--set`` of a field that a grid axis sets in every cell (it would be lost)."""
    st = data.get("study")
    axes = list(st.get("grid", {})) if isinstance(st, dict) and isinstance(
        st.get("grid"), dict) else []
    axes += [p for p, _ in grid]
    budget = list(BUDGET_AXES) if isinstance(st, dict) and st.get("budget") else []
    for item in plain:
        key = item.split("=", 1)[0].strip()
        for axis in axes + budget:
            if overlaps(key, axis) and not _table_keeps_axis(item, key, axis):
                inner = max(key, axis, key=len)
                if axis not in axes:
                    raise ConfigError(
                        f"--set {item!r}: study.budget sets {inner!r} in every cell, so "
                        "this override would be lost; change study.budget instead (--set "
                        "'study.budget.samples=[...]')")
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

    Relative paths in the plugins' path fields (:func:`riskdr_core.path_field`) are made
    absolute (:func:`~riskdr_core.experiment.paths.resolve_paths`): a file's against its
    folder, the overrides' against the current directory.
    """
    folder = None
    if isinstance(source, StudyConfig):
        data = source.file_dict()
    elif isinstance(source, dict):
        data = json.loads(json.dumps(source))
    else:
        data = read_file(source)
        folder = Path(source).parent
    plain, grid = _split_overrides(list(overrides))
    _check_set_vs_axes(data, plain, grid)
    if folder is not None:  # the file's paths: against its folder
        data = resolve_paths(data, folder, names_from=_overridden(data, plain, grid))
    data = _overridden(data, plain, grid)
    if overrides:  # the command line's paths: against the current directory
        data = resolve_paths(data, Path.cwd())
    if "study" in data and not isinstance(data["study"], dict):
        raise ConfigError("study: must be a table ([study] with seeds and [study.grid])")
    try:
        study = StudyConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_errors(exc, "study config", StudyConfig)) from None
    _check_seeds(study)
    study.axes()  # study.budget's pairs and axes, checked before anything runs
    return study


def _overridden(data: dict[str, Any], plain: list[str], grid: list[tuple[str, Any]]
                ) -> dict[str, Any]:
    """``data`` with the plain overrides applied and the ``study.grid.*`` ones set."""
    data = apply_overrides(data, plain)
    if grid:
        st = data.setdefault("study", {})
        if not isinstance(st, dict):
            raise ConfigError("study: must be a table")
        g = st.setdefault("grid", {})
        if not isinstance(g, dict):
            raise ConfigError("study.grid: must be a table")
        for path, values in grid:
            g[path] = values
    return data
