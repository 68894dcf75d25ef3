r"""Fig. 3: how risk-aware domain randomization reshapes a 1-D cost landscape.

A scalar cost ``J(u)`` with two local minima, a narrow deep well (contact: rare but very
good) and a wide shallow one, on a flat plateau. Each of ``R`` domains shifts it,
``J^{(r)}(u) = J(u + ε_r)`` with ``ε_r ~ U(-δ, δ)``, and each risk operator aggregates the
``(num_u, R)`` cost matrix over domains, exactly as the planner aggregates ``(K, R)`` tape
costs: the operators are the registered ``riskdr.risk`` plugins
(``riskdr_core.load("risk", name, **config)``).

For every δ the same draws ``z_r ~ U(-1, 1)`` are used, ``ε_r = δ z_r``, so rows differ only
in the perturbation magnitude.

The *basin width* of the narrow well under an aggregate is the length of the connected
region around the well where the aggregate is below the plateau (``< plateau − tol``):
the region from which a sampling-based optimizer "sees" the well. The optimistic ``min``
widens it (the union of the shifted wells), the pessimistic ``max`` narrows it (their
intersection) and removes the well once ``δ`` exceeds its half-width.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.errors import ConfigError


@dataclass(frozen=True)
class DoubleWell:
    """``J(u) = plateau − a_n g_n(u) − a_w g_w(u) + wall(u)`` with Gaussian wells
    ``g(u) = exp(−(u − c)² / (2 w²))`` and ``wall(u) = k · max(|u| − u_wall, 0)²``."""

    plateau: float = 1.0
    narrow_center: float = -1.0
    narrow_width: float = 0.08
    narrow_depth: float = 1.0
    wide_center: float = 1.0
    wide_width: float = 0.25
    wide_depth: float = 0.5
    wall_start: float = 1.7
    wall_gain: float = 2.0

    def __call__(self, u: Any) -> np.ndarray:
        u = np.asarray(u, float)
        g_n = np.exp(-0.5 * ((u - self.narrow_center) / self.narrow_width) ** 2)
        g_w = np.exp(-0.5 * ((u - self.wide_center) / self.wide_width) ** 2)
        wall = self.wall_gain * np.maximum(np.abs(u) - self.wall_start, 0.0) ** 2
        return self.plateau - self.narrow_depth * g_n - self.wide_depth * g_w + wall


@dataclass
class Landscape:
    """Arrays of Fig. 3.

    Attributes:
      u: ``(num_u,)`` grid; base: ``(num_u,)`` nominal ``J(u)``.
      deltas: ``(D,)``; eps: ``(D, R)`` shifts; shifted: ``(D, num_u, R)`` domain costs.
      aggregates: risk label -> ``(D, num_u)`` aggregated cost.
      minimizers: risk label -> ``(D,)`` global minimizer of the aggregate.
      basin_width: risk label -> ``(D,)`` width of the narrow well's basin (see the module
        docstring); ``base_basin_width`` for the nominal ``J``. Empty for a custom cost.
    """

    u: np.ndarray
    base: np.ndarray
    deltas: np.ndarray
    eps: np.ndarray
    shifted: np.ndarray
    aggregates: dict[str, np.ndarray]
    minimizers: dict[str, np.ndarray]
    basin_width: dict[str, np.ndarray] = field(default_factory=dict)
    base_basin_width: float = float("nan")


def _risk(spec: Any) -> tuple[str, Any]:
    from riskdr_core import registry
    from riskdr_core.experiment.grid import format_plugin_spec, parse_plugin_spec
    from riskdr_core.protocols import RiskOperator

    if isinstance(spec, RiskOperator):
        return spec.name, spec
    d = parse_plugin_spec(spec, "--risk")
    return format_plugin_spec(d), registry.load("risk", d["name"], **d["config"])


def basin_width(u: np.ndarray, values: np.ndarray, center: float, level: float,
                reach: float) -> float:
    """Length of the connected region ``{values < level}`` nearest ``center``; 0 if no such
    region comes within ``reach`` of ``center`` (the well vanished)."""
    idx = np.flatnonzero(values < level)
    if idx.size == 0:
        return 0.0
    comps = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    du = float(u[1] - u[0])

    def dist(c: np.ndarray) -> float:
        lo, hi = u[c[0]], u[c[-1]]
        return 0.0 if lo <= center <= hi else float(min(abs(lo - center), abs(hi - center)))

    best = min(comps, key=dist)
    if dist(best) > reach:
        return 0.0
    return float(u[best[-1]] - u[best[0]] + du)


def landscape(risks: Sequence[Any] = ("mean", "max", "min"),
              deltas: Sequence[float] = (0.1, 0.3, 0.5), domains: int = 16, seed: int = 0,
              num_u: int = 801, u_range: tuple[float, float] = (-2.0, 2.0),
              cost: Callable[[np.ndarray], np.ndarray] | None = None,
              tol: float = 0.01) -> Landscape:
    """Shifted domain costs and their risk aggregates (Fig. 3).

    Args:
      risks: risk operators: names (``"max"``), specs (``"cvar:alpha=0.2,tail=lower"``,
        ``{"name": ..., "config": {...}}``) or :class:`~riskdr_core.RiskOperator` objects.
      deltas: perturbation magnitudes δ (one row each), ``ε ~ U(−δ, δ)``.
      domains: R, shifted copies per δ.
      seed: seed of the draws ``z ~ U(−1, 1)^R`` (``ε = δ z``).
      num_u, u_range: the grid of ``u``.
      cost: ``J(u)`` (vectorized over numpy arrays); default :class:`DoubleWell`.
      tol: the basin level is ``plateau − tol`` (default cost only).

    Raises:
      ConfigError: invalid sizes or δ; PluginNotFoundError / ConfigError for bad risks.
    """
    import jax.numpy as jnp

    deltas_a = np.asarray(list(deltas), float)
    if deltas_a.size == 0 or not np.all(np.isfinite(deltas_a)) or np.any(deltas_a < 0):
        raise ConfigError(f"deltas must be a non-empty list of finite numbers >= 0, "
                          f"got {list(deltas)}")
    if domains < 1:
        raise ConfigError(f"domains (R) must be >= 1, got {domains}")
    if num_u < 3:
        raise ConfigError(f"num_u must be >= 3, got {num_u}")
    if not u_range[0] < u_range[1]:
        raise ConfigError(f"u_range must be increasing, got {u_range}")
    if not risks:
        raise ConfigError("give at least one risk operator")
    ops = [_risk(r) for r in risks]
    labels = [name for name, _ in ops]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"duplicate risk operators: {labels}")
    J = cost or DoubleWell()
    u = np.linspace(u_range[0], u_range[1], num_u)
    base = np.asarray(J(u), float)
    z = np.random.default_rng(seed).uniform(-1.0, 1.0, size=domains)
    eps = deltas_a[:, None] * z[None, :]
    shifted = np.stack([np.stack([J(u + e) for e in row], axis=-1) for row in eps])
    aggregates: dict[str, np.ndarray] = {}
    minimizers: dict[str, np.ndarray] = {}
    for name, op in ops:
        agg = np.stack([np.asarray(op(jnp.asarray(shifted[d], jnp.float32)), float)
                        for d in range(len(deltas_a))])
        aggregates[name] = agg
        minimizers[name] = u[np.argmin(agg, axis=1)]
    out = Landscape(u, base, deltas_a, eps, shifted, aggregates, minimizers)
    if isinstance(J, DoubleWell):
        level = J.plateau - tol
        reach = lambda d: 3.0 * J.narrow_width + d  # noqa: E731
        out.base_basin_width = basin_width(u, base, J.narrow_center, level, reach(0.0))
        out.basin_width = {
            name: np.array([basin_width(u, agg[d], J.narrow_center, level, reach(delta))
                            for d, delta in enumerate(deltas_a)])
            for name, agg in aggregates.items()}
    return out


def _pretty(label: str) -> str:
    return {"mean": "mean (average)", "max": "max (pessimistic)",
            "min": "min (optimistic)"}.get(label, label)


def write_landscape(result: Landscape, out_dir: str | Path) -> list[Path]:
    """Write ``landscape.png/pdf``, ``landscape.csv``, ``landscape.npz`` and ``landscape.json``."""
    import csv
    import io

    from riskdr_core.experiment import plots
    from riskdr_core.experiment.results import atomic_write_json, atomic_write_text, prepare_out_dir

    out = prepare_out_dir(out_dir)
    names = list(result.aggregates)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["delta", "u", "J", *names])
    for d, delta in enumerate(result.deltas):
        for i, ui in enumerate(result.u):
            w.writerow([f"{delta:g}", f"{ui:.6g}", f"{result.base[i]:.6g}",
                        *[f"{result.aggregates[n][d, i]:.6g}" for n in names]])
    atomic_write_text(out / "landscape.csv", buf.getvalue())
    arrays = {"u": result.u, "base": result.base, "deltas": result.deltas, "eps": result.eps,
              "shifted": result.shifted, "risks": np.array(names, dtype=str)}
    for i, n in enumerate(names):
        arrays[f"aggregate_{i}"] = result.aggregates[n]
    tmp = out / ".landscape.npz.tmp.npz"
    np.savez(tmp, **arrays)
    tmp.replace(out / "landscape.npz")
    atomic_write_json(out / "landscape.json", {
        "deltas": result.deltas.tolist(), "domains": int(result.eps.shape[1]),
        "risks": names, "eps": result.eps.tolist(),
        "minimizers": {n: v.tolist() for n, v in result.minimizers.items()},
        "narrow_basin_width": {n: v.tolist() for n, v in result.basin_width.items()},
        "nominal_narrow_basin_width": result.base_basin_width})
    figs = plots.landscape_plot(result.u, result.base, result.deltas.tolist(), result.shifted,
                                {_pretty(n): v for n, v in result.aggregates.items()},
                                out / "landscape",
                                minima={_pretty(n): v for n, v in result.minimizers.items()})
    return [out / "landscape.csv", out / "landscape.npz", out / "landscape.json", *figs]
