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

from riskdr_core.results import atomic_write_text
from riskdr_core.study.stats import mean_se
from riskdr_core.study.store import METRICS, StudyResults, atomic_write_npz, row_value


def summarize(results: StudyResults) -> list[dict[str, Any]]:
    """Per finished cell: grid labels, ``n`` and ``(mean, se)`` of each metric.

    ``success`` is the success rate (mean of 0/1 over seeds, SE with ddof = 1);
    ``time_to_goal`` averages the trials that reached the goal only.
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
              "ms/replan: wall time per replan with all S seeds batched (excl. compile)", ""]
    head = ["cell", *axes, "time-avg cost", "final pos. err [m]", "final ori. err [rad]",
            "success", "time to goal [s]", "ms/replan"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join("---" for _ in head) + "|")
    for d in summarize(results):
        rate = d["success"][0]
        row = [f"`{d['cell']}`", *[str(d["values"][p]) for p in axes], _fmt(d["time_avg_cost"]),
               _fmt(d["final_position_error"], 3), _fmt(d["final_orientation_error"], 3),
               f"{rate:.0%} ({d['successes']}/{d['n']})", _fmt(d["time_to_goal"], 3),
               f"{d['planning_ms'][0]:.1f}"]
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


def write_outputs(results: StudyResults, *, figures: bool = True) -> list[Path]:
    """Write trials.csv (+ .parquet with pyarrow), paired.csv, curves.npz, summary.md and
    figures."""
    from riskdr_core.study import paired

    out = results.out_dir
    rows = paired.paired_rows(results)
    written = [out / "trials.csv", out / "paired.csv", out / "curves.npz", out / "summary.md"]
    atomic_write_text(out / "trials.csv", trials_csv(results))
    atomic_write_text(out / "paired.csv", paired.paired_csv(results, rows))
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        cols = ["cell", *[p for p, _ in results.axes], "seed", *METRICS]
        table = pa.table({c: [r.get(c) for r in results.trials] for c in cols})
        tmp = out / f".trials.parquet.{os.getpid()}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, out / "trials.parquet")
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
