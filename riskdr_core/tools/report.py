"""A study's results as one self-contained HTML page (``riskdr report RESULTS_DIR``).

:func:`write_report` reads a results directory through :func:`riskdr_core.load_results` and
the files next to it (``study.json``, ``environment.json``, the figures, ``paired.csv`` when
the study wrote one) and writes ``report.html``: the environment, every figure (PNG embedded
as a ``data:`` URI, captioned, shown at full size on a click), the summary table (``†`` where
a cell's time includes JIT compilation), paired differences (``summary.md``'s table of
``paired.csv``, and the file as a ``data:`` download), per-cell outcomes, every trial, the
study config and, with ``videos=True``, an animated strip of each cell's best and worst seed
(re-simulated, rendered headless). Nothing in the page is fetched from the network; its
tables sort by a click on a column (a few lines of inline JavaScript).
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
import re
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from riskdr_core.tools.report_inputs import csv_readable, optional_json

FIGURE_ORDER = ("fig2a", "fig2b", "cost_vs_")


def data_uri(path: Path, mime: str) -> str:
    """The file's bytes as a ``data:`` URI."""
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def png_width(path: Path) -> int | None:
    """A PNG's width in pixels, from its header (None: not a PNG)."""
    head = path.read_bytes()[:24]
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big")


def figure_files(out: Path, errors: Sequence[str] = ()) -> list[Path]:
    """The PNG figures of a results directory (its root and ``figures/``): Fig. 2a, 2b (one
    per error, in the order of ``errors``, the declared names), then every ``cost_vs_*``,
    then the rest, each group sorted by name."""
    files = sorted({*out.glob("*.png"), *(out / "figures").glob("*.png")},
                   key=lambda p: p.name)
    order = {f"fig2b_{n}_error.png": i for i, n in enumerate(errors)}

    def rank(p: Path) -> tuple[int, int]:
        group = next((i for i, k in enumerate(FIGURE_ORDER) if p.name.startswith(k)),
                     len(FIGURE_ORDER))
        return group, order.get(p.name, len(order))

    return sorted(files, key=rank)


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _fmt(x: Any, digits: int = 4) -> str:
    v = _num(x)
    if v is None:
        return "—" if x is None or isinstance(x, float) else str(x)
    return f"{v:.{digits}g}"


def html_table(head: Sequence[str], rows: Sequence[Sequence[Any]], table_id: str, *,
               wrap: bool = False) -> str:
    """A sortable table. A cell is a value or ``(text, sort_key)``; strings align left.
    Column names may break after ``_`` and ``.``; with ``wrap`` the cells' text may break
    at spaces too (a table of long entries that must fit the page)."""
    cls = "sortable wrap" if wrap else "sortable"
    out = [f'<table class="{cls}" id="{html.escape(table_id)}"><thead><tr>']
    first = rows[0] if rows else [None] * len(head)
    for h, c in zip(head, first, strict=False):
        text = isinstance(c, str) or (isinstance(c, tuple) and c[1] is None
                                      and _num(c[0]) is None)
        name = re.sub(r"([_.])", r"\1<wbr>", html.escape(h))
        out.append(f'<th class="{"text" if text else ""}">{name}</th>')
    out.append("</tr></thead><tbody>")
    for r in rows:
        out.append("<tr>")
        for c in r:
            text, key = c if isinstance(c, tuple) else (c, c)
            left = isinstance(key, str) or (key is None and _num(text) is None)
            cls = ' class="text"' if left else ""
            sort = "" if key is None else f' data-sort="{html.escape(str(key))}"'
            shown = text if isinstance(text, str) else _fmt(text)
            out.append(f"<td{cls}{sort}>{html.escape(shown)}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _summary_table(results: Any) -> str:
    """The summary table of ``summary.md``: mean ± SE where there is a spread, ms/replan
    with its ``†`` (time that includes JIT compilation)."""
    from riskdr_core.study.summary import mean_se_text, planning_text

    def ms(d: dict[str, Any], metric: str, digits: int = 4) -> tuple[str, float | None]:
        return (mean_se_text(d[metric], d["counts"][metric], digits),
                _num(d[metric][0]))

    axes = [p for p, _ in results.axes]
    head = ["cell", *axes, "n", "time-avg cost", *(f"final {e.label}" for e in results.errors),
            "success", "time to goal [s]", "ms/replan"]
    rows = []
    for d in results.summary():
        rate = d["success"][0]
        rows.append([d["cell"], *[str(d["values"][p]) for p in axes], d["n"],
                     ms(d, "time_avg_cost"), *(ms(d, e.metric, 3) for e in results.errors),
                     (f"{rate:.0%} ({d['successes']}/{d['n']})", rate),
                     ms(d, "time_to_goal", 3),
                     (planning_text(d), _num(d["planning_ms"][0]))])
    return html_table(head, rows, "summary")


def _outcomes_table(results: Any) -> str:
    """Per cell: successes, time to goal (successful trials), diverged / failed / non-finite
    counts."""
    has_div = any("diverged" in t for t in results.trials)
    has_fail = any(t.get("failed") for t in results.trials)
    head = ["cell", "seeds", "successes", "time to goal [s] (mean)", "time to goal [s] (min)",
            "time to goal [s] (max)"]
    head += ["diverged"] if has_div else []
    head += ["failed"] if has_fail else []
    head += ["trials with non-finite rollouts", "non-finite rollouts"]
    rows = []
    for c in results.cells:
        ts = results.cell_trials(c.id)
        if not ts:
            continue
        ttg = [v for v in (_num(t.get("time_to_goal")) for t in ts) if v is not None]
        nonf = [_num(t.get("nonfinite")) or 0.0 for t in ts]
        row: list[Any] = [c.id, len(ts), sum(bool(t.get("success")) for t in ts),
                          sum(ttg) / len(ttg) if ttg else None, min(ttg) if ttg else None,
                          max(ttg) if ttg else None]
        if has_div:
            row.append(sum(bool(t.get("diverged")) for t in ts))
        if has_fail:
            row.append(sum(bool(t.get("failed")) for t in ts))
        row += [sum(v > 0 for v in nonf), int(sum(nonf))]
        rows.append(row)
    return html_table(head, rows, "outcomes")


def _trials_table(results: Any) -> str:
    if not results.trials:
        return '<p class="note">No finished trials.</p>'
    cols = list(results.trials[0])
    rows = [[("yes" if v else "no", int(v)) if isinstance(v, bool) else
             (v if isinstance(v, str) else (_fmt(v), _num(v))) for v in
             (t.get(c) for c in cols)] for t in results.trials]
    return html_table(cols, rows, "trials")


def _csv_number(v: str) -> Any:
    """A ``paired.csv`` field as written: an int, a float (``nan`` too) or the text."""
    for kind in (int, float):
        try:
            return kind(v)
        except ValueError:
            pass
    return v


def _code(text: str) -> str:
    """Plain text with ``code`` spans in backticks, as HTML."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def _paired_table(out: Path, results: Any) -> dict[str, Any] | None:
    """``paired.csv`` as the table of ``summary.md``
    (:func:`riskdr_core.study.paired.paired_table`), its notes and the file as a
    ``data:`` link; a file whose columns this version does not know is shown as written
    (numbers rounded). None without ``paired.csv``."""
    from riskdr_core.study import paired

    path = out / "paired.csv"
    if not path.is_file():
        return None
    with path.open(newline="") as f:
        rows = [r for r in csv.reader(f) if r]
    if not rows:
        return None
    head, body = rows[0], rows[1:]
    notes = [_code(n) for n in paired.paired_notes(results)]
    known = {"cell", "reference", "n_trials", "time_avg_cost_mean_diff"} <= set(head)
    if known:
        flats = [dict(zip(head, map(_csv_number, r), strict=False)) for r in body]
        head, table = paired.paired_table(results, flats)
        # a CI breaks after its mean, never inside its brackets
        cells: list[list[Any]] = [[t.replace(", ", ",\u00a0") for t in r] for r in table]
    else:
        notes = ["paired.csv has columns this version of riskdr does not know; shown as "
                 "written"]
        cells = [[(_fmt(v), _num(v)) if _num(v) is not None else v for v in r] for r in body]
    return {"table": html_table(head, cells, "paired", wrap=True), "notes": notes,
            "csv": data_uri(path, "text/csv")}


def _videos(results: Any, log: Callable[[str], None]) -> tuple[list[dict[str, Any]], str]:
    """Best and worst seed (by time-averaged cost) of each cell, re-simulated and rendered
    headless to an animated GIF; ``([], note)`` when no GL is available."""
    from riskdr_core.experiment import render
    from riskdr_core.experiment.runner import run_episode

    strips: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in results.cells:
            ts = [t for t in results.cell_trials(c.id) if _num(t.get("time_avg_cost"))
                  is not None]
            if not ts:
                continue
            ts.sort(key=lambda t: float(t["time_avg_cost"]))
            picks = [("best", ts[0])] + ([("worst", ts[-1])] if len(ts) > 1 else [])
            seeds = []
            for which, t in picks:
                cfg = c.config.model_copy(update={"seed": int(t["seed"])})
                log(f"report: simulating {c.id} seed {t['seed']} ({which}) for its strip")
                run = run_episode(cfg, None, video=False, log=log)
                qpos = run.result.records.qpos[0]
                period = cfg.episode.replan_period
                step = max(1, round(0.04 / period))  # 25 frames per second of episode
                gif = Path(tmp) / f"{c.id}-{which}.gif"
                msg = render.render_video(cfg.task.name, cfg.task.config, qpos[::step], gif,
                                          fps=max(1, round(1.0 / (period * step))))
                if msg:
                    return [], msg
                seeds.append({"which": which, "seed": t["seed"],
                              "cost": _fmt(t["time_avg_cost"]),
                              "uri": data_uri(gif, "image/gif")})
            strips.append({"cell": c.id, "seeds": seeds})
    return strips, ""


def render_report(results_dir: str | Path, *, videos: bool = False,
                  log: Callable[[str], None] = print) -> str:
    """The report page of a results directory, as HTML text."""
    import jinja2

    from riskdr_core import load_results
    from riskdr_core.study.figures import figure_caption
    from riskdr_core.study.provenance import distinct_provenance

    out = Path(results_dir)
    results = load_results(out)
    rec = json.loads((out / "study.json").read_text())
    # optional files: a damaged one is left out with a note (report_inputs)
    env = optional_json(out / "environment.json", log, "the study's next run rewrites it")
    paired = (_paired_table(out, results) if csv_readable(
        out / "paired.csv", log, "riskdr plot rewrites it") else None)
    strips, note = (_videos(results, log) if videos else (None, ""))
    if videos and note:
        log(note)
    st = results.config.study
    loader = jinja2.PackageLoader("riskdr_core", "templates")
    jenv = jinja2.Environment(loader=loader, autoescape=True, undefined=jinja2.StrictUndefined)
    page = jenv.get_template("report.html.j2")
    safe = jinja2.utils.markupsafe.Markup
    return page.render(
        title=f"riskdr study: {out.resolve().name}", description=st.description,
        n_cells=len(results.cells), n_finished=len(results.cells) - len(results.missing),
        n_seeds=len(rec.get("seeds", [])), axes=rec.get("axes", []),
        results_dir=str(out), missing=results.missing, env=env,
        provenance=distinct_provenance(rec),
        riskdr_version=rec.get("riskdr_version", "unknown"),
        figures=[{"name": p.stem, "file": p.name, "uri": data_uri(p, "image/png"),
                  "width": png_width(p), "caption": figure_caption(p.stem, results.errors)}
                 for p in figure_files(out, results.error_names)],
        summary_table=safe(_summary_table(results)), errors=results.errors,
        any_jit=any(bool((t or {}).get("includes_jit")) for t in results.timing.values()),
        paired=paired and {**paired, "table": safe(paired["table"]),
                           "notes": [safe(n) for n in paired["notes"]]},
        outcomes_table=safe(_outcomes_table(results)), n_trials=len(results.trials),
        trials_table=safe(_trials_table(results)), videos=strips, videos_note=note,
        config_json=json.dumps(rec.get("config", {}), indent=2, sort_keys=True))


def write_report(results_dir: str | Path, out: str | Path | None = None, *,
                 videos: bool = False, log: Callable[[str], None] = print) -> Path:
    """Write ``report.html`` (default: into the results directory); returns its path.

    Raises:
      ConfigError: not a study results directory (or its ``study.json`` is damaged), or
        ``out`` is a directory or lies in something that is not one.
      OutputError: the file or its folder cannot be written.
    """
    from riskdr_core.experiment.results import atomic_write_text, prepare_out_file

    path = Path(out) if out is not None else Path(results_dir) / "report.html"
    if out is not None:  # before the page is drawn (--videos simulates)
        prepare_out_file(path)
    text = render_report(results_dir, videos=videos, log=log)
    prepare_out_file(path, "--out" if out is not None else "report file")
    atomic_write_text(path, text)
    return path


__all__ = ["figure_files", "html_table", "png_width", "render_report", "write_report"]
