"""A fused integration tail for MuJoCo Warp: one kernel launch per step after the solver.

After the constraint solver, MuJoCo Warp's step integrates with a chain of small kernels,
each over ``(world, dof)`` or ``(world, joint)``: for the implicit-in-velocity integrator
(``implicitfast``) the velocity derivative of the smooth forces (actuators, dampers: four
kernels and a memset), the reset of free bodies' rows, a block-wise factorization and solve
of ``M - h D`` (one launch per kinematic tree), the free bodies' own solve (with their
gyroscopic derivative), then the velocity, position and time updates and the warm-start
copy; for Euler the damping derivative, a copy of ``M``, its factor-solve and the same
updates. For models with a few dozen dofs each of these ~10-14 graph nodes costs launch
latency, not arithmetic. :func:`advance` does all of it with one thread per world:

* ``A = M - h ∂f/∂v`` (dense, ``nv × nv``), ``∂f/∂v`` from what the model has:
  joint-transmission actuators with an affine gain or bias (``vel = biasprm[2] +
  gainprm[2] ctrl``, zero where the force is clamped by ``forcerange``) and dof damping
  (linear plus its polynomial terms); with ``implicitfast``, each standalone free body's
  ``6 × 6`` block is its mass matrix plus damping plus the derivative of its gyroscopic
  and centripetal bias force with respect to its velocity (MuJoCo Warp's free-body
  treatment); with Euler, only the damping (``mjDSBL_EULERDAMP``/``mjDSBL_DAMPER`` off);
* ``qacc = A⁻¹ efc.Ma`` by a dense LU factorization with partial pivoting (``A`` is not
  symmetric where a free body's gyroscopic block is), or the solver's ``qacc`` where
  MuJoCo Warp integrates without a solve;
* ``qvel += h qacc``, ``qpos`` advanced with the new ``qvel`` (quaternions of free and
  ball joints by the exponential map, renormalized), ``time += h``, the contact and row
  overflow bits (printed like MuJoCo Warp's, per ``opt.warn_overflow``), and
  ``qacc_warmstart = qacc`` (the solver's).

The result equals MuJoCo Warp's to float32 rounding (a dense LU in place of the block
LDL); ``tests/test_warp_fused.py`` compares the states over dozens of steps on every task.

:func:`unsupported` names why a model cannot use it (another integrator, activations or
actuator delays, tendons, fluids, flex, plasticity, sleeping islands, other actuator
kinds, actuator damping, joint actuator-force limits, more than ``MAX_NV`` dofs); the
engine then keeps MuJoCo Warp's integration.
"""

# no `from __future__ import annotations`: Warp resolves the @wp.func annotations (closure
# types) at definition
import functools
from typing import Any

import mujoco_warp as mjw
import numpy as np
import warp as wp
from mujoco_warp._src import types as _types

from riskdr_backends import warp_solver
from riskdr_backends.warp_topology import Topology

_vec10 = _types.vec10

MAX_NV = warp_solver.MAX_NV
BLOCK_DIM = warp_solver.BLOCK_DIM

_EULER = int(mjw.IntegratorType.EULER)
_IMPLICITFAST = int(mjw.IntegratorType.IMPLICITFAST)
_FREE, _BALL, _SLIDE, _HINGE = (int(mjw.JointType.FREE), int(mjw.JointType.BALL),
                                int(mjw.JointType.SLIDE), int(mjw.JointType.HINGE))
_NEFC, _BROADPHASE, _NARROWPHASE = (int(mjw.OverflowType.NEFC),
                                    int(mjw.OverflowType.BROADPHASE),
                                    int(mjw.OverflowType.NARROWPHASE))
_MINVAL = 1e-15  # mujoco.mjMINVAL


def _nonzero(model: Any, *names: str) -> str | None:
    """The first ``mujoco_warp`` Model field of ``names`` with a nonzero entry."""
    for name in names:
        value = getattr(model, name, None)
        if value is not None and np.any(np.asarray(value.numpy() if hasattr(value, "numpy")
                                                   else value)):
            return name
    return None


def unsupported(model: Any, fields: tuple[str, ...] = ()) -> str | None:
    """Why ``model`` (a ``mujoco_warp`` Model whose ``MjModel`` fields ``fields`` are
    randomized per world) cannot use :func:`advance`, or None if it can."""
    opt = model.opt
    integrator = int(opt.integrator)
    if integrator not in (_EULER, _IMPLICITFAST):
        return ("the fused integration tail handles the Euler and implicitfast integrators "
                f"(opt.integrator is {mjw.IntegratorType(integrator).name})")
    if not 0 < model.nv <= MAX_NV:
        return f"nv = {model.nv} is outside 1..{MAX_NV}"
    if int(opt.enableflags) & int(mjw.EnableBit.SLEEP):
        return "sleeping islands are not supported"
    for name in ("na", "nhistory", "ntendon", "nflex", "nplastic"):
        if int(getattr(model, name, 0)):
            return f"{name} = {int(getattr(model, name))} (the fused tail needs 0)"
    if _nonzero(model.opt, "density", "viscosity"):
        return "fluid forces (opt.density, opt.viscosity) are not supported"
    randomized = {"actuator_damping", "actuator_dampingpoly", "jnt_actfrclimited"} & set(
        fields)
    bad = sorted(randomized) or [_nonzero(model, "actuator_damping", "actuator_dampingpoly",
                                          "jnt_actfrclimited")]
    if bad[0] is not None:
        return f"{bad[0]} is not supported"
    trn = model.actuator_trntype.numpy()
    jnt_type = model.jnt_type.numpy()
    trnid = model.actuator_trnid.numpy()
    for a in range(int(model.nu)):
        if int(trn[a]) != int(mjw.TrnType.JOINT) or int(jnt_type[trnid[a][0]]) not in (
                _SLIDE, _HINGE):
            return f"actuator {a} does not act on a hinge or slide joint"
    for name, kinds, allowed in (
            ("actuator_dyntype", (mjw.DynType.NONE,), "none"),
            ("actuator_gaintype", (mjw.GainType.FIXED, mjw.GainType.AFFINE), "fixed, affine"),
            ("actuator_biastype", (mjw.BiasType.NONE, mjw.BiasType.AFFINE), "none, affine")):
        values = getattr(model, name).numpy()
        if not np.isin(values, [int(k) for k in kinds]).all():
            return f"{name} other than {allowed} is not supported"
    return None


def free_dof_address(model: Any) -> np.ndarray:
    """``(nfree,)`` int32: the first dof of each standalone free body (a free joint whose
    body is its own kinematic tree), whose implicitfast block has the gyroscopic term."""
    free = np.asarray(model.body_freeadr.numpy(), np.int32).reshape(-1)
    dofadr = model.body_dofadr.numpy()
    return np.asarray([int(dofadr[b]) for b in free], np.int32)


@functools.cache
def _kernel(top: Topology, free: tuple[tuple[int, int], ...], implicit: bool, damping: bool,
            actuation: bool, free_damping: bool, solve: bool, warn: int,
            record: bool = False) -> Any:
    """The tail kernel for the model's topology ``top`` and its standalone free bodies
    ``free`` (``(first dof, body)`` each): every loop over joints, actuators and ``M``'s
    entries unrolled with constant indices, all sizes and branches static. With ``record``
    it also does the engine's per-step record (:class:`Tail`'s ``record``)."""
    RECORD = record
    NV, NJNT, NU, NFREE = top.nv, top.njnt, top.nu, len(free)
    M_ADR = {(i, j): a for i, j, a in top.m_dense}
    IMPLICIT, DAMPING, ACTUATION, SOLVE = implicit, damping, actuation, solve
    FREE_DAMPING = free_damping
    FREE, BALL = _FREE, _BALL
    WARN_NEFC = bool(warn & _NEFC)
    WARN_BROAD = bool(warn & _BROADPHASE)
    WARN_NARROW = bool(warn & _NARROWPHASE)
    NEFC_BIT, BROAD_BIT, NARROW_BIT, MINVAL = _NEFC, _BROADPHASE, _NARROWPHASE, _MINVAL
    vec = wp.types.vector(length=NV, dtype=float)
    mat = wp.types.matrix(shape=(NV, NV), dtype=float)

    @wp.func
    def lu_solve(A_in: mat, b_in: vec) -> vec:
        """``A⁻¹ b`` by Gaussian elimination with partial pivoting (``A`` nonsingular)."""
        A = A_in * 1.0
        b = b_in * 1.0
        for k in range(NV):
            p = k
            big = wp.abs(A[k, k])
            for i in range(k + 1, NV):
                if wp.abs(A[i, k]) > big:
                    big = wp.abs(A[i, k])
                    p = i
            if p != k:
                for j in range(NV):
                    t = A[k, j]
                    A[k, j] = A[p, j]
                    A[p, j] = t
                t = b[k]
                b[k] = b[p]
                b[p] = t
            piv = A[k, k]
            if wp.abs(piv) < MINVAL:
                piv = MINVAL
            for i in range(k + 1, NV):
                f = A[i, k] / piv
                if f != 0.0:
                    for j in range(k + 1, NV):
                        A[i, j] -= f * A[k, j]
                    b[i] -= f * b[k]
            A[k, k] = piv
        x = vec()
        for ii in range(NV):
            i = NV - 1 - ii
            s = b[i]
            for j in range(i + 1, NV):
                s -= A[i, j] * x[j]
            x[i] = s / A[i, i]
        return x

    @wp.func
    def quat_step(q_in: wp.vec4, w: wp.vec3, h: float) -> wp.vec4:
        """``q`` (w, x, y, z) advanced by the body-frame angular velocity ``w`` over ``h``:
        ``normalize(normalize(q) ⊗ exp(h w / 2))``."""
        q = wp.normalize(q_in)
        speed = wp.length(w)
        axis = wp.vec3(0.0)
        if speed > 0.0:
            axis = w / speed
        half = 0.5 * h * speed
        s = wp.sin(half)
        r = wp.vec4(wp.cos(half), axis[0] * s, axis[1] * s, axis[2] * s)
        out = wp.vec4(q[0] * r[0] - q[1] * r[1] - q[2] * r[2] - q[3] * r[3],
                      q[0] * r[1] + q[1] * r[0] + q[2] * r[3] - q[3] * r[2],
                      q[0] * r[2] - q[1] * r[3] + q[2] * r[0] + q[3] * r[1],
                      q[0] * r[3] + q[1] * r[2] - q[2] * r[1] + q[3] * r[0])
        return wp.normalize(out)

    @wp.func
    def skew(a: wp.vec3) -> wp.mat33:
        """``skew(a) b = a × b``."""
        return wp.mat33(0.0, -a[2], a[1], a[2], 0.0, -a[0], -a[1], a[0], 0.0)

    @wp.kernel(module="unique", enable_backward=False, name="riskdr_fused_tail")
    def kernel(
        opt_timestep: wp.array(dtype=float),
        dof_damping: wp.array2d(dtype=float),
        dof_dampingpoly: wp.array2d(dtype=wp.vec2),
        actuator_gainprm: wp.array2d(dtype=_vec10),
        actuator_biasprm: wp.array2d(dtype=_vec10),
        actuator_gear: wp.array2d(dtype=wp.spatial_vector),
        actuator_forcerange: wp.array2d(dtype=wp.vec2),
        njmax: int,
        naconmax: int,
        M_in: wp.array2d(dtype=float),
        qpos_in: wp.array2d(dtype=float),
        qvel_in: wp.array2d(dtype=float),
        qacc_in: wp.array2d(dtype=float),
        Ma_in: wp.array2d(dtype=float),
        ctrl_in: wp.array2d(dtype=float),
        actuator_force_in: wp.array2d(dtype=float),
        xpos_in: wp.array2d(dtype=wp.vec3),
        xmat_in: wp.array2d(dtype=wp.mat33),
        subtree_com_in: wp.array2d(dtype=wp.vec3),
        crb_in: wp.array2d(dtype=_vec10),
        nefc_in: wp.array(dtype=int),
        nacon_in: wp.array(dtype=int),
        ncollision_in: wp.array(dtype=int),
        time_in: wp.array(dtype=float),
        record_t: int,
        record_ctrl: wp.array3d(dtype=float),
        qpos_out: wp.array2d(dtype=float),
        qvel_out: wp.array2d(dtype=float),
        qacc_warmstart_out: wp.array2d(dtype=float),
        time_out: wp.array(dtype=float),
        overflow_out: wp.array(dtype=int),
        record_q_out: wp.array3d(dtype=float),
        record_v_out: wp.array3d(dtype=float),
        ctrl_out: wp.array2d(dtype=float),
    ):
        w = wp.tid()
        h = opt_timestep[w % opt_timestep.shape[0]]
        qvel = vec()
        qacc = vec()
        for i in range(NV):
            qvel[i] = qvel_in[w, i]
            qacc[i] = qacc_in[w, i]

        if wp.static(SOLVE):
            A = mat()
            for e in range(wp.static(len(top.m_dense))):
                A[wp.static(top.m_dense[e][0]), wp.static(top.m_dense[e][1])] = M_in[
                    w, wp.static(top.m_dense[e][2])]
            if wp.static(DAMPING):  # A += h ∂(damping force)/∂v, on the diagonal
                for i in range(NV):
                    b = dof_damping[w % dof_damping.shape[0], i]
                    poly = dof_dampingpoly[w % dof_dampingpoly.shape[0], i]
                    v = wp.abs(qvel[i])
                    A[i, i] += h * (b + 2.0 * poly[0] * v + 3.0 * poly[1] * v * v)
            if wp.static(ACTUATION):  # A -= h ∂(actuator force)/∂v: moment² · d force/d v
                for a in range(NU):
                    gain = actuator_gainprm[w % actuator_gainprm.shape[0], a]
                    bias = actuator_biasprm[w % actuator_biasprm.shape[0], a]
                    dfdv = bias[2] + gain[2] * ctrl_in[w, a]
                    if wp.static(top.actuator_forcelimited[a]):
                        f = actuator_force_in[w, a]
                        rng = actuator_forcerange[w % actuator_forcerange.shape[0], a]
                        if f <= rng[0] or f >= rng[1]:
                            dfdv = 0.0
                    k = wp.static(top.act_dof[a])
                    g = actuator_gear[w % actuator_gear.shape[0], a][0]
                    A[k, k] -= h * g * g * dfdv
            if wp.static(IMPLICIT and NFREE > 0):
                for fb in range(NFREE):
                    k = wp.static(free[fb][0])
                    body = wp.static(free[fb][1])
                    # the block is the body's mass matrix (+ damping), without the
                    # actuator terms (no actuator can act on a free joint here)
                    for r in range(6):
                        for c in range(6):
                            val = float(0.0)
                            if wp.static(M_ADR.get((free[fb][0] + r, free[fb][0] + c),
                                                   -1) >= 0):
                                val = M_in[w, wp.static(M_ADR.get(
                                    (free[fb][0] + r, free[fb][0] + c), -1))]
                            A[k + r, k + c] = val
                        if wp.static(FREE_DAMPING):
                            b = dof_damping[w % dof_damping.shape[0], k + r]
                            poly = dof_dampingpoly[w % dof_dampingpoly.shape[0], k + r]
                            v = wp.abs(qvel[k + r])
                            A[k + r, k + r] += h * (b + 2.0 * poly[0] * v
                                                    + 3.0 * poly[1] * v * v)
                    # + h ∂(bias force)/∂v of a rigid body spinning at the world angular
                    # velocity ω = R ω_local, com offset s from its origin, mass m and
                    # world inertia I about the com: force m ω×(ω×s), torque about the
                    # origin s × (m ω×(ω×s)) + ω × (I ω)
                    crb = crb_in[w, body]
                    mass = crb[9]
                    inertia = wp.mat33(crb[0], crb[3], crb[4], crb[3], crb[1], crb[5],
                                       crb[4], crb[5], crb[2])
                    R = xmat_in[w, body]
                    s = subtree_com_in[w, body] - xpos_in[w, body]
                    om = R @ wp.vec3(qvel[k + 3], qvel[k + 4], qvel[k + 5])
                    # ∂[ω×(ω×s)]/∂ω = ω sᵀ + (ω·s) 1 - 2 s ωᵀ
                    D = (wp.outer(om, s) + wp.identity(n=3, dtype=float) * wp.dot(om, s)
                         - 2.0 * wp.outer(s, om))
                    dforce = mass * D @ R
                    dtorque = wp.transpose(R) @ (mass * skew(s) @ D + skew(om) @ inertia
                                                 - skew(inertia @ om)) @ R
                    for r in range(3):
                        for c in range(3):
                            A[k + r, k + 3 + c] += h * dforce[r, c]
                            A[k + 3 + r, k + 3 + c] += h * dtorque[r, c]
            Ma = vec()
            for i in range(NV):
                Ma[i] = Ma_in[w, i]
            qacc = lu_solve(A, Ma)

        # semi-implicit Euler: velocities first, positions with the new velocities
        for i in range(NV):
            qvel[i] = qvel[i] + h * qacc[i]
            qvel_out[w, i] = qvel[i]
        for j in range(NJNT):
            qa = wp.static(top.jnt_qposadr[j])
            da = wp.static(top.jnt_dofadr[j])
            if wp.static(top.jnt_type[j] == FREE):
                for c in range(3):
                    qpos_out[w, qa + c] = qpos_in[w, qa + c] + h * qvel[da + c]
                q = wp.vec4(qpos_in[w, qa + 3], qpos_in[w, qa + 4], qpos_in[w, qa + 5],
                            qpos_in[w, qa + 6])
                q = quat_step(q, wp.vec3(qvel[da + 3], qvel[da + 4], qvel[da + 5]), h)
                for c in range(4):
                    qpos_out[w, qa + 3 + c] = q[c]
            elif wp.static(top.jnt_type[j] == BALL):
                q = wp.vec4(qpos_in[w, qa], qpos_in[w, qa + 1], qpos_in[w, qa + 2],
                            qpos_in[w, qa + 3])
                q = quat_step(q, wp.vec3(qvel[da], qvel[da + 1], qvel[da + 2]), h)
                for c in range(4):
                    qpos_out[w, qa + c] = q[c]
            else:
                qpos_out[w, qa] = qpos_in[w, qa] + h * qvel[da]
        for i in range(NV):
            qacc_warmstart_out[w, i] = qacc_in[w, i]
        time_out[w] = time_in[w] + h
        if wp.static(RECORD):  # the new state at step record_t, the next step's controls
            for i in range(qpos_out.shape[1]):
                record_q_out[w, record_t, i] = qpos_out[w, i]
            for i in range(NV):
                record_v_out[w, record_t, i] = qvel[i]
            if record_t < record_ctrl.shape[1]:
                for j in range(ctrl_out.shape[1]):
                    ctrl_out[w, j] = record_ctrl[w, record_t, j]

        # the overflow bits of MuJoCo Warp's time update (and its printed warnings)
        flags = int(0)
        if nefc_in[w] > njmax:
            if wp.static(WARN_NEFC):
                wp.printf("nefc overflow - please increase njmax beyond %u\n", njmax)
            flags = flags | NEFC_BIT
        if ncollision_in[0] > naconmax:
            if wp.static(WARN_BROAD) and w == 0:
                wp.printf("broadphase overflow - please increase naconmax beyond %u\n", naconmax)
            flags = flags | BROAD_BIT
        if nacon_in[0] > naconmax:
            if wp.static(WARN_NARROW) and w == 0:
                wp.printf("narrowphase overflow - please increase naconmax beyond %u\n", naconmax)
            flags = flags | NARROW_BIT
        if flags != 0:
            overflow_out[w] = overflow_out[w] | flags

    return kernel


class Tail:
    """The fused integration tail of one ``mujoco_warp`` model: ``tail(m, d)`` is a drop-in
    for ``mujoco_warp``'s ``euler(m, d)`` / ``implicit(m, d)`` when :func:`unsupported`
    is None (its kernel generated once for the model's topology and free bodies).
    """

    def __init__(self, model: Any, device: Any):
        self.topology = Topology.of(model)
        free_body = np.asarray(model.body_freeadr.numpy(), np.int32).reshape(-1)
        self.free = tuple(zip((int(k) for k in free_dof_address(model)),
                              (int(b) for b in free_body), strict=True))
        self.nfree = len(self.free)
        #: None, or ``(t, ctrl (W, H, nu), out_q (W, H + 1, nq), out_v (W, H + 1, nv))``:
        #: the next call also records its new state at row ``t`` of ``out_q``/``out_v`` and
        #: loads ``ctrl[:, t]`` into ``d.ctrl`` if ``t < H`` (the engine's per-step
        #: ``_record``, in the same launch)
        self.record: tuple[int, Any, Any, Any] | None = None
        # stands in for the record's arrays when there is none (made here, never inside a
        # graph capture)
        self._none = wp.zeros((1, 1, 1), dtype=float, device=device)

    def __call__(self, m: Any, d: Any) -> None:
        flags = int(m.opt.disableflags)
        implicit = int(m.opt.integrator) == _IMPLICITFAST
        DB = mjw.DisableBit
        if implicit:
            # MuJoCo Warp: M - h qDeriv (actuators and dampers together, unless either is
            # off), the free bodies' blocks always; no solve when all three are off
            both = not flags & (int(DB.ACTUATION) | int(DB.DAMPER))
            solve = (flags & (int(DB.ACTUATION) | int(DB.SPRING) | int(DB.DAMPER))) != (
                int(DB.ACTUATION) | int(DB.SPRING) | int(DB.DAMPER))
            damping, actuation = both, both and m.nu > 0
        else:  # Euler: the dampers implicitly, unless EULERDAMP or DAMPER is off
            solve = not flags & (int(DB.EULERDAMP) | int(DB.DAMPER))
            damping, actuation = solve, False
        free_damping = not flags & int(DB.DAMPER)  # free bodies: damping unless DAMPER off
        kernel = _kernel(self.topology, self.free, implicit, bool(damping),
                         bool(actuation), bool(free_damping), bool(solve),
                         int(m.opt.warn_overflow), self.record is not None)
        if self.record is not None:
            t, ctrl, out_q, out_v = self.record
        else:  # the kernel without the record: these arrays are never read or written
            t, ctrl = 0, self._none
            out_q = out_v = ctrl
        wp.launch(kernel, dim=d.nworld, block_dim=BLOCK_DIM,
                  inputs=[m.opt.timestep, m.dof_damping, m.dof_dampingpoly,
                          m.actuator_gainprm, m.actuator_biasprm, m.actuator_gear,
                          m.actuator_forcerange, d.njmax, d.naconmax, d.M, d.qpos, d.qvel,
                          d.qacc, d.efc.Ma, d.ctrl, d.actuator_force, d.xpos, d.xmat,
                          d.subtree_com, d.crb, d.nefc, d.nacon, d.ncollision, d.time, t,
                          ctrl],
                  outputs=[d.qpos, d.qvel, d.qacc_warmstart, d.time, d.overflow, out_q,
                           out_v, d.ctrl])
