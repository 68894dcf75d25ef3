"""The 3D viewer's rollouts as line segments: which tapes are drawn, and in which colours.

One replan's traces (:class:`~riskdr_core.tools.traces.ReplanTraces`, positions
``(K, R, H + 1, nsite, 3)``) become, per domain ``r`` and trace site ``j``, one batch of
``H`` segments per drawn tape (:func:`domain_segments`): a polyline through the site's
positions at the planner steps. A rollout is drawn when its tape is selected
(:func:`selection`) and its total cost ``costs[k, r]`` and positions are finite. Its colour
is its cost's rank among the finite costs of its domain (all ``K`` tapes): green the
lowest, red the highest (:func:`rank_colors`). The chosen tape is drawn again, thick
(:func:`chosen_segments`).

Views (``SHOW_MODES``): ``all domains`` (every tape in every domain: ``K·R`` rollouts),
``one domain`` (every tape in domain ``d``: ``K``) and ``top-n tapes`` (the ``n`` tapes
with the lowest risk scores, non-finite scores never, in every domain: ``n·R``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SHOW_MODES = ("all domains", "one domain", "top-n tapes")
CHOSEN_RGB = (20, 20, 20)  # the chosen tape's thick polyline


@dataclass(frozen=True)
class Selection:
    """Which rollouts a view draws: tape indices ``tapes (n,)`` in domains ``domains
    (m,)``."""

    tapes: np.ndarray
    domains: np.ndarray


def selection(mode: str, K: int, R: int, scores: np.ndarray, domain: int = 0,
              top_n: int = 1) -> Selection:
    """The tapes and domains of a view (``mode`` one of :data:`SHOW_MODES`; ``scores
    (K,)``: the risk scores)."""
    if mode == "one domain":
        return Selection(np.arange(K), np.array([min(max(int(domain), 0), R - 1)]))
    if mode == "top-n tapes":
        s = np.asarray(scores, np.float64)
        finite = np.flatnonzero(np.isfinite(s))
        best = finite[np.argsort(s[finite], kind="stable")][:max(int(top_n), 0)]
        return Selection(best, np.arange(R))
    if mode != "all domains":
        raise ValueError(f"show {mode!r}: one of {', '.join(SHOW_MODES)}")
    return Selection(np.arange(K), np.arange(R))


def rank_colors(costs: np.ndarray) -> np.ndarray:
    """RGB ``(K, 3)`` uint8 of one domain's costs ``(K,)``: by rank among the finite
    ones, green (lowest) to red (highest); grey where not finite (not drawn)."""
    c = np.asarray(costs, np.float64)
    out = np.full((len(c), 3), 128, np.uint8)
    finite = np.flatnonzero(np.isfinite(c))
    if len(finite) == 0:
        return out
    order = finite[np.argsort(c[finite], kind="stable")]
    f = np.zeros(len(c))
    f[order] = np.arange(len(order)) / max(len(order) - 1, 1)
    rgb = np.stack([255 * np.clip(2 * f, 0, 1), 200 * np.clip(2 - 2 * f, 0, 1),
                    40 * np.ones_like(f)], axis=1)
    out[finite] = np.round(rgb[finite]).astype(np.uint8)
    return out


def vertex_rgb(rgb: np.ndarray) -> np.ndarray:
    """sRGB ``uint8`` colours as the linear ``uint8`` values viser's per-vertex line colours
    take: its client (three.js) reads those as linear and converts them to sRGB on screen
    (a single colour it reads as sRGB), so without this the rank colours come out washed
    out (red as pink)."""
    c = np.asarray(rgb, np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.round(255.0 * lin).astype(np.uint8)


def drawable(positions: np.ndarray, costs: np.ndarray) -> np.ndarray:
    """Which rollouts can be drawn, ``(K, R)`` bool: finite cost and positions
    (``positions (K, R, H + 1, nsite, 3)``, ``costs (K, R)``)."""
    p = np.asarray(positions)
    return np.isfinite(np.asarray(costs)) & np.isfinite(p).all(axis=(2, 3, 4))


def _polylines(p: np.ndarray) -> np.ndarray:
    """``(n, H + 1, 3)`` polylines as segments ``(n·H, 2, 3)``."""
    return np.stack([p[:, :-1], p[:, 1:]], axis=2).reshape(-1, 2, 3)


def domain_segments(positions: np.ndarray, costs: np.ndarray, tapes: np.ndarray, r: int,
                    site: int) -> tuple[np.ndarray, np.ndarray, int]:
    """The segments of domain ``r`` and site ``site`` for the selected ``tapes``:
    ``(points (n·H, 2, 3) float32, colors (n·H, 2, 3) uint8, n)``, ``n`` the drawn
    rollouts."""
    p = np.asarray(positions)
    ok = drawable(p, costs)[:, r]
    drawn = np.asarray([k for k in tapes if ok[k]], int)
    H = p.shape[2] - 1
    if len(drawn) == 0:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8), 0
    pts = _polylines(p[drawn, r, :, site].astype(np.float32))
    rgb = rank_colors(np.asarray(costs)[:, r])[drawn]  # (n, 3)
    cols = np.broadcast_to(np.repeat(rgb, H, axis=0)[:, None, :], pts.shape).copy()
    return pts, cols, len(drawn)


def chosen_segments(positions: np.ndarray, costs: np.ndarray, chosen: int,
                    domains: np.ndarray, site: int) -> np.ndarray:
    """The chosen tape's segments ``(m·H, 2, 3)`` at ``site`` in the selected ``domains``
    where it can be drawn."""
    p = np.asarray(positions)
    ok = drawable(p, costs)[chosen]
    rs = [int(r) for r in domains if ok[r]]
    if not rs:
        return np.zeros((0, 2, 3), np.float32)
    return _polylines(p[chosen, rs, :, site].astype(np.float32))


def count_drawn(positions: np.ndarray, costs: np.ndarray, sel: Selection) -> int:
    """How many rollouts (tape, domain) a view draws: each is one polyline per trace
    site."""
    ok = drawable(positions, costs)
    return int(ok[np.ix_(sel.tapes, sel.domains)].sum()) if len(sel.tapes) else 0


__all__ = ["CHOSEN_RGB", "SHOW_MODES", "Selection", "chosen_segments", "count_drawn",
           "domain_segments", "drawable", "rank_colors", "selection", "vertex_rgb"]
