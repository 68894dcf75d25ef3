"""A fused Newton constraint solver for MuJoCo Warp: one kernel launch per step.

MuJoCo Warp's Newton solver launches ~15 kernels to initialize and ~11 per iteration
(line search, constraint update, gradient, Hessian factorization, convergence check),
each over ``(world, row)`` or ``(world, dof)``, inside a CUDA-graph conditional loop that
runs until the slowest world converges. For a model with a handful of dofs and constraint
rows (Push-T: ``nv = 6``, ``njmax = 10``), those ~50 launches per step are bound by the
launch latency of a graph node (~3-4 µs each), not by arithmetic. :func:`solve` runs the
same algorithm in one launch, all of it in registers, with one thread per world or (on
CUDA) a block of ``lanes`` threads per world: lane ``l`` owns the rows ``l, l + lanes,
...`` and every sum over rows is a block sum, which takes a world's serial work over its
rows (the Hessian, the gradient, each line-search evaluation) from ``njmax`` rows to
``njmax / lanes``: where few worlds leave the GPU idle, the solve's latency drops; where
the GPU is full, idle lanes cost throughput (``warp_auto.solver_lanes`` chooses).

The algorithm is MuJoCo's primal Newton method on the same problem:

* start from ``qacc_warmstart`` (``qacc_smooth`` for a world without constraint rows, as
  MuJoCo Warp does; always the warm start when ``run_qacc_smooth`` is off);
* minimize ``0.5 (a - a_s)ᵀ M (a - a_s) + Σ_i s_i(J_i a - aref_i)`` with ``s_i``
  quadratic (equality rows; limits and pyramidal contacts while ``J_i a < aref_i``) or
  Huber-linear (friction-loss rows);
* each iteration: an exact line search along ``-H⁻¹ g`` (a safeguarded 1-D Newton on the
  piecewise quadratic, at most ``ls_iterations`` evaluations, stopping once the
  directional derivative is below MuJoCo Warp's ``gtol``), then the new active set, a
  fresh Cholesky factorization of ``H = M + Jᵀ D J`` (active rows) and the gradient;
* stop on MuJoCo Warp's criteria (scaled by the inverse trace of ``M``): no step, an
  improvement or gradient norm or Newton decrement below ``tolerance``, or
  ``iterations`` reached (which sets ``OverflowType.ITERATIONS`` like MuJoCo Warp).

It writes what MuJoCo Warp's solver writes and the rest of the step reads: ``qacc``,
``efc.Ma`` (the implicit integrators' right-hand side), ``efc.force``, ``efc.state``,
``qfrc_constraint``, ``solver_niter`` and the iteration overflow bit. The result agrees with
MuJoCo Warp's to the solver's tolerance, not bit for bit (a different line-search path
and no incremental Hessian updates); ``tests/test_warp_backend.py`` compares the two.

:func:`unsupported` names why a model cannot use it (another solver, elliptic cones,
sparse Jacobians, sleeping islands, the discrete integrator, noslip, or sizes beyond
``MAX_NV`` dofs and ``MAX_NJMAX`` rows); the engine then keeps MuJoCo Warp's solver.
"""

# no `from __future__ import annotations`: Warp resolves the @wp.func annotations (closure
# types) at definition
import functools
from typing import Any

import mujoco_warp as mjw
import numpy as np
import warp as wp
from mujoco_warp._src import smooth as _smooth
from mujoco_warp._src import types as _types

from riskdr_backends import warp_algebra, warp_auto

# The kernel is specialized to each model's (nv, njmax): small models keep everything in
# registers; the largest sizes allowed here (contact-rich tasks: a hand with a free object,
# ~24 dofs, ~128 rows) spill part of H and the row vectors to thread-local memory, which
# costs time but not correctness.
MAX_NV = 24  # dofs: H (nv × nv) and its factor, one thread per world
MAX_NJMAX = 128  # constraint rows per world: two vectors of this length per thread
# threads per block: each thread is one world's whole (serial) solve, so small blocks
# spread the worlds over more SMs (2,048 worlds: 32 blocks instead of Warp's default 8)
BLOCK_DIM = 64
LANES = warp_auto.SOLVER_LANES  # threads per world that :func:`solve` takes

_QUADRATIC = int(_types.ConstraintState.QUADRATIC)
_SATISFIED = int(_types.ConstraintState.SATISFIED)
_LINEARNEG = int(_types.ConstraintState.LINEARNEG)
_LINEARPOS = int(_types.ConstraintState.LINEARPOS)
_ITERATIONS = int(mjw.OverflowType.ITERATIONS)
_MINVAL = warp_algebra.MINVAL


def unsupported(model: Any, njmax: int) -> str | None:
    """Why ``model`` (a ``mujoco_warp`` Model) with ``njmax`` rows per world cannot use
    :func:`solve`, or None if it can."""
    opt = model.opt
    if int(opt.solver) != int(mjw.SolverType.NEWTON):
        return "the fused solver is a Newton solver (opt.solver is not Newton)"
    if int(opt.cone) != int(mjw.ConeType.PYRAMIDAL):
        return "elliptic friction cones are not supported"
    if model.is_sparse:
        return "sparse constraint Jacobians are not supported"
    if int(opt.integrator) == int(mjw.IntegratorType.DISCRETE):
        return "the discrete integrator is not supported"
    if int(opt.enableflags) & int(mjw.EnableBit.SLEEP):
        return "sleeping islands are not supported"
    if int(opt.noslip_iterations) > 0:
        return "the noslip solver is not supported"
    if int(opt.iterations) < 1:
        return "opt.iterations must be at least 1"
    if not 0 < model.nv <= MAX_NV:
        return f"nv = {model.nv} is outside 1..{MAX_NV}"
    if not 0 < njmax <= MAX_NJMAX:
        return f"njmax = {njmax} is outside 1..{MAX_NJMAX}"
    return None


def dense_m_address(model: Any) -> np.ndarray:
    """``(nv, nv)`` int32: where ``M[i, j]`` sits in a row of ``Data.M`` (the lower
    triangle, row by row, ``M_rowadr``/``M_rownnz``/``M_colind``), mirrored to the upper
    triangle; -1 where ``M`` is structurally zero."""
    nv = model.nv
    rowadr = model.M_rowadr.numpy()
    rownnz = model.M_rownnz.numpy()
    colind = model.M_colind.numpy()
    adr = np.full((nv, nv), -1, np.int32)
    for i in range(nv):
        for k in range(int(rownnz[i])):
            j = int(colind[rowadr[i] + k])
            adr[i, j] = adr[j, i] = rowadr[i] + k
    return adr


@wp.func
def _row_cost(kind: int, x: float, jv: float, D: float, floss: float) -> wp.vec3:
    """One row's (cost, d/dα, d²/dα²) at ``J a - aref = x``, moving along ``jv``: kind 0
    equality, 1 friction loss, 2 limit or pyramidal contact."""
    if kind == 1:
        rf = floss / wp.max(D, _MINVAL)
        if x <= -rf:
            return wp.vec3(-floss * (0.5 * rf + x), -floss * jv, 0.0)
        if x >= rf:
            return wp.vec3(-floss * (0.5 * rf - x), floss * jv, 0.0)
    elif kind == 2 and x >= 0.0:
        return wp.vec3(0.0, 0.0, 0.0)
    return wp.vec3(0.5 * D * x * x, D * x * jv, D * jv * jv)


@wp.func
def _row_kind(r: int, ne: int, nf: int) -> int:
    if r < ne:
        return 0
    if r < ne + nf:
        return 1
    return 2


@functools.cache
def _kernel(nv: int, nj: int, iterations: int, ls_iterations: int, warmstart: bool,
            from_smooth: bool, lanes: int = 1) -> Any:
    """The solver kernel for ``nv`` dofs and ``nj`` rows (all sizes and budgets static),
    launched over ``(world, lane)`` with ``lanes`` threads per world.

    Lane ``l`` owns rows ``l, l + lanes, ...``: it evaluates their costs, forces and
    ``D Jᵀ J`` terms; every sum over rows is a block sum
    (:func:`~riskdr_backends.warp_algebra.block_sum`), so that every lane holds the same
    ``M``, ``H``, gradient, search direction and step and takes the same branches. One
    lane is the serial solver, with its sums in the same order.
    """
    NV, NJ, LANES = nv, nj, lanes
    RPL = (NJ + LANES - 1) // LANES  # rows per lane
    QUADRATIC, SATISFIED, LINEARNEG, LINEARPOS = _QUADRATIC, _SATISFIED, _LINEARNEG, _LINEARPOS
    ITERATIONS_BIT, MINVAL = _ITERATIONS, _MINVAL
    ITERATIONS, LS_ITERATIONS = iterations, ls_iterations
    WARMSTART, FROM_SMOOTH = warmstart, from_smooth
    vec = wp.types.vector(length=NV, dtype=float)
    mat = wp.types.matrix(shape=(NV, NV), dtype=float)
    rowvec = wp.types.vector(length=RPL, dtype=float)  # a lane's rows
    row_cost, row_kind = _row_cost, _row_kind
    total3 = warp_algebra.block_sum(wp.vec3, LANES)
    total_vec = warp_algebra.block_sum(vec, LANES)
    total_mat = warp_algebra.block_sum(mat, LANES)
    factor_solve = warp_algebra.cholesky_solve(NV)  # H⁻¹ g, H symmetric positive

    @wp.func
    def gradient_step(M: mat, Ma: vec, f: vec, jar: rowvec, w: int, lane: int, nefc: int,
                      ne: int, nf: int, efc_J: wp.array3d(dtype=float),
                      efc_D: wp.array2d(dtype=float),
                      efc_frictionloss: wp.array2d(dtype=float)):
        """The gradient ``g = M a - f - Jᵀ force`` at the rows' ``J a - aref = jar`` and
        the Newton step ``H⁻¹ g``, ``H = M + Σ_quadratic rows D_r J_rᵀ J_r``."""
        H = mat()
        if lane == 0:
            H = M * 1.0
        qfrc_c = vec()
        for k in range(RPL):
            r = k * LANES + lane
            if r < nefc:
                D = efc_D[w, r]
                p = row_cost(row_kind(r, ne, nf), jar[k], 1.0, D, efc_frictionloss[w, r])
                force = -p[1]
                quad = p[2] > 0.0
                for i in range(NV):
                    Jri = efc_J[w, r, i]
                    qfrc_c[i] += Jri * force
                    if quad:
                        for j in range(NV):
                            H[i, j] += D * Jri * efc_J[w, r, j]
        H = total_mat(H)
        grad = Ma - f - total_vec(qfrc_c)
        return grad, factor_solve(H, grad)

    @wp.kernel(module="unique", enable_backward=False, name="riskdr_fused_solver")
    def kernel(
        m_adr: wp.array2d(dtype=int),
        opt_tolerance: wp.array(dtype=float),
        opt_ls_tolerance: wp.array(dtype=float),
        M_in: wp.array2d(dtype=float),
        ne_in: wp.array(dtype=int),
        nf_in: wp.array(dtype=int),
        nefc_in: wp.array(dtype=int),
        qacc_warmstart_in: wp.array2d(dtype=float),
        qacc_smooth_in: wp.array2d(dtype=float),
        qfrc_smooth_in: wp.array2d(dtype=float),
        efc_J_in: wp.array3d(dtype=float),
        efc_D_in: wp.array2d(dtype=float),
        efc_aref_in: wp.array2d(dtype=float),
        efc_frictionloss_in: wp.array2d(dtype=float),
        qacc_out: wp.array2d(dtype=float),
        efc_Ma_out: wp.array2d(dtype=float),
        efc_force_out: wp.array2d(dtype=float),
        efc_state_out: wp.array2d(dtype=int),
        qfrc_constraint_out: wp.array2d(dtype=float),
        solver_niter_out: wp.array(dtype=int),
        overflow_out: wp.array(dtype=int),
    ):
        w, lane = wp.tid()
        nefc = wp.min(nefc_in[w], NJ)
        ne = ne_in[w]
        nf = nf_in[w]
        tolerance = opt_tolerance[w % opt_tolerance.shape[0]]
        ls_tolerance = opt_ls_tolerance[w % opt_ls_tolerance.shape[0]]

        M = mat()
        trace = float(0.0)
        for i in range(NV):
            for j in range(NV):
                adr = m_adr[i, j]
                if adr >= 0:
                    M[i, j] = M_in[w, adr]
            trace += M[i, i]
        scale = 1.0 / wp.max(trace, MINVAL)

        f = vec()
        qacc = vec()
        for i in range(NV):
            f[i] = qfrc_smooth_in[w, i]
            if wp.static(WARMSTART or not FROM_SMOOTH):
                qacc[i] = qacc_warmstart_in[w, i]
                if wp.static(FROM_SMOOTH) and nefc == 0:
                    qacc[i] = qacc_smooth_in[w, i]
            else:
                qacc[i] = qacc_smooth_in[w, i]
        Ma = M @ qacc

        jar = rowvec()
        for k in range(RPL):
            r = k * LANES + lane
            if r < nefc:
                s = -efc_aref_in[w, r]
                for i in range(NV):
                    s += efc_J_in[w, r, i] * qacc[i]
                jar[k] = s

        # gradient and Newton direction at the start
        grad, Mgrad = gradient_step(M, Ma, f, jar, w, lane, nefc, ne, nf, efc_J_in,
                                    efc_D_in, efc_frictionloss_in)
        search = -Mgrad

        niter = int(0)
        done = bool(False)
        while not done:
            # ---- exact line search along `search` (convex, piecewise quadratic in α)
            Mv = M @ search
            jv = rowvec()
            for k in range(RPL):
                r = k * LANES + lane
                if r < nefc:
                    s = float(0.0)
                    for i in range(NV):
                        s += efc_J_in[w, r, i] * search[i]
                    jv[k] = s
            g1 = wp.dot(search, Ma - f)
            g2 = wp.dot(search, Mv)
            gtol = wp.max(tolerance * ls_tolerance * wp.length(search) / scale, 1e-6)

            # α = 0: the rows' cost c0 (costs are relative to the current point), the
            # derivative d0 and the curvature dd0
            at0 = wp.vec3(0.0, 0.0, 0.0)
            if lane == 0:
                at0 = wp.vec3(0.0, g1, g2)
            for k in range(RPL):
                r = k * LANES + lane
                if r < nefc:
                    at0 += row_cost(row_kind(r, ne, nf), jar[k], jv[k], efc_D_in[w, r],
                                    efc_frictionloss_in[w, r])
            at0 = total3(at0)
            c0 = at0[0]
            d0 = at0[1]
            dd0 = at0[2]
            alpha = float(0.0)
            best = float(0.0)  # the lowest cost found, relative to α = 0
            if d0 < -gtol:
                lo = float(0.0)
                hi = float(0.0)
                has_hi = bool(False)
                a = float(0.0)
                da = d0
                dda = dd0
                for _ls in range(LS_ITERATIONS):
                    nxt = a - da / wp.max(dda, MINVAL)  # Newton step
                    if has_hi and (nxt <= lo or nxt >= hi):
                        nxt = 0.5 * (lo + hi)  # outside the bracket: bisect
                    a = nxt
                    at = wp.vec3(0.0, 0.0, 0.0)
                    if lane == 0:
                        at = wp.vec3(0.5 * g2 * a * a + g1 * a - c0, g1 + g2 * a, g2)
                    for k in range(RPL):
                        r = k * LANES + lane
                        if r < nefc:
                            at += row_cost(row_kind(r, ne, nf), jar[k] + a * jv[k], jv[k],
                                           efc_D_in[w, r], efc_frictionloss_in[w, r])
                    at = total3(at)
                    c = at[0]
                    da = at[1]
                    dda = at[2]
                    if c < best:
                        best = c
                        alpha = a
                    if wp.abs(da) < gtol:
                        break
                    if da < 0.0:
                        lo = a
                    else:
                        hi = a
                        has_hi = True

            niter += 1
            if alpha == 0.0:
                done = True
            else:
                qacc += alpha * search
                Ma += alpha * Mv
                for k in range(RPL):
                    jar[k] = jar[k] + alpha * jv[k]
                grad, Mgrad = gradient_step(M, Ma, f, jar, w, lane, nefc, ne, nf,
                                            efc_J_in, efc_D_in, efc_frictionloss_in)
                improvement = scale * (-best)
                gradient = scale * wp.length(grad)
                decrement = scale * 0.5 * wp.dot(grad, Mgrad)
                done = ((improvement > 0.0 and improvement < tolerance)
                        or gradient < tolerance or decrement < tolerance)
                search = -Mgrad
            if not done and niter == ITERATIONS:
                if lane == 0:
                    overflow_out[w] = overflow_out[w] | ITERATIONS_BIT
                done = True

        # ---- outputs (forces and states at the final point)
        qfrc_c = vec()
        for k in range(RPL):
            r = k * LANES + lane
            if r < nefc:
                kind = row_kind(r, ne, nf)
                p = row_cost(kind, jar[k], 1.0, efc_D_in[w, r], efc_frictionloss_in[w, r])
                force = -p[1]
                state = QUADRATIC
                if p[2] == 0.0:
                    state = SATISFIED
                    if kind == 1:
                        state = LINEARPOS
                        if jar[k] < 0.0:
                            state = LINEARNEG
                efc_force_out[w, r] = force
                efc_state_out[w, r] = state
                for i in range(NV):
                    qfrc_c[i] += efc_J_in[w, r, i] * force
        qfrc_c = total_vec(qfrc_c)
        if lane == 0:
            Ma = M @ qacc
            for i in range(NV):
                qacc_out[w, i] = qacc[i]
                efc_Ma_out[w, i] = Ma[i]
                qfrc_constraint_out[w, i] = qfrc_c[i]
            solver_niter_out[w] = niter

    return kernel


def solve(m: Any, d: Any, m_adr: Any, lanes: int = 1) -> None:
    """Run the fused solver on ``d`` (a drop-in for ``mujoco_warp``'s ``solver.solve``
    when :func:`unsupported` is None; ``m_adr`` is :func:`dense_m_address` on the device)
    with ``lanes`` threads per world (one of :data:`LANES`; one on the CPU, where Warp's
    blocks are one thread wide)."""
    if lanes not in LANES:
        raise ValueError(f"lanes must be one of {LANES}, got {lanes}")
    if d.qacc.device.is_cpu:
        lanes = 1
    warmstart = not (int(m.opt.disableflags) & int(mjw.DisableBit.WARMSTART))
    from_smooth = not _smooth.skip_qacc_smooth(m, d)
    kernel = _kernel(m.nv, d.njmax, int(m.opt.iterations), int(m.opt.ls_iterations),
                     warmstart, from_smooth, lanes)
    args = dict(inputs=[m_adr, m.opt.tolerance, m.opt.ls_tolerance, d.M, d.ne, d.nf,
                        d.nefc, d.qacc_warmstart, d.qacc_smooth, d.qfrc_smooth, d.efc.J,
                        d.efc.D, d.efc.aref, d.efc.frictionloss],
                outputs=[d.qacc, d.efc.Ma, d.efc.force, d.efc.state, d.qfrc_constraint,
                         d.solver_niter, d.overflow])
    if lanes == 1:
        wp.launch(kernel, dim=(d.nworld, 1), block_dim=BLOCK_DIM, **args)
    else:  # one block of `lanes` threads per world
        wp.launch_tiled(kernel, dim=[d.nworld], block_dim=lanes, **args)


class Solver:
    """The fused solver of one ``mujoco_warp`` model: ``solver(m, d)`` is a drop-in for
    ``mujoco_warp``'s ``solver.solve`` when :func:`unsupported` is None, with ``lanes``
    threads per world (the dense address map of ``M`` is built once, on ``device``)."""

    def __init__(self, model: Any, device: Any, lanes: int = 1):
        self.m_adr = wp.array(dense_m_address(model), dtype=int, device=device)
        self.lanes = int(lanes)

    def __call__(self, m: Any, d: Any) -> None:
        solve(m, d, self.m_adr, self.lanes)
