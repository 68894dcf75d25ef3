"""Sweep figures: robustness curves, compute-budget frontiers and the risk spectrum.

Each is drawn when a study's grid has what it plots (:func:`sweep_stems`), as PNG and PDF
(:func:`riskdr_core.experiment.plots.panel_plot`), with 95 % intervals over the seeds: the
mean time-averaged cost with its percentile bootstrap CI, the success rate with its
Wilson interval (:func:`~riskdr_core.study.stats.proportion_ci`).

* ``robustness_<name>``: for a grid axis ``mismatch.<name>.value`` (the true model's
  parameter, :mod:`riskdr_core.spc.mismatch`), cost and success against it, one line per
  value of the other axes (at ``R = 0`` one line, as every operator plans alike there),
  one column of panels per value of another mismatch axis;
* ``budget_frontier``: for ``planner.samples`` × ``episode.domains`` cells that share a
  product ``K·R`` (``study.budget``), one row per product: cost, success and the
  measured ms per replan against the split (``K``, with ``R`` under it), one line per
  value of the other axes, and the nominal planner (``R = 0``) at the same ``K`` dashed;
* ``risk_spectrum``: for risk operators swept over one numeric option (``cvar`` over
  ``alpha`` with each ``tail``, ``entropic`` over ``gamma``), cost and success against
  the option, one row per ``R``, with the operators without a swept option (``mean``,
  ``max``, ``min``) and ``R = 0`` as dashed reference lines.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.experiment.grid import DOMAINS_AXIS, Cell
from riskdr_core.study.stats import bootstrap_ci, proportion_ci
from riskdr_core.study.tables import StudyResults

SAMPLES_AXIS = "planner.samples"
BUDGET_STEM = "budget_frontier"
SPECTRUM_STEM = "risk_spectrum"
Label = Callable[[Cell, list[str]], str]
"""``label(cell, paths)``: the display label of a cell's values on ``paths``."""


def is_risk_axis(path: str) -> bool:
    """``risk``, ``risk.name`` or a ``risk.config.*`` option."""
    return path == "risk" or path.startswith("risk.")


def mismatch_name(path: str) -> str | None:
    """``friction`` for the axis ``mismatch.friction.value``, else None."""
    parts = path.split(".")
    return parts[1] if len(parts) == 3 and parts[0] == "mismatch" and parts[2] == "value" else None


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


# --------------------------------------------------------------------------- which ones
def _frontiers(pairs: list[tuple[int, int]]) -> list[int]:
    """Products ``K·R`` (``R >= 1``) that two or more K share, ascending."""
    ks: dict[int, set[int]] = {}
    for k, r in pairs:
        if r >= 1:
            ks.setdefault(k * r, set()).add(k)
    return sorted(p for p, s in ks.items() if len(s) > 1)


def _families(refs: list[tuple[str, dict[str, Any]]]) -> dict[tuple, str | None]:
    """Risk family (name and non-numeric options) -> its one swept numeric option, or None
    (no option varies, or several do)."""
    by: dict[tuple, list[dict[str, Any]]] = {}
    for name, config in refs:
        static = tuple(sorted((k, str(v)) for k, v in config.items() if not _number(v)))
        by.setdefault((name, static), []).append(config)
    out: dict[tuple, str | None] = {}
    for fam, configs in by.items():
        keys = sorted({k for c in configs for k, v in c.items() if _number(v)})
        varying = [k for k in keys if len({c.get(k) for c in configs}) > 1]
        out[fam] = varying[0] if len(varying) == 1 else None
    return out


def sweep_stems(axes: list[tuple[str, list[Any]]]) -> list[str]:
    """The stems of the sweep figures a study with these grid axes gets (its cells decide
    in the end: a study whose budget pairs no two K at one product draws no frontier)."""
    stems = [f"robustness_{n}" for p, v in axes if (n := mismatch_name(p)) and len(v) > 1]
    by = dict(axes)
    if SAMPLES_AXIS in by and DOMAINS_AXIS in by and _frontiers(
            list(product(by[SAMPLES_AXIS], by[DOMAINS_AXIS]))):
        stems.append(BUDGET_STEM)
    refs = [(v["name"], dict(v.get("config") or {})) for v in by.get("risk", [])
            if isinstance(v, dict)]
    numeric = any(p.startswith("risk.config.") and len(v) > 1 and all(map(_number, v))
                  for p, v in axes)
    if numeric or any(_families(refs).values()):
        stems.append(SPECTRUM_STEM)
    return stems


def sweep_caption(stem: str) -> str | None:
    """What a sweep figure shows, in a sentence (None for another stem)."""
    ci = "95 % CIs: bootstrap for the mean cost, Wilson for the success rate"
    if stem.startswith("robustness_"):
        return (f"Robustness: time-averaged cost and success rate against the true model's "
                f"{stem.removeprefix('robustness_')} (mismatch), one line per operator; {ci}")
    if stem == BUDGET_STEM:
        return ("Compute-budget frontier: cost, success and ms per replan against the split "
                "of a fixed K·R between tapes K and domains R (dashed: the nominal planner, "
                f"R = 0, at the same K); {ci}")
    if stem == SPECTRUM_STEM:
        return ("Risk spectrum: cost and success against each operator's swept option "
                f"(CVaR's alpha per tail, entropic's gamma), per R; dashed: mean, max, min "
                f"and R = 0; {ci}")
    return None


# ------------------------------------------------------------------------------ points
def _point(results: StudyResults, cell: Cell) -> dict[str, Any]:
    """Cost ``(mean, lo, hi)``, success ``(rate, lo, hi)`` and ms per replan of a cell."""
    rows = results.cell_trials(cell.id)
    cost = np.asarray([r.get("time_avg_cost", math.nan) for r in rows], float)
    finite = cost[np.isfinite(cost)]
    m = float(finite.mean()) if finite.size else math.nan
    k = sum(bool(r.get("success")) for r in rows)
    rate = k / len(rows) if rows else math.nan
    timing = results.timing.get(cell.id, {})
    ms = [r.get("planning_ms", math.nan) for r in rows]
    return {"cost": (m, *bootstrap_ci(finite)), "success": (rate, *proportion_ci(k, len(rows))),
            "ms": float(np.nanmean(ms)) if rows else math.nan,
            "jit": bool(timing.get("includes_jit", False))}


def _line(label: str, xs: list[float], pts: list[dict[str, Any]], metric: str
          ) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    v = np.asarray([p[metric] for p in pts], float).reshape(len(pts), 3)
    return label, np.asarray(xs, float), v[:, 0], v[:, 1], v[:, 2]


_YLABEL = {"cost": "time-averaged cost", "success": "success rate"}


# -------------------------------------------------------------------------- robustness
def _robustness(results: StudyResults, done: list[Cell], path: str, label: Label,
                out: Path) -> list[Path]:
    name = mismatch_name(path)
    others = [p for p, _ in results.axes if p != path]
    columns = [p for p in others if mismatch_name(p)]
    line_paths = [p for p in others if p not in columns]
    plain = [p for p in line_paths if not is_risk_axis(p)]
    groups: dict[str, dict[str, list[tuple[float, dict[str, Any]]]]] = {}
    for c in done:
        col = label(c, columns) if columns else ""
        zero = c.config.episode.domains == 0  # every operator plans alike at R = 0
        key = (label(c, plain) + " (nominal)") if zero and DOMAINS_AXIS in plain else label(
            c, line_paths)
        pts = groups.setdefault(col, {}).setdefault(key, [])
        x = float(c.values[path])
        if all(x != xx for xx, _ in pts):
            pts.append((x, _point(results, c)))
    scale = all(c.config.mismatch[name].mode == "scale" for c in done)
    xs = sorted({float(c.values[path]) for c in done})
    panels = []
    for metric in ("cost", "success"):
        row = []
        for col, lines in groups.items():
            drawn = [_line(k, [x for x, _ in v], [p for _, p in v], metric)
                     for k, v in lines.items()]
            row.append({"lines": drawn, "title": col, "ylabel": _YLABEL[metric],
                        "xlabel": f"true model's {name}" + (" (x drawn value)" if scale else ""),
                        "xscale": "log" if scale else "linear",
                        "xticks": (xs, [f"{x:g}" for x in xs]), "vline": 1.0 if scale else None})
        panels.append(row)
    from riskdr_core.experiment import plots

    return plots.panel_plot(panels, out / f"robustness_{name}",
                            title=f"robustness to the true model's {name} (95 % CIs)")


# ------------------------------------------------------------------------------ budget
def _budget(results: StudyResults, done: list[Cell], label: Label, out: Path) -> list[Path]:
    pairs = [(c.config.planner.samples, c.config.episode.domains) for c in done]
    totals = _frontiers(pairs)
    if not totals:
        return []
    others = [p for p, _ in results.axes if p not in (SAMPLES_AXIS, DOMAINS_AXIS)]
    plain = [p for p in others if not is_risk_axis(p)]
    pts = {c.id: _point(results, c) for c in done}
    panels = []
    for total in totals:
        cells = [c for c in done if c.config.episode.domains >= 1
                 and c.config.planner.samples * c.config.episode.domains == total]
        ks = sorted({c.config.planner.samples for c in cells})
        nominal = [c for c in done if c.config.episode.domains == 0
                   and c.config.planner.samples in ks]
        lines: dict[str, list[Cell]] = {}
        for c in cells:
            lines.setdefault(label(c, others) if others else f"K·R = {total}", []).append(c)
        for c in nominal:
            key = ", ".join(filter(None, ["R = 0", label(c, plain) if plain else ""]))
            group = lines.setdefault(f"{key} (nominal)", [])
            if all(g.config.planner.samples != c.config.planner.samples for g in group):
                group.append(c)
        ticks = (ks, [f"{k}\nR {total // k}" for k in ks])
        row = []
        for metric in ("cost", "success"):
            drawn = [_line(lab, [c.config.planner.samples for c in cs],
                           [pts[c.id] for c in cs], metric) for lab, cs in lines.items()]
            row.append({"lines": drawn, "ylabel": _YLABEL[metric], "xscale": "log",
                        "xticks": ticks, "title": f"K·R = {total}",
                        "xlabel": "samples K (domains R below)"})
        row.append({"lines": _ms_lines(cells, nominal, pts, total), "xscale": "log",
                    "xticks": ticks, "title": f"K·R = {total}", "ylabel": "ms per replan",
                    "xlabel": "samples K (domains R below)"})
        panels.append(row)
    from riskdr_core.experiment import plots

    return plots.panel_plot(panels, out / BUDGET_STEM,
                            title="compute-budget frontier: the same K·R split between "
                                  "tapes and domains (95 % CIs)")


def _ms_lines(cells: list[Cell], nominal: list[Cell], pts: dict[str, dict[str, Any]],
              total: int) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """ms per replan at each K: the fastest cell there whose time excludes compilation
    (else the fastest; † in the label), for the product's cells and the nominal ones."""
    out = []
    for name, members in ((f"K·R = {total}", cells), ("R = 0 (nominal)", nominal)):
        by: dict[int, list[dict[str, Any]]] = {}
        for c in members:
            by.setdefault(c.config.planner.samples, []).append(pts[c.id])
        if not by:
            continue
        ks = sorted(by)
        ys, jit = [], False
        for k in ks:
            clean = [p["ms"] for p in by[k] if not p["jit"]]
            jit |= not clean
            ys.append(min(clean or [p["ms"] for p in by[k]]))
        y = np.asarray(ys, float)
        lab = name.replace(" (nominal)", "") + (" †" if jit else "") + (
            " (nominal)" if name.endswith("(nominal)") else "")
        out.append((lab, np.asarray(ks, float), y, y, y))
    return out


# ------------------------------------------------------------------------ risk spectrum
def _spectrum(results: StudyResults, done: list[Cell], label: Label, out: Path
              ) -> list[Path]:
    fams = _families([(c.config.risk.name, dict(c.config.risk.config)) for c in done])
    params = list(dict.fromkeys(p for p in fams.values() if p is not None))
    if not params:
        return []
    risk_paths = [p for p, _ in results.axes if is_risk_axis(p)]
    others = [p for p, _ in results.axes if not is_risk_axis(p) and p != DOMAINS_AXIS]

    def family(c: Cell) -> tuple:
        cfg = c.config.risk.config
        return (c.config.risk.name,
                tuple(sorted((k, str(v)) for k, v in cfg.items() if not _number(v))))

    rs = sorted({c.config.episode.domains for c in done if c.config.episode.domains >= 1})
    zero = {label(c, others): c for c in reversed(done) if c.config.episode.domains == 0}
    panels = []
    for r in rs or [None]:
        at = [c for c in done if r is None or c.config.episode.domains == r]
        row = []
        for param in params:
            lines: dict[str, list[tuple[float, Cell]]] = {}
            refs: dict[str, Cell] = {}
            for c in at:
                fam = family(c)
                suffix = f", {label(c, others)}" if others else ""
                x = c.config.risk.config.get(param)
                if fams[fam] == param and _number(x):
                    opts = ", ".join(f"{k}={v}" for k, v in fam[1])
                    lines.setdefault(f"{fam[0]}{f' ({opts})' if opts else ''}{suffix}",
                                     []).append((float(x), c))
                elif fams[fam] is None:
                    refs.setdefault(label(c, risk_paths) + suffix, c)
            for metric in ("cost", "success"):
                drawn = [_line(lab, [x for x, _ in v], [_point(results, c) for _, c in v],
                               metric) for lab, v in lines.items()]
                ref = [(lab, _point(results, c)[metric][0]) for lab, c in refs.items()]
                ref += [(f"R = 0 (nominal){f', {k}' if others else ''}",
                         _point(results, c)[metric][0]) for k, c in zero.items()]
                xs = [x for _, lx, *_ in drawn for x in lx]
                row.append({"lines": drawn, "refs": ref, "ylabel": _YLABEL[metric],
                            "xlabel": param, "title": "" if r is None else f"R = {r}",
                            "xscale": "symlog" if any(x < 0 for x in xs) else "linear"})
        panels.append(row)
    from riskdr_core.experiment import plots

    return plots.panel_plot(panels, out / SPECTRUM_STEM,
                            title="risk spectrum: cost and success against each operator's "
                                  "option (95 % CIs)")


def make_sweep_figures(results: StudyResults, label: Label) -> list[Path]:
    """Every sweep figure the finished cells of ``results`` support (PNG + PDF each);
    ``label(cell, paths)`` names a line by the cell's values on ``paths``."""
    done = [c for c in results.cells if results.cell_trials(c.id)]
    if not done:
        return []
    out = results.out_dir
    written: list[Path] = []
    for path, values in results.axes:
        if mismatch_name(path) and len(values) > 1:
            written += _robustness(results, done, path, label, out)
    axes = dict(results.axes)
    if SAMPLES_AXIS in axes and DOMAINS_AXIS in axes:
        written += _budget(results, done, label, out)
    written += _spectrum(results, done, label, out)
    return written


__all__ = ["BUDGET_STEM", "SPECTRUM_STEM", "is_risk_axis", "make_sweep_figures",
           "mismatch_name", "sweep_caption", "sweep_stems"]
