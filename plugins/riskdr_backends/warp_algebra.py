"""Warp functions the fused kernels share: spatial vectors in MuJoCo's layouts, a dense
Cholesky solve and sums over a block of lanes.

Spatial vectors are ``wp.spatial_vector`` (angular, linear) as MuJoCo Warp stores ``cdof``
and ``cvel``; a spatial inertia is MuJoCo's ``cinert`` layout ``vec10`` (rotational inertia
xx yy zz xy xz yz about the frame, ``m·com``, ``m``). :func:`cholesky_solve` is specialized
to a size ``nv`` (Warp's vector and matrix types are sized).
"""

# no `from __future__ import annotations`: Warp resolves the @wp.func annotations (closure
# types) at definition
import functools
from typing import Any

import warp as wp
from mujoco_warp._src import types as _types

_vec10 = _types.vec10
MINVAL = 1e-15  # mujoco.mjMINVAL


@wp.func
def pair(a: wp.vec3, b: wp.vec3) -> wp.spatial_vector:
    """The spatial vector ``(a, b)``."""
    return wp.spatial_vector(a[0], a[1], a[2], b[0], b[1], b[2])


@wp.func
def top(a: wp.spatial_vector) -> wp.vec3:
    """The angular (first) half of a spatial vector."""
    return wp.vec3(a[0], a[1], a[2])


@wp.func
def bottom(a: wp.spatial_vector) -> wp.vec3:
    """The linear (second) half of a spatial vector."""
    return wp.vec3(a[3], a[4], a[5])


@wp.func
def inertia_times(c: _vec10, v: wp.spatial_vector) -> wp.spatial_vector:
    """The spatial inertia ``c`` (``cinert`` layout) times the motion ``v``."""
    w = top(v)
    u = bottom(v)
    mc = wp.vec3(c[6], c[7], c[8])
    Iw = wp.vec3(c[0] * w[0] + c[3] * w[1] + c[4] * w[2],
                 c[3] * w[0] + c[1] * w[1] + c[5] * w[2],
                 c[4] * w[0] + c[5] * w[1] + c[2] * w[2])
    return pair(Iw + wp.cross(mc, u), c[9] * u - wp.cross(mc, w))


@functools.cache
def cholesky_solve(nv: int) -> Any:
    """``solve(A (nv, nv), b (nv,)) -> A⁻¹ b`` for a symmetric positive ``A``: the Cholesky
    factor ``A = L Lᵀ`` (pivots floored at MuJoCo's ``mjMINVAL``), then the two triangular
    solves. A ``wp.func`` on Warp's ``nv``-sized vector and matrix types."""
    NV = nv
    vec = wp.types.vector(length=NV, dtype=float)
    mat = wp.types.matrix(shape=(NV, NV), dtype=float)

    @wp.func
    def solve(A: mat, b: vec) -> vec:
        L = mat()
        for i in range(NV):
            for j in range(i + 1):
                s = A[i, j]
                for k in range(j):
                    s -= L[i, k] * L[j, k]
                if i == j:
                    L[i, i] = wp.sqrt(wp.max(s, MINVAL))
                else:
                    L[i, j] = s / L[j, j]
        y = vec()
        for i in range(NV):
            s = b[i]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        x = vec()
        for ii in range(NV):
            i = NV - 1 - ii
            s = y[i]
            for k in range(i + 1, NV):
                s -= L[k, i] * x[k]
            x[i] = s / L[i, i]
        return x

    return solve


@functools.cache
def block_sum(dtype: Any, lanes: int) -> Any:
    """``total(x) -> Σ_lanes x``: a ``wp.func`` summing ``x`` (of Warp type ``dtype``) over
    a block of ``lanes`` threads (a tiled launch), the sum in every lane; ``x`` itself for
    one lane (a plain launch, no tiles)."""
    if lanes == 1:
        @wp.func
        def total(x: dtype) -> dtype:
            return x
    else:
        @wp.func
        def total(x: dtype) -> dtype:
            return wp.tile_extract(wp.tile_sum(wp.tile(x, preserve_type=True)), 0)
    return total
