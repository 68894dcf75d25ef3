"""A study's results in memory and the pure tables computed from them.

:class:`StudyResults` is what :func:`~riskdr_core.study.run_study` and
:func:`~riskdr_core.study.load_results` return; :func:`summarize` gives each finished cell's
mean ± SE of every metric. The metric columns follow the errors the study's task declares
(:class:`~riskdr_core.ErrorSpec`): :func:`metric_columns`. This module reads and writes no
file, and the other study modules build on it (store, paired, figures, then the writers of
:mod:`riskdr_core.study.summary`), so their imports point one way.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.episode.metrics import REALTIME_METRICS
from riskdr_core.experiment.grid import Cell, StudyConfig, plugin_field
from riskdr_core.protocols import ErrorSpec
from riskdr_core.study.stats import mean_se

BASE_CURVES = ("cost",)
"""The curves every cell has besides ``time`` and its errors' ``<name>_error``."""


def error_metric(name: str) -> str:
    """The trial metric of an error at the episode's end: ``final_<name>_error``."""
    return f"final_{name}_error"


OPTIONAL_METRICS = ("nonfinite_scores",)
"""Trial metrics of riskdr 0.3 that older cell records lack: a ``trials.csv`` column only
where every finished trial has it (so a riskdr 0.2 results directory keeps its columns)."""


def metric_columns(errors: Iterable[str], optional: Iterable[str] = (),
                   realtime: bool = False) -> tuple[str, ...]:
    """The metric columns of ``trials.csv`` (after ``cell``, the grid axes and ``seed``)
    for a study whose task declares the errors ``errors`` (names, in order); ``optional``:
    the :data:`OPTIONAL_METRICS` that every trial reports (after ``nonfinite``);
    ``realtime``: some cell runs realtime episodes (its timing metrics,
    :data:`~riskdr_core.episode.metrics.REALTIME_METRICS`, last; NaN in lock-step cells)."""
    extra = tuple(m for m in OPTIONAL_METRICS if m in set(optional))
    return ("time_avg_cost", *(error_metric(n) for n in errors), "time_to_goal", "success",
            "planning_ms", "planning_ms_per_seed", "nonfinite", *extra, "diverged", "failed",
            *(REALTIME_METRICS if realtime else ()))


def merge_errors(groups: Iterable[Sequence[ErrorSpec]]) -> tuple[ErrorSpec, ...]:
    """The errors of several cells in order of first appearance (one spec per name; the
    first cell that names an error gives its unit and goal)."""
    out: dict[str, ErrorSpec] = {}
    for specs in groups:
        for s in specs:
            out.setdefault(s.name, s)
    return tuple(out.values())


# ------------------------------------------------------------------------------ results
@dataclass
class StudyResults:
    """A study's results (from :func:`~riskdr_core.study.run_study` or :func:`load_results`).

    Attributes:
      out_dir: the results directory.
      config: the study config.
      cells: every cell of the grid, in grid order.
      trials: one row per finished cell × seed, as in ``trials.csv``: ``cell``, one column
        per grid axis (its path), ``seed`` and the metrics (:attr:`metrics`):
        ``time_avg_cost``, ``final_<name>_error`` for each declared error (:attr:`errors`),
        ``time_to_goal``, ``success``, ``planning_ms``, ``planning_ms_per_seed``,
        ``nonfinite``: non-finite planner rollouts, ``nonfinite_scores`` (cells of riskdr
        0.3 and later): tapes whose risk score was non-finite, ``diverged``: the true-model
        simulation diverged, ``failed``: the task's failure test held at some replan.
      curves: cell id -> ``{"time": (N,), "cost" | "<name>_error": (S, N)}``.
      timing: cell id -> ``{wall_s, compile_s, num_replans, planning_ms, ...}``.
      computed / skipped / missing: cell ids computed by this call, found finished, and
        not finished (a study interrupted or still running).
      reused: cell ids this call copied from another results directory (``reuse`` of
        :func:`~riskdr_core.study.run_study`).
      errors: the errors the finished cells report (the task's declared
        :class:`~riskdr_core.ErrorSpec`, in order; a cell of riskdr 0.2 reports the
        ``<name>_error`` curves it stored).
    """

    out_dir: Path
    config: StudyConfig
    cells: list[Cell]
    trials: list[dict[str, Any]]
    curves: dict[str, dict[str, np.ndarray]]
    timing: dict[str, dict[str, Any]]
    computed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    errors: tuple[ErrorSpec, ...] = ()

    @property
    def complete(self) -> bool:
        return not self.missing

    @property
    def axes(self) -> list[tuple[str, list[Any]]]:
        return self.config.axes()

    @property
    def error_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.errors)

    @property
    def metrics(self) -> tuple[str, ...]:
        """The metric columns of ``trials.csv`` (:func:`metric_columns`; an optional
        metric where every trial has it)."""
        return metric_columns(self.error_names, [m for m in OPTIONAL_METRICS if self.trials
                                                 and all(m in t for t in self.trials)],
                              realtime=any(REALTIME_METRICS[0] in t for t in self.trials))

    def cell(self, **labels: Any) -> Cell:
        """The cell with these grid labels, keyed by last path component: ``cell(domains=
        'R4', name='max')``; full paths work through a dict: ``cell(**{'risk.name': 'max'})``."""
        for c in self.cells:
            if all(_match(c, k, v) for k, v in labels.items()):
                return c
        raise KeyError(f"no cell with {labels}")

    def cell_trials(self, cell_id: str) -> list[dict[str, Any]]:
        return [t for t in self.trials if t["cell"] == cell_id]

    def summary(self) -> list[dict[str, Any]]:
        return summarize(self)


def _match(cell: Cell, key: str, value: Any) -> bool:
    for path, label in cell.labels.items():
        if path == key or path.rsplit(".", 1)[-1] == key:
            return value in (label, cell.values[path])
    return False


def row_value(path: str, value: Any, label: str) -> Any:
    """A grid value as a ``trials.csv`` cell: plugin specs by label, other non-scalars as
    JSON."""
    if plugin_field(path):
        return label
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return json.dumps(value, sort_keys=True)


# ------------------------------------------------------------------------------ summary
def summarize(results: StudyResults) -> list[dict[str, Any]]:
    """Per finished cell: grid labels, ``n`` and ``(mean, se)`` of each metric.

    ``success`` is the success rate (mean of 0/1 over seeds, SE with ddof = 1);
    ``time_to_goal`` averages the trials that reached the goal only; each declared error's
    ``final_<name>_error`` (NaN for a cell that does not report it). Counts: ``successes``,
    ``diverged`` (trials whose true-model simulation diverged; never successes), ``failed``
    (trials that met the task's failure test; never successes), ``nonfinite_total``
    (non-finite planner rollouts over all trials), ``nonfinite_scores_total`` (tapes whose
    risk score was non-finite, over the trials that report it; None where none does),
    ``counts`` (metric -> its finite values: an SE of fewer than two has no spread to
    show); with realtime cells, ``(mean, se)`` of their timing metrics too (``replan_hz``,
    ``latency_ms_*``, ``missed_deadlines``; NaN in lock-step cells); ``includes_jit``:
    the cell's ``planning_ms`` includes JIT compilation (see :mod:`riskdr_core.study`).
    """
    out = []
    realtime = any(REALTIME_METRICS[0] in t for t in results.trials)
    means = ("time_avg_cost", *(error_metric(n) for n in results.error_names),
             "time_to_goal", "planning_ms", "planning_ms_per_seed", "nonfinite",
             *(REALTIME_METRICS if realtime else ()))
    for c in results.cells:
        rows = results.cell_trials(c.id)
        if not rows:
            continue
        d: dict[str, Any] = {"cell": c.id, "labels": dict(c.labels),
                             "values": {p: row_value(p, v, c.labels[p])
                                        for p, v in c.values.items()}, "n": len(rows)}
        d["counts"] = {}
        for m in means:
            values = [r.get(m, math.nan) for r in rows]
            d[m] = mean_se(values)
            d["counts"][m] = sum(isinstance(v, int | float) and math.isfinite(v)
                                 for v in values)
        d["success"] = mean_se([1.0 if r["success"] else 0.0 for r in rows])
        d["successes"] = sum(bool(r["success"]) for r in rows)
        d["diverged"] = sum(bool(r.get("diverged", False)) for r in rows)
        d["failed"] = sum(bool(r.get("failed", False)) for r in rows)
        d["nonfinite_total"] = int(sum(r["nonfinite"] for r in rows
                                       if isinstance(r["nonfinite"], int | float)
                                       and math.isfinite(r["nonfinite"])))
        scores = [r["nonfinite_scores"] for r in rows if "nonfinite_scores" in r]
        d["nonfinite_scores_total"] = int(sum(scores)) if scores else None
        d["includes_jit"] = bool(results.timing.get(c.id, {}).get("includes_jit", False))
        out.append(d)
    return out


__all__ = ["BASE_CURVES", "OPTIONAL_METRICS", "StudyResults", "error_metric", "merge_errors",
           "metric_columns", "row_value", "summarize"]
