"""Paired comparisons of every cell against a reference cell: ``paired.csv`` and a section
of ``summary.md``.

The reference rule: ``study.reference`` maps grid axes to one of their values, e.g.
``study.reference = {"risk.name" = "mean"}``. The reference of a cell is the cell with the
same values on every *other* axis and these values on the named axes (so with a
``episode.domains`` × ``risk.name`` grid, each operator is compared with ``mean`` at the same
``R``). Cells that are their own reference are not listed. Without ``study.reference``, the
first value of the risk axis (``risk.name`` or ``risk``) is the reference when the grid has
one; otherwise there are no paired comparisons. ``study.reference = {}`` turns them off.

Values are given as in the grid (``"mean"``, ``16``, ``"cvar:alpha=0.2"``) or as their
labels (``"R16"``). Per pair of cells, over the study's seeds (trial ``s`` of both cells
shares the true model and the start state): paired differences of the time-averaged cost
and of each declared error at the end (``final_<name>_error``; mean, percentile bootstrap
95 % CI, median), the success
rates and their difference, the time to goal (seeds reaching it, median time, paired
difference over the seeds where both do) and the trial counts; see
:mod:`riskdr_core.study.stats`.
"""

from __future__ import annotations

import csv
import io
import math
from typing import Any

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.grid import Cell, StudyConfig, normalize_values
from riskdr_core.study import stats
from riskdr_core.study.tables import StudyResults, error_metric, row_value

RISK_AXES = ("risk.name", "risk")
PAIRED_COLUMN_STATS = ("n", "mean_diff", "ci_low", "ci_high", "median_diff", "median",
                       "reference_median")
"""The columns of ``paired.csv`` per paired metric: ``<metric>_<stat>``."""


def paired_metrics(results: StudyResults) -> tuple[str, ...]:
    """The metrics compared pair by pair: ``time_avg_cost`` and ``final_<name>_error`` of
    each declared error."""
    return ("time_avg_cost", *(error_metric(n) for n in results.error_names))


def _matches(path: str, given: Any, value: Any, label: str) -> bool:
    if isinstance(given, str) and given == label:
        return True
    try:
        (norm,) = normalize_values(path, [given])
    except ConfigError:
        return False
    if isinstance(norm, bool) != isinstance(value, bool):
        return False
    return norm == value


def _flatten(given: dict[str, Any], axes: dict[str, Any], prefix: str = ""
             ) -> dict[str, Any]:
    """``{"risk": {"name": "mean"}}`` (as ``--set study.reference.risk.name=mean`` gives
    it) -> ``{"risk.name": "mean"}``; a key that is an axis keeps its value (a plugin spec
    table stays whole)."""
    out: dict[str, Any] = {}
    for k, v in given.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict) and path not in axes:
            out.update(_flatten(v, axes, f"{path}."))
        else:
            out[path] = v
    return out


def reference_spec(study: StudyConfig) -> dict[str, Any]:
    """The reference rule in effect: ``study.reference``, else the first value of the risk
    axis, else ``{}`` (no comparisons). Values are as normalized on the grid.

    Raises:
      ConfigError: a key is not a grid axis, or a value is not on its axis (one line,
        naming the field and what is allowed).
    """
    axes = dict(study.axes())
    given = study.study.reference
    if given is None:
        for path in RISK_AXES:
            if path in axes:
                return {path: axes[path][0]}
        return {}
    from riskdr_core.experiment.grid import value_label

    out: dict[str, Any] = {}
    for path, want in _flatten(given, axes).items():
        if path not in axes:
            allowed = ", ".join(repr(p) for p in axes) or "none (the study has no grid)"
            raise ConfigError(f"study.reference: {path!r} is not a grid axis (axes: "
                              f"{allowed})")
        hits = [v for v in axes[path] if _matches(path, want, v, value_label(path, v))]
        if not hits:
            allowed = ", ".join(repr(value_label(path, v)) if isinstance(v, dict) else repr(v)
                                for v in axes[path])
            raise ConfigError(f"study.reference.{path}={want!r} is not a value of that axis "
                              f"(allowed: {allowed})")
        out[path] = hits[0]
    return out


def reference_map(study: StudyConfig, cells: list[Cell]) -> dict[str, str]:
    """cell id -> its reference cell's id, for every cell that is not its own reference
    (``{}`` when the rule is empty). Raises :class:`ConfigError` like
    :func:`reference_spec`."""
    spec = reference_spec(study)
    if not spec:
        return {}

    def key(c: Cell, ref: bool) -> tuple[str, ...]:
        return tuple(repr(spec[p]) if ref and p in spec else repr(v)
                     for p, v in sorted(c.values.items()))

    by_key = {key(c, False): c.id for c in cells}
    out = {}
    for c in cells:
        rid = by_key.get(key(c, True))
        if rid is not None and rid != c.id:
            out[c.id] = rid
    return out


def _describe(spec: dict[str, Any], study: StudyConfig) -> str:
    from riskdr_core.experiment.grid import value_label

    return ", ".join(f"`{p}` = {value_label(p, v) if isinstance(v, dict) else v}"
                     for p, v in spec.items())


def paired_rows(results: StudyResults, *, seed: int = 0) -> list[dict[str, Any]]:
    """One record per finished cell whose reference is finished too (grid order).

    Keys: ``cell``, ``reference``, ``values`` (grid path -> trials.csv value), ``n_trials``
    / ``reference_n_trials``, one :class:`~riskdr_core.study.stats.PairedDifference` per
    metric of :func:`paired_metrics`, ``success``
    (:class:`~riskdr_core.study.stats.SuccessDifference`) and ``time_to_goal``
    (:class:`~riskdr_core.study.stats.TimeToGoal`).
    """
    refs = reference_map(results.config, results.cells)
    out = []
    for c in results.cells:
        rid = refs.get(c.id)
        if rid is None:
            continue
        mine = {t["seed"]: t for t in results.cell_trials(c.id)}
        theirs = {t["seed"]: t for t in results.cell_trials(rid)}
        if not mine or not theirs:
            continue
        seeds = [s for s in mine if s in theirs]

        def col(rows: dict[int, dict[str, Any]], m: str, seeds: list[int] = seeds
                ) -> list[Any]:
            return [rows[s].get(m, math.nan) for s in seeds]

        rec: dict[str, Any] = {
            "cell": c.id, "reference": rid,
            "values": {p: row_value(p, v, c.labels[p]) for p, v in c.values.items()},
            "n_trials": len(mine), "reference_n_trials": len(theirs)}
        for m in paired_metrics(results):
            rec[m] = stats.paired_difference(col(mine, m), col(theirs, m), seed=seed)
        rec["success"] = stats.success_difference(
            [bool(x) for x in col(mine, "success")], [bool(x) for x in col(theirs, "success")],
            seed=seed)
        rec["time_to_goal"] = stats.time_to_goal_comparison(
            col(mine, "time_to_goal"), col(theirs, "time_to_goal"), seed=seed)
        out.append(rec)
    return out


def paired_columns(results: StudyResults) -> tuple[str, ...]:
    """The columns of ``paired.csv`` after ``cell``, ``reference`` and the grid axes."""
    return ("n_trials", "reference_n_trials",
            *(f"{m}_{k}" for m in paired_metrics(results) for k in PAIRED_COLUMN_STATS),
            "success_n", "success_rate", "reference_success_rate", "success_diff",
            "success_ci_low", "success_ci_high",
            "time_to_goal_reached", "reference_time_to_goal_reached", "time_to_goal_median",
            "reference_time_to_goal_median", "time_to_goal_n_both", "time_to_goal_mean_diff",
            "time_to_goal_ci_low", "time_to_goal_ci_high")


def _flat(rec: dict[str, Any], metrics: tuple[str, ...]) -> dict[str, Any]:
    row = {"n_trials": rec["n_trials"], "reference_n_trials": rec["reference_n_trials"]}
    for m in metrics:
        d: stats.PairedDifference = rec[m]
        row.update({f"{m}_n": d.n, f"{m}_mean_diff": d.mean, f"{m}_ci_low": d.ci_low,
                    f"{m}_ci_high": d.ci_high, f"{m}_median_diff": d.median,
                    f"{m}_median": d.median_value, f"{m}_reference_median": d.reference_median})
    s: stats.SuccessDifference = rec["success"]
    row.update({"success_n": s.n, "success_rate": s.rate,
                "reference_success_rate": s.reference_rate, "success_diff": s.diff,
                "success_ci_low": s.ci_low, "success_ci_high": s.ci_high})
    t: stats.TimeToGoal = rec["time_to_goal"]
    row.update({"time_to_goal_reached": t.reached,
                "reference_time_to_goal_reached": t.reference_reached,
                "time_to_goal_median": t.median, "reference_time_to_goal_median":
                t.reference_median, "time_to_goal_n_both": t.diff.n,
                "time_to_goal_mean_diff": t.diff.mean, "time_to_goal_ci_low": t.diff.ci_low,
                "time_to_goal_ci_high": t.diff.ci_high})
    return row


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def paired_csv(results: StudyResults, rows: list[dict[str, Any]] | None = None) -> str:
    """``paired.csv``: one row per compared cell: ``cell``, ``reference``, the grid axes and
    :func:`paired_columns` (differences are cell minus reference)."""
    rows = paired_rows(results) if rows is None else rows
    axes = [p for p, _ in results.axes]
    columns, metrics = paired_columns(results), paired_metrics(results)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["cell", "reference", *axes, *columns])
    for rec in rows:
        flat = _flat(rec, metrics)
        w.writerow([rec["cell"], rec["reference"], *[rec["values"].get(p, "") for p in axes],
                    *[_csv_value(flat[k]) for k in columns]])
    return buf.getvalue()


def _num(x: float, digits: int = 3, sign: bool = False) -> str:
    if not math.isfinite(x):
        return "—"
    return f"{x:+.{digits}g}" if sign else f"{x:.{digits}g}"


def _diff(d: stats.PairedDifference) -> str:
    if d.n == 0:
        return "—"
    return f"{_num(d.mean, sign=True)} [{_num(d.ci_low, sign=True)}, {_num(d.ci_high, sign=True)}]"


def paired_markdown(results: StudyResults, rows: list[dict[str, Any]] | None = None
                    ) -> list[str]:
    """The ``summary.md`` section of paired differences (no lines when there are none)."""
    rows = paired_rows(results) if rows is None else rows
    spec = reference_spec(results.config)
    if not spec:
        return []
    names = {c.id: c.name for c in results.cells}
    lines = ["", "## Paired differences against the reference", "",
             f"- reference: the cell with {_describe(spec, results.config)} and the same "
             "values on the other axes (`study.reference`)",
             "- Δ = cell − reference per seed (same true model and start), mean "
             f"[{stats.BOOTSTRAP_LEVEL:.0%} percentile bootstrap CI, "
             f"{stats.BOOTSTRAP_RESAMPLES} resamples] and median; pairs with a non-finite "
             "value are left out (n counts the pairs used)",
             "- success: cell vs reference rate and their difference [CI]; time to goal: "
             "median over the seeds reaching the goal (reached / trials)", ""]
    if not rows:
        return [*lines, "No finished cell has a finished reference yet."]
    errs = results.errors
    head = ["cell", "reference", "n", "Δ time-avg cost", "median Δ cost",
            *(h for e in errs for h in (f"Δ final {e.label}", f"median Δ {e.name} error")),
            "success (cell vs ref)", "Δ success", "time to goal [s]"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join("---" for _ in head) + "|")
    for rec in rows:
        cost = rec["time_avg_cost"]
        diffs = [rec[error_metric(e.name)] for e in errs]
        s, t = rec["success"], rec["time_to_goal"]
        n = min([cost.n, *(d.n for d in diffs)])
        row = [f"`{names[rec['cell']]}`", f"`{names[rec['reference']]}`",
               f"{n}/{rec['n_trials']}", _diff(cost), _num(cost.median, sign=True),
               *(x for d in diffs for x in (_diff(d), _num(d.median, sign=True))),
               f"{s.rate:.0%} vs {s.reference_rate:.0%}",
               f"{s.diff:+.0%} [{s.ci_low:+.0%}, {s.ci_high:+.0%}]",
               f"{_num(t.median)} ({t.reached}/{t.n}) vs {_num(t.reference_median)} "
               f"({t.reference_reached}/{t.n})"]
        lines.append("| " + " | ".join(row) + " |")
    return lines
