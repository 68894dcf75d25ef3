"""The paper's four claims about risk-aware DR, tested on a study's results.

Reads one or more results directories of a Push-T-like study whose grid has the axes
``episode.domains`` (R) and ``risk.name`` with ``mean``, ``max`` and ``min`` (the ``paper``
preset; several directories are merged, a later one replacing the cells of an earlier one
with the same R and operator), and prints markdown tables: per cell medians, success rates
and time to goal; paired per-seed differences with percentile-bootstrap 95 % CIs; and for
each claim a verdict (holds / does not hold / inconclusive) with the rule that decided it.

    python examples/paper_claims.py results/paper [results/paper_s60 ...] > claims.md

The claims (paper, Sec. "Results"): (1) the pessimistic operator (max) performs worst and
degrades as R grows; (2) the average (mean) stays intermediate; (3) the optimistic operator
(min) achieves the best or near-best cost, strongest around R = 16; (4) the optimistic
operator drives the block to the goal sooner. Costs are the time-averaged executed costs
(lower is better); times to goal are censored at the episode length where a seed never
reaches the goal.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import riskdr_core as rd

OPS = ("mean", "max", "min")


def _selected(cell, where: dict[str, str]) -> bool:
    """Whether a cell has every grid value of ``where`` (``path -> value``, as given on
    the command line: compared with the value and with its label)."""
    for path, want in where.items():
        if path not in cell.values:
            raise SystemExit(f"--where {path}: not a grid axis of this study; axes: "
                             + ", ".join(cell.values))
        if want not in (str(cell.values[path]), cell.labels[path]):
            return False
    return True


def _trials(paths: list[Path], where: dict[str, str] | None = None
            ) -> tuple[dict[tuple[int, str], dict[int, dict]], float]:
    """``{(R, op): {seed: trial}}`` merged over ``paths`` (the cells matching ``where``
    only), and the episode length [s]."""
    cells: dict[tuple[int, str], dict[int, dict]] = {}
    seconds = math.nan
    for path in paths:
        res = rd.load_results(path)
        for cell in res.cells:
            cfg = cell.config
            op = cfg.risk.name
            if (op not in OPS or not res.cell_trials(cell.id)
                    or not _selected(cell, where or {})):
                continue
            seconds = float(cfg.episode.seconds)
            cells[(int(cfg.episode.domains), op)] = {
                int(t["seed"]): t for t in res.cell_trials(cell.id)}
    if not cells:
        raise SystemExit("no finished cells with risk.name in mean/max/min")
    return cells, seconds


def _col(trials: dict[int, dict], seeds: list[int], key: str, censor: float = math.nan
         ) -> np.ndarray:
    out = []
    for s in seeds:
        v = trials[s].get(key)
        v = math.nan if v is None else float(v)
        if key == "time_to_goal" and not math.isfinite(v):
            v = censor  # never reached: the episode length
        out.append(v)
    return np.asarray(out, float)


def _fmt(x: float, digits: int = 4) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.{digits}g}"


def _diff(a: np.ndarray, b: np.ndarray) -> tuple[str, float, float, float]:
    d = rd.paired_difference(a, b)
    text = (f"{_fmt(d.mean)} [{_fmt(d.ci_low)}, {_fmt(d.ci_high)}] "
            f"(median {_fmt(d.median)}, n={d.n})")
    return text, d.mean, d.ci_low, d.ci_high


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="only the cells with this grid value, for a study with more axes "
                         "than R and the operator (e.g. --where episode.latency=0.03); "
                         "repeatable")
    args = ap.parse_args()
    where = {}
    for item in args.where:
        path, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--where {item!r}: give AXIS=VALUE")
        where[path] = value
    cells, T = _trials(args.results, where)
    rs = sorted({r for r, _ in cells})
    if 0 not in rs:
        raise SystemExit("the grid needs R = 0 (the nominal-model reference)")
    rpos = [r for r in rs if r > 0]

    def seeds(*keys: tuple[int, str]) -> list[int]:
        common = set.intersection(*(set(cells[k]) for k in keys if k in cells))
        return sorted(common)

    print("## Per cell\n")
    print("| R | operator | seeds | mean cost | median cost | median final error [cm] | "
          "success | median time to goal [s] (censored at T) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rs:
        for op in OPS if r > 0 else ("mean",):
            if (r, op) not in cells:
                continue
            tr = cells[(r, op)]
            s = sorted(tr)
            cost = _col(tr, s, "time_avg_cost")
            err = _col(tr, s, "final_position_error")
            succ = np.asarray([bool(tr[i].get("success")) for i in s])
            ttg = _col(tr, s, "time_to_goal", censor=T)
            lo, hi = rd.bootstrap_ci(cost)
            print(f"| {r} | {op if r > 0 else 'any (R = 0)'} | {len(s)} | {_fmt(np.nanmean(cost))} "
                  f"[{_fmt(lo)}, {_fmt(hi)}] | {_fmt(np.nanmedian(cost))} | "
                  f"{_fmt(100 * np.nanmedian(err), 3)} | {succ.mean():.0%} ({succ.sum()}/{len(s)}) "
                  f"| {_fmt(np.nanmedian(ttg), 3)} |")

    print("\n## Paired differences (time-averaged cost; mean [95 % CI], lower is better)\n")
    print("| R | max − mean | min − mean | max − min | max − (R = 0) | min − (R = 0) |")
    print("|---|---|---|---|---|---|")
    D: dict[tuple[str, int], tuple[float, float, float]] = {}
    for r in rpos:
        row = []
        for a, b in (((r, "max"), (r, "mean")), ((r, "min"), (r, "mean")),
                     ((r, "max"), (r, "min")), ((r, "max"), (0, "mean")),
                     ((r, "min"), (0, "mean"))):
            if a not in cells or b not in cells:
                row.append("")
                continue
            s = seeds(a, b)
            text, m, lo, hi = _diff(_col(cells[a], s, "time_avg_cost"),
                                    _col(cells[b], s, "time_avg_cost"))
            D[(f"{a[1]}-{b[1] if b[0] == r else 'R0'}", r)] = (m, lo, hi)
            row.append(text)
        print(f"| {r} | " + " | ".join(row) + " |")

    print("\n## Time to goal (censored at T) and success, paired against mean at the same R\n")
    print("| R | min − mean time [s] | max − mean time [s] | success mean / max / min |")
    print("|---|---|---|---|")
    TT: dict[tuple[str, int], tuple[float, float, float]] = {}
    for r in rpos:
        if not all((r, op) in cells for op in OPS):
            continue
        s = seeds(*((r, op) for op in OPS))
        t = {op: _col(cells[(r, op)], s, "time_to_goal", censor=T) for op in OPS}
        su = {op: np.mean([bool(cells[(r, op)][i].get("success")) for i in s]) for op in OPS}
        tmin, mmin, lmin, hmin = _diff(t["min"], t["mean"])
        tmax, mmax, lmax, hmax = _diff(t["max"], t["mean"])
        TT[("min", r)], TT[("max", r)] = (mmin, lmin, hmin), (mmax, lmax, hmax)
        print(f"| {r} | {tmin} | {tmax} | {su['mean']:.0%} / {su['max']:.0%} / "
              f"{su['min']:.0%} |")

    print("\n## The claims\n")
    print("| claim | verdict | rule and evidence |")
    print("|---|---|---|")
    for name, verdict, why in _verdicts(D, TT, rpos):
        print(f"| {name} | **{verdict}** | {why} |")


def _sign(ci: tuple[float, float, float] | None) -> int:
    """+1 if the CI is above 0, -1 if below, 0 if it contains 0 (or is missing)."""
    if ci is None or not all(map(math.isfinite, ci)):
        return 0
    return 1 if ci[1] > 0 else -1 if ci[2] < 0 else 0


def _verdicts(D: dict, TT: dict, rpos: list[int]) -> list[tuple[str, str, str]]:
    out = []
    big = [r for r in rpos if r >= 16] or rpos
    # 1. pessimistic worst and degrading with R
    worse_mean = [_sign(D.get(("max-mean", r))) for r in big]
    worse_min = [_sign(D.get(("max-min", r))) for r in big]
    vs_r0 = [_sign(D.get(("max-R0", r))) for r in big]
    rule = (f"at R ∈ {big}: max − mean CI signs {worse_mean}, max − min {worse_min}, "
            f"max − (R = 0) {vs_r0} (+1: CI above 0)")
    if all(s > 0 for s in vs_r0) and all(s >= 0 for s in worse_mean + worse_min) and any(
            s > 0 for s in worse_mean + worse_min):
        v = "holds"
    elif any(s < 0 for s in worse_mean + vs_r0):
        v = "does not hold"
    else:
        v = "inconclusive"
    out.append(("1. pessimistic (max) worst, degrading with R", v, rule))
    # 2. average intermediate: max - mean > 0 and min - mean < 0
    above = [_sign(D.get(("max-mean", r))) for r in rpos]
    below = [_sign(D.get(("min-mean", r))) for r in rpos]
    rule = f"over R ∈ {rpos}: max − mean CI signs {above}; min − mean {below}"
    if any(s > 0 for s in above) and any(s < 0 for s in below) and not any(
            s < 0 for s in above) and not any(s > 0 for s in below):
        v = "holds"
    elif any(s < 0 for s in above) or any(s > 0 for s in below):
        v = "does not hold"
    else:
        v = "inconclusive"
    out.append(("2. average (mean) intermediate", v, rule))
    # 3. optimistic best or near-best, strongest near R = 16
    vs_mean = {r: D.get(("min-mean", r)) for r in rpos}
    best_r = min((r for r in rpos if vs_mean[r]), key=lambda r: vs_mean[r][0], default=None)
    signs = {r: _sign(vs_mean[r]) for r in rpos}
    rule = (f"min − mean CI signs by R {signs}; largest improvement over mean at R = {best_r}")
    if all(s <= 0 for s in signs.values()) and any(s < 0 for s in signs.values()) and (
            best_r is not None and 8 <= best_r <= 32):
        v = "holds"
    elif any(s > 0 for s in signs.values()):
        v = "does not hold"
    else:
        v = "inconclusive"
    out.append(("3. optimistic (min) best or near-best, strongest near R = 16", v, rule))
    # 4. optimistic reaches the goal sooner
    sooner = {r: _sign(TT.get(("min", r))) for r in rpos}
    rule = f"min − mean time-to-goal CI signs by R {sooner} (−1: min sooner)"
    if any(s < 0 for s in sooner.values()) and not any(s > 0 for s in sooner.values()):
        v = "holds"
    elif any(s > 0 for s in sooner.values()):
        v = "does not hold"
    else:
        v = "inconclusive"
    out.append(("4. optimistic reaches the goal sooner", v, rule))
    return out


if __name__ == "__main__":
    main()
