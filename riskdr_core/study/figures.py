"""Study figures: ``fig2a_cost``, ``fig2b_<name>_error`` and ``cost_vs_<param>``.

Each figure is written as PNG and PDF by :mod:`riskdr_core.experiment.plots` from a study's
:class:`~riskdr_core.study.tables.StudyResults`. Fig. 2b is drawn once per error the task
declares (:class:`~riskdr_core.ErrorSpec`): ``fig2b_<name>_error``. The robustness, budget
and risk-spectrum figures are :mod:`riskdr_core.study.sweep_figures`'.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from riskdr_core.experiment.grid import DOMAINS_AXIS, Cell, plugin_field
from riskdr_core.protocols import ErrorSpec
from riskdr_core.study.stats import curve_mean_se
from riskdr_core.study.sweep_figures import (
    make_sweep_figures,
    mismatch_name,
    sweep_caption,
    sweep_stems,
)
from riskdr_core.study.tables import StudyResults, summarize

# ------------------------------------------------------------------------------ figures
_RISK_NAMES = {"mean": "mean (average)", "max": "max (pessimistic)",
               "min": "min (optimistic)"}


def _display(path: str, label: str) -> str:
    if path in ("risk.name", "risk"):
        return _RISK_NAMES.get(label, label)
    return label


def _series_label(cell: Cell, paths: list[str]) -> str:
    return ", ".join(_display(p, cell.labels[p]) for p in paths) or "all"


def _tick(cell: Cell, path: str) -> str:
    v = cell.values[path]
    if isinstance(v, int | float) and not isinstance(v, bool):
        return f"{v:g}"
    return _display(path, cell.labels[path])


def _x_axis(results: StudyResults) -> str | None:
    paths = [p for p, _ in results.axes]
    if DOMAINS_AXIS in paths:
        return DOMAINS_AXIS
    return paths[0] if paths else None


def _axis_title(path: str) -> str:
    return {"episode.domains": "randomized domains R", "risk.name": "risk operator",
            "planner.samples": "samples K"}.get(path, path)


def _numeric_axes(axes: list[tuple[str, list]]) -> list[str]:
    out = []
    for path, values in axes:
        if path == DOMAINS_AXIS or len(values) < 2 or plugin_field(path) or mismatch_name(
                path):  # a mismatch axis has its robustness figure
            continue
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            out.append(path)
    return out


def _sweep_stems(axes: list[tuple[str, list]]) -> dict[str, str]:
    """Numeric axis path -> the stem of its ``cost_vs_<param>`` figure."""
    paths = _numeric_axes(axes)
    names = [p.rsplit(".", 1)[-1] for p in paths]
    return {p: f"cost_vs_{n}" if names.count(n) == 1 else f"cost_vs_{p}".replace(".", "_")
            for p, n in zip(paths, names, strict=True)}


def figure_files(axes: list[tuple[str, list]], errors: list[str] | tuple[str, ...] = ()
                 ) -> list[str]:
    """The file names :func:`make_figures` writes for a study with these grid axes whose
    task declares the errors ``errors`` (names, in order)."""
    stems = ["fig2a_cost", *(f"fig2b_{n}_error" for n in errors),
             *_sweep_stems(axes).values(), *sweep_stems(axes)]
    return [f"{s}.{ext}" for s in stems for ext in ("png", "pdf")]


def figure_caption(stem: str, errors: Sequence[ErrorSpec] = ()) -> str:
    """What the figure ``stem`` (``fig2a_cost``, ``fig2b_<name>_error``,
    ``cost_vs_<param>``) shows, in a sentence; ``errors``: the declared errors (their
    labels). Another stem is its own caption."""
    if stem == "fig2a_cost":
        return ("Fig. 2a: time-averaged total cost of each cell (mean ± SE over seeds), one "
                "cluster of bars per R (or per value of the first grid axis)")
    for e in errors:
        if stem == f"fig2b_{e.curve}":
            goal = f"; dashed: the goal bound {e.goal:g}" if e.goal is not None else ""
            return (f"Fig. 2b: {e.label} over time (mean ± SE over seeds; with an R axis "
                    f"one panel per selected R){goal}")
    if stem.startswith("cost_vs_"):
        return (f"Time-averaged total cost against {stem.removeprefix('cost_vs_')} "
                "(mean ± SE over seeds), one line per value of the other axes")
    return sweep_caption(stem) or stem


def default_figure_domains(values: list[int]) -> list[int]:
    """Up to three R values for fig2b: the smallest, a middle one and the largest."""
    v = sorted(set(values))
    if len(v) <= 3:
        return v
    return [v[0], v[len(v) // 2], v[-1]]


def make_figures(results: StudyResults) -> list[Path]:
    """fig2a_cost, fig2b_<name>_error per declared error and cost_vs_<param> (PNG + PDF),
    from results' finished cells; the figures of :func:`figure_files` it does not draw
    (none where no cell is finished) are removed from ``results.out_dir``."""
    written = _draw(results)
    # a figure this study draws no more (its cells are gone or unfinished) is removed, so
    # that no page shows figures of cells that are not there
    # (the errors are the cells' task's: with no cell left, any fig2b_<name>_error)
    drawn = {p.name for p in written}
    names = {*figure_files(results.axes, results.error_names),
             *(p.name for ext in ("png", "pdf")
               for p in results.out_dir.glob(f"fig2b_*_error.{ext}"))}
    for name in sorted(names - drawn):
        (results.out_dir / name).unlink(missing_ok=True)
    return written


def _draw(results: StudyResults) -> list[Path]:
    from riskdr_core.experiment import plots
    out = results.out_dir
    stats = {d["cell"]: d for d in summarize(results)}
    done = [c for c in results.cells if c.id in stats]
    if not done:
        return []
    written: list[Path] = []
    xpath = _x_axis(results)
    others = [p for p, _ in results.axes if p != xpath]

    # fig2a: time-averaged cost ± SE, one cluster of bars per R (or first-axis value), one
    # bar per series
    clusters = list(dict.fromkeys(_tick(c, xpath) for c in results.cells)) if xpath else ["all"]
    series = list(dict.fromkeys(_series_label(c, others) for c in results.cells))
    mean = np.full((len(clusters), len(series)), np.nan)
    se = np.full_like(mean, np.nan)
    for c in done:
        ci = clusters.index(_tick(c, xpath)) if xpath else 0
        si = series.index(_series_label(c, others))
        mean[ci, si], se[ci, si] = stats[c.id]["time_avg_cost"]
    n_seeds = len(results.config.seed_list())
    written += plots.clustered_bar_plot(
        clusters, series, mean, se, out / "fig2a_cost",
        xlabel=_axis_title(xpath) if xpath else "", ylabel="time-averaged total cost",
        title=f"time-averaged cost (± SE, S = {n_seeds})",
        legend_title=", ".join(_axis_title(p) for p in others) or None)

    # fig2b: each declared error over time ± SE, one panel per selected R
    if xpath == DOMAINS_AXIS:
        rs = results.config.study.figure_domains or default_figure_domains(
            [c.config.episode.domains for c in results.cells])
        panel_cells = [(f"R = {r}", [c for c in done if c.config.episode.domains == r])
                       for r in rs]
        line_paths = others
    else:
        panel_cells = [("", done)]
        line_paths = [p for p, _ in results.axes]
    for err in results.errors:
        panels = []
        for title, members in panel_cells:
            lines = []
            for c in members:
                cv = results.curves[c.id]
                if err.curve not in cv:  # a cell of a task without this error
                    continue
                m, s = curve_mean_se(np.asarray(cv[err.curve], float))
                lines.append((_series_label(c, line_paths), np.asarray(cv["time"]), m, s))
            panels.append((title, lines))
        written += plots.band_plot(panels, out / f"fig2b_{err.curve}", xlabel="time [s]",
                                   ylabel=err.label, goal=err.goal)

    # cost vs each swept numeric parameter, one line per value of the other axes
    for path, stem in _sweep_stems(results.axes).items():
        name = path.rsplit(".", 1)[-1]
        rest = [p for p, _ in results.axes if p != path]
        xs = [v for p, vals in results.axes if p == path for v in vals]
        by_line: dict[str, list[float]] = {}
        by_line_se: dict[str, list[float]] = {}
        for c in results.cells:
            lab = _series_label(c, rest)
            by_line.setdefault(lab, [np.nan] * len(xs))
            by_line_se.setdefault(lab, [np.nan] * len(xs))
            if c.id in stats:
                i = xs.index(c.values[path])
                by_line[lab][i], by_line_se[lab][i] = stats[c.id]["time_avg_cost"]
        lines = [(lab, np.asarray(xs, float), np.asarray(by_line[lab]),
                  np.asarray(by_line_se[lab])) for lab in by_line]
        written += plots.sweep_plot(lines, out / stem, xlabel=path,
                                    ylabel="time-averaged total cost",
                                    title=f"cost vs {name} (± SE)")
    # robustness, compute-budget frontier and risk spectrum, where the grid has them
    written += make_sweep_figures(results, _series_label)
    return written
