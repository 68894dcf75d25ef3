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


def _ci_text(mean: float, low: float, high: float, digits: int = 3) -> str:
    """``mean [low, high]`` with one number of decimals for all three (``digits``
    significant digits of the largest), so the CI's sign and width read at a glance."""
    finite = [abs(v) for v in (mean, low, high) if math.isfinite(v)]
    big = max(finite, default=0.0)
    places = 0 if big == 0 else digits - 1 - math.floor(math.log10(big))
    if places > 6:  # tiny values: significant digits read better than a row of zeros
        return f"{_num(mean, sign=True)} [{_num(low, sign=True)}, {_num(high, sign=True)}]"

    def f(v: float, p: int) -> str:
        return f"{v:+.{max(p, 0)}f}" if math.isfinite(v) else "—"

    places = max(places, 0)
    # zeros that every number ends with say nothing: +1 [+1, +1], not +1.00 [+1.00, +1.00]
    while places > 0 and all(f(v, places).endswith("0") for v in (mean, low, high)
                             if math.isfinite(v)):
        places -= 1
    return f"{f(mean, places)} [{f(low, places)}, {f(high, places)}]"


def verdict(low: float, high: float, *, lower_is_better: bool = True) -> str:
    """``"better"`` / ``"worse"`` when the CI ``[low, high]`` of a difference (cell −
    reference) lies entirely on one side of 0, ``""`` when it includes 0 (no clear
    difference)."""
    if not (math.isfinite(low) and math.isfinite(high)) or low <= 0 <= high:
        return ""
    return "better" if (high < 0) == lower_is_better else "worse"


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _count(v: Any) -> int:
    x = _number(v)
    return int(x) if math.isfinite(x) else 0


def flat_record(results: StudyResults, rec: dict[str, Any]) -> dict[str, Any]:
    """A record of :func:`paired_rows` as one row of ``paired.csv``: ``cell``,
    ``reference`` and the columns of :func:`paired_columns`."""
    return {"cell": rec["cell"], "reference": rec["reference"],
            **_flat(rec, paired_metrics(results))}


def paired_table(results: StudyResults, flats: list[dict[str, Any]]
                 ) -> tuple[list[str], list[list[str]]]:
    """The table of paired differences, as text: ``(header, rows)``, one row per record of
    ``flats`` (rows of ``paired.csv``, as :func:`flat_record` gives them or as read back from
    the file, numbers as numbers or text). ``summary.md`` and the report both show this
    table. A difference reads ``mean [CI]`` plus its :func:`verdict`; a column a row does not
    have (an error its study did not declare) reads ``—``."""
    names = {c.id: c.name for c in results.cells}
    errs = results.errors
    head = ["cell", "reference", "n", "Δ time-avg cost", "median Δ cost",
            *(h for e in errs for h in (f"Δ final {e.label}", f"median Δ {e.name} error")),
            "success (cell vs ref)", "Δ success", "time to goal [s]"]
    return head, [_table_row(results, names, f) for f in flats]


def _diff_text(f: dict[str, Any], m: str) -> str:
    if _count(f.get(f"{m}_n")) == 0:
        return "—"
    lo, hi = _number(f.get(f"{m}_ci_low")), _number(f.get(f"{m}_ci_high"))
    word = verdict(lo, hi)
    return _ci_text(_number(f.get(f"{m}_mean_diff")), lo, hi) + (f" {word}" if word else "")


def _table_row(results: StudyResults, names: dict[str, str], f: dict[str, Any]
               ) -> list[str]:
    def g(key: str) -> float:
        return _number(f.get(key))

    errs = results.errors
    metrics = [m for m in paired_metrics(results) if f"{m}_n" in f]
    n = min((_count(f[f"{m}_n"]) for m in metrics), default=0)
    lo, hi = g("success_ci_low"), g("success_ci_high")
    word = verdict(lo, hi, lower_is_better=False)
    pct = [f"{x:+.0%}" if math.isfinite(x) else "—" for x in
           (g("success_diff"), lo, hi)]
    rate, ref_rate = (f"{x:.0%}" if math.isfinite(x) else "—"
                      for x in (g("success_rate"), g("reference_success_rate")))
    trials = _count(f.get("success_n")) or _count(f.get("n_trials"))
    return [names.get(str(f["cell"]), str(f["cell"])),
            names.get(str(f["reference"]), str(f["reference"])),
            f"{n}/{_count(f.get('n_trials'))}", _diff_text(f, "time_avg_cost"),
            _num(g("time_avg_cost_median_diff"), sign=True),
            *(x for e in errs for x in (_diff_text(f, error_metric(e.name)), _num(
                g(f"{error_metric(e.name)}_median_diff"), sign=True))),
            f"{rate} vs {ref_rate}",
            f"{pct[0]} [{pct[1]}, {pct[2]}]" + (f" {word}" if word else ""),
            f"{_num(g('time_to_goal_median'))} ({_count(f.get('time_to_goal_reached'))}/"
            f"{trials}) vs {_num(g('reference_time_to_goal_median'))} "
            f"({_count(f.get('reference_time_to_goal_reached'))}/{trials})"]


def paired_notes(results: StudyResults) -> list[str]:
    """What the table of :func:`paired_table` shows, one sentence each (``code`` in
    backticks); ``[]`` when the study makes no paired comparisons."""
    spec = reference_spec(results.config)
    if not spec:
        return []
    return [f"reference: the cell with {_describe(spec, results.config)} and the same "
            "values on the other axes (`study.reference`)",
            "Δ = cell − reference per seed (same true model and start), mean "
            f"[{stats.BOOTSTRAP_LEVEL:.0%} percentile bootstrap CI, "
            f"{stats.BOOTSTRAP_RESAMPLES} resamples] and median; pairs with a non-finite "
            "value are left out (n counts the pairs used)",
            "better / worse: the CI lies entirely on that side of 0 (a lower cost or error, "
            "a higher success rate is better); no word: the CI includes 0, no clear "
            "difference",
            "success: cell vs reference rate and their difference [CI]; time to goal: "
            "median over the seeds reaching the goal (reached / trials)"]


def paired_markdown(results: StudyResults, rows: list[dict[str, Any]] | None = None
                    ) -> list[str]:
    """The ``summary.md`` section of paired differences (no lines when there are none)."""
    notes = paired_notes(results)
    if not notes:
        return []
    rows = paired_rows(results) if rows is None else rows
    lines = ["", "## Paired differences against the reference", "",
             *(f"- {n}" for n in notes), ""]
    if not rows:
        return [*lines, "No finished cell has a finished reference yet."]
    head, table = paired_table(results, [flat_record(results, r) for r in rows])
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join("---" for _ in head) + "|")
    for row in table:
        row[:2] = [f"`{x}`" for x in row[:2]]
        lines.append("| " + " | ".join(row) + " |")
    return lines + _all_equal_note(results, rows)


def _nan(x: Any) -> bool:
    return isinstance(x, float) and math.isnan(x)


def _all_equal_note(results: StudyResults, rows: list[dict[str, Any]]) -> list[str]:
    """A note where every paired cell (not a nominal-planner twin, ``R = 0``) has exactly
    its reference's trials: nothing in the grid changed what the planner did."""
    def costs(cell_id: str) -> dict[int, Any]:  # NaN (a diverged trial) equals NaN here
        return {t["seed"]: "nan" if _nan(t.get("time_avg_cost")) else t.get("time_avg_cost")
                for t in results.cell_trials(cell_id)}

    by_id = {c.id: c for c in results.cells}
    planned = [r for r in rows
               if by_id[r["cell"]].config.episode.domains > 0
               or by_id[r["reference"]].config.episode.domains > 0]
    if not planned or any(costs(r["cell"]) != costs(r["reference"]) for r in planned):
        return []
    return ["", "Every cell's trials equal its reference's, seed by seed: the planners "
            "chose the same controls in every cell. Episodes too short for the robot to "
            "reach the object (`episode.seconds`), for example, cost the same in every "
            "domain, so no operator can tell them apart."]
