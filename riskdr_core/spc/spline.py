"""Spline control tapes as fixed linear maps of their knots.

A tape is ``n`` knots of shape ``(n, nu)`` spanning a horizon ``T`` from the current time.
Every interpolation used here is linear in the knots, so evaluating a tape on a time grid is
a matrix product ``controls = M @ knots`` with ``M`` of shape ``(len(times), n)``, and the
warm start (time shift by ``Δ``) is ``knots' = S @ knots`` with ``S`` of shape ``(n, n)``.
Both matrices depend only on static sizes and are built once with NumPy.

Knot placement and interpolation:

* ``zero``: piecewise constant over ``n`` equal segments; knot ``i`` holds on
  ``[i T/n, (i+1) T/n)``. Its *knot times* (used by the shift) are the segment starts.
* ``linear``: knots at ``t_i = i T/(n-1)``, linear in between (``n >= 2``).
* ``cubic``: knots at ``t_i = i T/(n-1)``, natural cubic spline (``n >= 2``; ``n = 2`` is
  linear).

Queries outside ``[0, T]`` are clamped to the end knots (hold the last value).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import numpy as np

Interpolation = Literal["zero", "linear", "cubic"]
MIN_KNOTS = {"zero": 1, "linear": 2, "cubic": 2}


def knot_times(num_knots: int, horizon: float, kind: Interpolation) -> np.ndarray:
    """Times of the knots relative to the tape start, shape ``(n,)``."""
    _check(num_knots, horizon, kind)
    if kind == "zero":
        return np.arange(num_knots) * horizon / num_knots
    return np.linspace(0.0, horizon, num_knots)


def _check(num_knots: int, horizon: float, kind: str) -> None:
    if kind not in MIN_KNOTS:
        raise ValueError(f"interpolation must be one of {sorted(MIN_KNOTS)}, got {kind!r}")
    if num_knots < MIN_KNOTS[kind]:
        raise ValueError(f"{kind} splines need at least {MIN_KNOTS[kind]} knots, got {num_knots}")
    if not horizon > 0:
        raise ValueError(f"horizon must be positive, got {horizon}")


def _natural_cubic_basis(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Values at ``t`` of the natural cubic spline through unit knot vectors: ``(len(t), n)``."""
    n = len(x)
    if n == 2:
        return _linear_basis(x, t)
    h = np.diff(x)
    # Second derivatives m solve A m = B y with m_0 = m_{n-1} = 0 (natural spline).
    A = np.zeros((n, n))
    B = np.zeros((n, n))
    A[0, 0] = A[-1, -1] = 1.0
    for i in range(1, n - 1):
        A[i, i - 1] = h[i - 1]
        A[i, i] = 2 * (h[i - 1] + h[i])
        A[i, i + 1] = h[i]
        B[i, i - 1] = 6 / h[i - 1]
        B[i, i] = -6 / h[i - 1] - 6 / h[i]
        B[i, i + 1] = 6 / h[i]
    Mm = np.linalg.solve(A, B)  # (n, n): second derivatives as linear maps of y
    tc = np.clip(t, x[0], x[-1])
    seg = np.clip(np.searchsorted(x, tc, side="right") - 1, 0, n - 2)
    x0, x1, hh = x[seg], x[seg + 1], h[seg]
    a = (x1 - tc) / hh
    b = (tc - x0) / hh
    eye = np.eye(n)
    curvature = (a**3 - a)[:, None] * Mm[seg] + (b**3 - b)[:, None] * Mm[seg + 1]
    return a[:, None] * eye[seg] + b[:, None] * eye[seg + 1] + curvature * (hh**2 / 6)[:, None]


def _linear_basis(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    n = len(x)
    eye = np.eye(n)
    return np.stack([np.interp(t, x, eye[j]) for j in range(n)], axis=1)


def _zero_basis(num_knots: int, horizon: float, t: np.ndarray) -> np.ndarray:
    # A small epsilon keeps grid points that fall on a segment boundary in the later segment
    # despite float round-off (t = k * dt).
    idx = np.floor(t * num_knots / horizon + 1e-9).astype(int)
    idx = np.clip(idx, 0, num_knots - 1)
    return np.eye(num_knots)[idx]


def basis(num_knots: int, horizon: float, kind: Interpolation, times: np.ndarray) -> np.ndarray:
    """Interpolation matrix ``M`` with ``controls(times) = M @ knots``: ``(len(times), n)``."""
    _check(num_knots, horizon, kind)
    t = np.asarray(times, dtype=np.float64)
    if kind == "zero":
        return _zero_basis(num_knots, horizon, t)
    x = knot_times(num_knots, horizon, kind)
    if kind == "linear":
        return _linear_basis(x, t)
    return _natural_cubic_basis(x, t)


@lru_cache(maxsize=64)
def grid_matrix(num_knots: int, horizon: float, kind: Interpolation, dt: float,
                num_steps: int) -> np.ndarray:
    """``M`` for the grid ``t_k = k dt``, ``k = 0..num_steps-1``: ``(num_steps, n)``, float32."""
    times = np.arange(num_steps) * dt
    return basis(num_knots, horizon, kind, times).astype(np.float32)


@lru_cache(maxsize=64)
def shift_matrix(num_knots: int, horizon: float, kind: Interpolation, shift: float) -> np.ndarray:
    """Warm start ``S`` with ``new_knots = S @ old_knots`` for a tape restarted ``shift`` later.

    The new knot ``i`` takes the old tape's value at ``shift + t_i``; beyond the old horizon
    the last value is held. Shape ``(n, n)``, float32.
    """
    times = knot_times(num_knots, horizon, kind) + shift
    return basis(num_knots, horizon, kind, times).astype(np.float32)
