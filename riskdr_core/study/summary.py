"""The study's output files: ``summary.md``, ``trials.csv`` and the rest.

:func:`summary_markdown` and :func:`trials_csv` render the tables of
:mod:`riskdr_core.study.tables` (:func:`summarize`: each finished cell's mean ± SE of every
metric); :func:`write_outputs` writes every output file of a results directory (tables,
curves, figures). The columns follow the errors the task declares (``final_<name>_error``).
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
from riskdr_core.protocols import ErrorSpec
from riskdr_core.study import paired
from riskdr_core.study.figures import figure_files, make_figures
from riskdr_core.study.store import atomic_write_npz
from riskdr_core.study.tables import StudyResults, error_metric, summarize


def mean_se_text(ms: tuple[float, float], n: int = 2, digits: int = 4) -> str:
    """``"mean ± se"`` (``digits`` significant digits of the mean); the mean alone where
    there is no spread to show (``n``, the finite values, below 2), ``—`` without one."""
    m, se = ms
    if not math.isfinite(m):
        return "—"
    if n < 2 or not math.isfinite(se):
        return f"{m:.{digits}g}"
    return f"{m:.{digits}g} ± {se:.2g}"


def planning_text(d: dict[str, Any]) -> str:
    """A cell's ms/replan (one wall-time measurement of all seeds batched, so no spread),
    marked ``†`` where it includes JIT compilation; ``d`` a row of :func:`summarize`."""
    ms = d["planning_ms"][0]
    return (f"{ms:.1f}" if math.isfinite(ms) else "—") + (" †" if d["includes_jit"] else "")


def _fmt(d: dict[str, Any], metric: str, digits: int = 4) -> str:
    return mean_se_text(d[metric], d["counts"][metric], digits)


def summary_markdown(results: StudyResults,
                     paired_rows: list[dict[str, Any]] | None = None) -> str:
    """``summary.md``: mean ± SE per cell, then the paired differences of each cell against
    its reference (:mod:`riskdr_core.study.paired`; ``paired_rows`` as
    :func:`~riskdr_core.study.paired.paired_rows` gives them, computed when None)."""
    st = results.config.study
    seeds = results.config.seed_list()
    axes = [p for p, _ in results.axes]
    lines = ["# Study summary", ""]
    rows = summarize(results)
    show_scores = any(d["nonfinite_scores_total"] is not None for d in rows)  # riskdr 0.3+
    if st.description:
        lines += [st.description, ""]
    lines += [f"- cells: {len(results.cells)} ({len(results.cells) - len(results.missing)} "
              f"finished), seeds per cell: S = {len(seeds)}",
              f"- grid: {', '.join(f'`{p}` ({len(v)})' for p, v in results.axes) or 'none'}",
              "- mean ± standard error over seeds (the mean alone where one value is "
              "finite); time to goal over successful trials only; "
              "diverged: trials whose true-model simulation diverged (never a success, "
              "metrics NaN); failed (where a trial failed): trials that met the task's "
              "failure test (never a success); non-finite: planner rollouts with a "
              "non-finite cost, summed over trials"
              + ("; non-finite scores: tapes whose risk score was non-finite (never "
                 "chosen), summed over trials" if show_scores else ""),
              "- ms/replan: wall time per replan with all S seeds batched, excluding "
              "compilation; † marks a cell whose time includes JIT compilation (the first "
              "cell of a compile group on a host backend)", ""]
    show_failed = any(d["failed"] for d in rows)  # only tasks with a failure test fail
    head = ["cell", *axes, "time-avg cost", *(f"final {e.label}" for e in results.errors),
            "success", "time to goal [s]", "diverged", *(["failed"] if show_failed else []),
            "non-finite", *(["non-finite scores"] if show_scores else []), "ms/replan"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join("---" for _ in head) + "|")
    for d in rows:
        rate = d["success"][0]
        row = [f"`{d['cell']}`", *[str(d["values"][p]) for p in axes],
               _fmt(d, "time_avg_cost"), *(_fmt(d, error_metric(e.name), 3)
                                           for e in results.errors),
               f"{rate:.0%} ({d['successes']}/{d['n']})", _fmt(d, "time_to_goal", 3),
               f"{d['diverged']}/{d['n']}",
               *([f"{d['failed']}/{d['n']}"] if show_failed else []), str(d["nonfinite_total"]),
               *([_or_dash(d["nonfinite_scores_total"])] if show_scores else []),
               planning_text(d)]
        lines.append("| " + " | ".join(row) + " |")
    lines += _realtime_table(rows, axes)
    if results.missing:
        lines += ["", f"Not finished: {len(results.missing)} cell(s): "
                  + ", ".join(f"`{m}`" for m in results.missing)]
    lines += _errors_note(results.errors)
    lines += paired.paired_markdown(results, paired_rows)
    return "\n".join(lines) + "\n"


def _realtime_table(rows: list[dict[str, Any]], axes: list[str]) -> list[str]:
    """The timing of the realtime cells (``episode.mode = "realtime"``): mean ± SE over
    seeds of the achieved replan rate, the latency percentiles and the missed deadlines."""
    rt = [d for d in rows if "replan_hz" in d and d["counts"]["replan_hz"]]
    if not rt:
        return []
    head = ["cell", *axes, "replans [Hz]", "latency median [ms]", "p95 [ms]", "max [ms]",
            "missed deadlines"]
    out = ["", "Real time (cells with `episode.mode = \"realtime\"`; per trial, then mean "
           "± SE over seeds):", "", "| " + " | ".join(head) + " |",
           "|" + "|".join("---" for _ in head) + "|"]
    for d in rt:
        row = [f"`{d['cell']}`", *[str(d["values"][p]) for p in axes],
               *(_fmt(d, m, 3) for m in ("replan_hz", "latency_ms_median", "latency_ms_p95",
                                         "latency_ms_max", "missed_deadlines"))]
        out.append("| " + " | ".join(row) + " |")
    return out


def _or_dash(value: int | None) -> str:
    return "—" if value is None else str(value)


def _errors_note(errors: tuple[ErrorSpec, ...]) -> list[str]:
    """A line per declared error: what it measures and its goal bound."""
    described = [e for e in errors if e.description or e.goal is not None]
    if not described:
        return []
    lines = ["", "Errors (declared by the task):"]
    for e in described:
        goal = f"; goal below {e.goal:g}{' ' + e.unit if e.unit else ''}" if e.goal else ""
        lines.append(f"- `{e.name}`: {e.description or e.label}{goal}")
    return lines


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def trials_csv(results: StudyResults) -> str:
    """``trials.csv``: ``cell``, the grid axes, ``seed`` and the metrics
    (:attr:`StudyResults.metrics`: ``final_<name>_error`` per declared error)."""
    cols = ["cell", *[p for p, _ in results.axes], "seed", *results.metrics]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in results.trials:
        w.writerow([_csv_value(r.get(c, "")) for c in cols])
    return buf.getvalue()


def output_files(results_axes: list[tuple[str, list[Any]]], *, figures: bool = True,
                 errors: list[str] | tuple[str, ...] = ()) -> list[str]:
    """The file names :func:`write_outputs` writes in a results directory (``errors``: the
    declared error names, which name the ``fig2b_<name>_error`` figures)."""
    names = ["trials.csv", "trials.parquet", "paired.csv", "curves.npz", "summary.md"]
    if figures:
        names += figure_files(results_axes, errors)
    return names


def check_output_paths(out: Path, axes: list[tuple[str, list[Any]]], *,
                       figures: bool = True, errors: list[str] | tuple[str, ...] = ()
                       ) -> None:
    """Refuse, before anything is computed, output paths that cannot be written: ``cells``
    or ``study.json`` in the way, an output file name taken by a folder, a read-only folder.

    Raises:
      OutputError: one line naming the path.
    """
    cells = out / "cells"
    if cells.exists() and not cells.is_dir():
        raise OutputError(f"cannot write cells to {str(cells)!r}: a file is in the way "
                          "(remove it or give a new --out directory)")
    for name in ["study.json", "environment.json",
                 *output_files(axes, figures=figures, errors=errors)]:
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
    cols = ["cell", *[p for p, _ in results.axes], "seed", *results.metrics]
    def column(c: str) -> Any:
        values = [r.get(c) for r in results.trials]
        try:
            return pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # a grid axis of mixed types
            return pa.array([None if v is None else str(v) for v in values])

    table = pa.table({c: column(c) for c in cols})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def write_outputs(results: StudyResults, *, figures: bool = True) -> list[Path]:
    """Write trials.csv (+ .parquet with pyarrow), paired.csv, curves.npz, summary.md and
    figures, each with write-then-rename (a failed write keeps the previous file).

    Raises:
      OutputError: a file cannot be written (one line; the cells are not touched).
    """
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
        written += make_figures(results)
    return written


__all__ = ["check_output_paths", "mean_se_text", "output_files", "planning_text", "summarize",
           "summary_markdown", "trials_csv", "write_outputs"]
