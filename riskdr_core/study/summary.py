"""Study statistics and tables: per-cell summaries, ``summary.md``, ``trials.csv``.

:func:`summarize` gives each finished cell's mean ± SE of every metric;
:func:`summary_markdown` and :func:`trials_csv` render them; :func:`write_outputs` writes
every output file of a results directory (tables, curves, figures).
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.errors import OutputError
from riskdr_core.experiment.results import atomic_write_bytes, atomic_write_text
from riskdr_core.study.stats import mean_se
from riskdr_core.study.store import METRICS, StudyResults, atomic_write_npz, row_value


def summarize(results: StudyResults) -> list[dict[str, Any]]:
    """Per finished cell: grid labels, ``n`` and ``(mean, se)`` of each metric.

    ``success`` is the success rate (mean of 0/1 over seeds, SE with ddof = 1);
    ``time_to_goal`` averages the trials that reached the goal only. Counts: ``successes``,
    ``diverged`` (trials whose true-model simulation diverged; never successes), ``failed``
    (trials that met the task's failure test; never successes), ``nonfinite_total``
    (non-finite planner rollouts over all trials); ``includes_jit``:
    the cell's ``planning_ms`` includes JIT compilation (see :mod:`riskdr_core.study`).
    """
    out = []
    for c in results.cells:
        rows = results.cell_trials(c.id)
        if not rows:
            continue
        d: dict[str, Any] = {"cell": c.id, "labels": dict(c.labels),
                             "values": {p: row_value(p, v, c.labels[p])
                                        for p, v in c.values.items()}, "n": len(rows)}
        for m in ("time_avg_cost", "final_position_error", "final_orientation_error",
                  "time_to_goal", "planning_ms", "planning_ms_per_seed", "nonfinite"):
            d[m] = mean_se([r[m] for r in rows])
        d["success"] = mean_se([1.0 if r["success"] else 0.0 for r in rows])
        d["successes"] = sum(bool(r["success"]) for r in rows)
        d["diverged"] = sum(bool(r.get("diverged", False)) for r in rows)
        d["failed"] = sum(bool(r.get("failed", False)) for r in rows)
        d["nonfinite_total"] = int(sum(r["nonfinite"] for r in rows
                                       if isinstance(r["nonfinite"], int | float)
                                       and math.isfinite(r["nonfinite"])))
        d["includes_jit"] = bool(results.timing.get(c.id, {}).get("includes_jit", False))
        out.append(d)
    return out


def _fmt(ms: tuple[float, float], digits: int = 4) -> str:
    m, se = ms
    if not math.isfinite(m):
        return "—"
    return f"{m:.{digits}g} ± {se:.2g}"


def summary_markdown(results: StudyResults,
                     paired_rows: list[dict[str, Any]] | None = None) -> str:
    """``summary.md``: mean ± SE per cell, then the paired differences of each cell against
    its reference (:mod:`riskdr_core.study.paired`; ``paired_rows`` as
    :func:`~riskdr_core.study.paired.paired_rows` gives them, computed when None)."""
    from riskdr_core.study import paired
    st = results.config.study
    seeds = results.config.seed_list()
    axes = [p for p, _ in results.axes]
    lines = ["# Study summary", ""]
    if st.description:
        lines += [st.description, ""]
    lines += [f"- cells: {len(results.cells)} ({len(results.cells) - len(results.missing)} "
              f"finished), seeds per cell: S = {len(seeds)}",
              f"- grid: {', '.join(f'`{p}` ({len(v)})' for p, v in results.axes) or 'none'}",
              "- mean ± standard error over seeds; time to goal over successful trials only; "
              "diverged: trials whose true-model simulation diverged (never a success, "
              "metrics NaN); failed (where a trial failed): trials that met the task's "
              "failure test (never a success); non-finite: planner rollouts with a "
              "non-finite cost, summed over trials",
              "- ms/replan: wall time per replan with all S seeds batched, excluding "
              "compilation; † marks a cell whose time includes JIT compilation (the first "
              "cell of a compile group on a host backend)", ""]
    rows = summarize(results)
    show_failed = any(d["failed"] for d in rows)  # only tasks with a failure test fail
    head = ["cell", *axes, "time-avg cost", "final pos. err [m]", "final ori. err [rad]",
            "success", "time to goal [s]", "diverged", *(["failed"] if show_failed else []),
            "non-finite", "ms/replan"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join("---" for _ in head) + "|")
    for d in rows:
        rate = d["success"][0]
        ms = d["planning_ms"][0]
        row = [f"`{d['cell']}`", *[str(d["values"][p]) for p in axes], _fmt(d["time_avg_cost"]),
               _fmt(d["final_position_error"], 3), _fmt(d["final_orientation_error"], 3),
               f"{rate:.0%} ({d['successes']}/{d['n']})", _fmt(d["time_to_goal"], 3),
               f"{d['diverged']}/{d['n']}",
               *([f"{d['failed']}/{d['n']}"] if show_failed else []), str(d["nonfinite_total"]),
               (f"{ms:.1f}" if math.isfinite(ms) else "—") + (" †" if d["includes_jit"] else "")]
        lines.append("| " + " | ".join(row) + " |")
    if results.missing:
        lines += ["", f"Not finished: {len(results.missing)} cell(s): "
                  + ", ".join(f"`{m}`" for m in results.missing)]
    lines += paired.paired_markdown(results, paired_rows)
    return "\n".join(lines) + "\n"


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def trials_csv(results: StudyResults) -> str:
    cols = ["cell", *[p for p, _ in results.axes], "seed", *METRICS]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in results.trials:
        w.writerow([_csv_value(r.get(c, "")) for c in cols])
    return buf.getvalue()


def output_files(results_axes: list[tuple[str, list[Any]]], *, figures: bool = True
                 ) -> list[str]:
    """The file names :func:`write_outputs` writes in a results directory."""
    names = ["trials.csv", "trials.parquet", "paired.csv", "curves.npz", "summary.md"]
    if figures:
        from riskdr_core.study.figures import figure_files

        names += figure_files(results_axes)
    return names


def check_output_paths(out: Path, axes: list[tuple[str, list[Any]]], *,
                       figures: bool = True) -> None:
    """Refuse, before anything is computed, output paths that cannot be written: ``cells``
    or ``study.json`` in the way, an output file name taken by a folder, a read-only folder.

    Raises:
      OutputError: one line naming the path.
    """
    cells = out / "cells"
    if cells.exists() and not cells.is_dir():
        raise OutputError(f"cannot write cells to {str(cells)!r}: a file is in the way "
                          "(remove it or give a new --out directory)")
    for name in ["study.json", "environment.json", *output_files(axes, figures=figures)]:
        p = out / name
        if p.is_dir():
            raise OutputError(f"cannot write {str(p)!r}: it is a directory (remove it or "
                              "give a new --out directory)")
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write to {str(out)!r}: permission denied")


def _parquet_bytes(results: StudyResults) -> bytes | None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = ["cell", *[p for p, _ in results.axes], "seed", *METRICS]
    table = pa.table({c: [r.get(c) for r in results.trials] for c in cols})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def write_outputs(results: StudyResults, *, figures: bool = True) -> list[Path]:
    """Write trials.csv (+ .parquet with pyarrow), paired.csv, curves.npz, summary.md and
    figures, each with write-then-rename (a failed write keeps the previous file).

    Raises:
      OutputError: a file cannot be written (one line; the cells are not touched).
    """
    from riskdr_core.study import paired

    out = results.out_dir
    rows = paired.paired_rows(results)
    written = [out / "trials.csv", out / "paired.csv", out / "curves.npz", out / "summary.md"]
    atomic_write_text(out / "trials.csv", trials_csv(results))
    atomic_write_text(out / "paired.csv", paired.paired_csv(results, rows))
    parquet = _parquet_bytes(results)
    if parquet is not None:
        atomic_write_bytes(out / "trials.parquet", parquet)
        written.append(out / "trials.parquet")
    arrays: dict[str, np.ndarray] = {"cell_ids": np.array(list(results.curves), dtype=str)}
    for cid, cv in results.curves.items():
        for k, v in cv.items():
            arrays[f"{cid}/{k}"] = v
    atomic_write_npz(out / "curves.npz", arrays)
    atomic_write_text(out / "summary.md", summary_markdown(results, rows))
    if figures:
        from riskdr_core.study.figures import make_figures

        written += make_figures(results)
    return written
