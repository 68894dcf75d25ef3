"""A fused velocity stage for MuJoCo Warp: one kernel launch from ``qvel`` to ``qacc_smooth``.

Between the position stage (kinematics, ``cdof``, ``cinert``, ``M``, contacts and rows,
transmission) and the constraint solver, MuJoCo Warp's step launches ~15 small kernels and
memsets: actuator velocities, the bodies' spatial velocities ``cvel`` and ``cdof_dot``,
the passive forces, the recursive Newton-Euler bias forces (``cacc``, ``cfrc``, subtree
sums, ``qfrc_bias``), the actuator forces and ``qfrc_actuator``, ``qfrc_smooth`` and its
solve ``qacc_smooth = M⁻¹ qfrc_smooth`` (one launch per kinematic tree). :func:`Velocity`
runs all of it with one thread per world, walking the body tree serially:

* ``cvel`` down the tree (``cvel_b = cvel_parent + Σ cdof qvel``, joint by joint, with
  ``cdof_dot = cvel × cdof`` taken before each joint's own motion; zero for a free
  joint's translations), ``actuator_velocity = gear · qvel`` of the actuated joint;
* ``cacc_b = cacc_parent + Σ cdof_dot qvel`` from the world's ``(0, -gravity)``, the body
  forces ``cinert cacc + cvel ×* (cinert cvel)``, summed up the tree into ``cfrc_int``,
  ``qfrc_bias = cdof · cfrc_int`` of each dof's body;
* springs on hinges and slides ``-(q - q_spring)(k + k₁ x + k₂ x²)``,
  ``qfrc_damper = -damping(v) v`` (linear and polynomial dof damping), gravity
  compensation (``-gravcomp m g`` at each body's centre of mass through the Jacobian of
  its ancestors' dofs), ``qfrc_passive`` their sum;
* actuator forces ``gain · ctrl + bias`` (control clamped to ``ctrlrange``, fixed or
  affine gain, none or affine bias, force clamped to ``forcerange``), ``qfrc_actuator``;
* ``qfrc_smooth = qfrc_passive - qfrc_bias + qfrc_actuator + qfrc_applied`` and
  ``qacc_smooth`` by a dense Cholesky factorization of ``M``.

The same quantities as MuJoCo Warp's kernels to float32 rounding (sums in another order);
``tests/test_warp_fused.py`` compares them and the states on every task. It is used only
together with the fused solver (MuJoCo Warp's solver reads the factor of ``M`` that this
stage does not write). Applied Cartesian forces (``xfrc_applied``) are not added: the warp
engine never sets them.

:func:`unsupported` names why a model cannot use it; the engine then keeps MuJoCo Warp's
kernels for this stage.
"""

# no `from __future__ import annotations`: Warp resolves the @wp.func annotations (closure
# types) at definition
import functools
from typing import Any

import mujoco_warp as mjw
import numpy as np
import warp as wp
from mujoco_warp._src import types as _types

from riskdr_backends import warp_algebra, warp_solver, warp_tail

MAX_NV = warp_solver.MAX_NV
BLOCK_DIM = warp_solver.BLOCK_DIM
_vec10 = _types.vec10
_FREE, _BALL = int(mjw.JointType.FREE), int(mjw.JointType.BALL)


def unsupported(model: Any, fields: tuple[str, ...] = ()) -> str | None:
    """Why ``model`` (a ``mujoco_warp`` Model, ``MjModel`` fields ``fields`` randomized)
    cannot use :class:`Velocity`, or None if it can."""
    # the tail's conditions cover activations, delays, tendons, fluids, flex, plasticity,
    # sleep and the actuator kinds; the integrator does not matter here
    opt = model.opt
    integrator = int(opt.integrator)
    if integrator == int(mjw.IntegratorType.DISCRETE):
        return "the discrete integrator is not supported"
    saved = opt.integrator
    opt.integrator = mjw.IntegratorType.EULER
    try:
        reason = warp_tail.unsupported(model, fields)
    finally:
        opt.integrator = saved
    if reason is not None:
        return reason
    if int(model.nsensor):
        return f"nsensor = {int(model.nsensor)} (sensors read this stage's intermediates)"
    if int(opt.enableflags) & int(mjw.EnableBit.ENERGY):
        return "the energy computation (mjENBL_ENERGY) is not supported"
    if int(opt.disableflags) & int(mjw.DisableBit.ACTUATION):
        return "disabled actuation is not supported"
    jnt_type = model.jnt_type.numpy()
    quat = np.isin(jnt_type, [_FREE, _BALL])
    stiff = np.abs(model.jnt_stiffness.numpy()).sum(0) + np.abs(
        model.jnt_stiffnesspoly.numpy()).reshape(-1, jnt_type.size, 2).sum((0, 2))
    if quat.any() and ("jnt_stiffness" in fields or "jnt_stiffnesspoly" in fields
                       or (stiff[quat] != 0).any()):
        return "springs on free or ball joints are not supported"
    if "jnt_actgravcomp" in fields or warp_tail._nonzero(model, "jnt_actgravcomp"):
        return "actuator gravity compensation (jnt_actgravcomp) is not supported"
    if bool(getattr(model, "flg_adhesion", False)):
        return "adhesion actuators are not supported"
    nu = int(model.nu)
    if nu and (not np.array_equal(model.actuator_ctrladr.numpy(), np.arange(nu))
               or not (model.actuator_ctrlnum.numpy() == 1).all()):
        return "actuators with other than one control each are not supported"
    if getattr(model.callback, "control", None) or getattr(model.callback, "passive", None):
        return "control and passive callbacks are not supported"
    for name in ("act_dyn", "act_gain", "act_bias"):
        if getattr(model.callback, name, None):
            return f"the {name} callback is not supported"
    return None


@functools.cache
def _kernel(nv: int, njnt: int, nbody: int, nu: int, gravity: bool, spring: bool,
            damper: bool, clampctrl: bool) -> Any:
    """The stage's kernel for ``nv`` dofs, ``njnt`` joints, ``nbody`` bodies, ``nu``
    actuators."""
    NV, NJNT, NBODY, NU = nv, njnt, nbody, nu
    GRAVITY, SPRING, DAMPER, CLAMPCTRL = gravity, spring, damper, clampctrl
    FREE, BALL = _FREE, _BALL
    vec = wp.types.vector(length=NV, dtype=float)
    mat = wp.types.matrix(shape=(NV, NV), dtype=float)
    sv = wp.spatial_vector

    pair, top, bottom = warp_algebra.pair, warp_algebra.top, warp_algebra.bottom
    inertia_times = warp_algebra.inertia_times
    cholesky_solve = warp_algebra.cholesky_solve(NV)

    @wp.func
    def cross_motion(u: sv, v: sv) -> sv:
        """``u × v`` of two motion vectors (angular, linear)."""
        return pair(wp.cross(top(u), top(v)),
                    wp.cross(bottom(u), top(v)) + wp.cross(top(u), bottom(v)))

    @wp.func
    def cross_force(v: sv, f: sv) -> sv:
        """``v ×* f`` of a motion and a force vector."""
        return pair(wp.cross(top(v), top(f)) + wp.cross(bottom(v), bottom(f)),
                    wp.cross(top(v), bottom(f)))

    @wp.kernel(module="unique", enable_backward=False)
    def kernel(
        m_adr: wp.array2d(dtype=int),
        opt_gravity: wp.array(dtype=wp.vec3),
        body_parentid: wp.array(dtype=int),
        body_rootid: wp.array(dtype=int),
        body_jntadr: wp.array(dtype=int),
        body_jntnum: wp.array(dtype=int),
        body_dofadr: wp.array(dtype=int),
        body_mass: wp.array2d(dtype=float),
        body_gravcomp: wp.array2d(dtype=float),
        body_isdofancestor: wp.array2d(dtype=int),
        jnt_type: wp.array(dtype=int),
        jnt_qposadr: wp.array(dtype=int),
        jnt_dofadr: wp.array(dtype=int),
        jnt_stiffness: wp.array2d(dtype=float),
        jnt_stiffnesspoly: wp.array2d(dtype=wp.vec2),
        qpos_spring: wp.array2d(dtype=float),
        dof_bodyid: wp.array(dtype=int),
        dof_damping: wp.array2d(dtype=float),
        dof_dampingpoly: wp.array2d(dtype=wp.vec2),
        act_dof: wp.array(dtype=int),
        actuator_gaintype: wp.array(dtype=int),
        actuator_biastype: wp.array(dtype=int),
        actuator_gainprm: wp.array2d(dtype=_vec10),
        actuator_biasprm: wp.array2d(dtype=_vec10),
        actuator_gear: wp.array2d(dtype=wp.spatial_vector),
        actuator_ctrllimited: wp.array(dtype=bool),
        actuator_ctrlrange: wp.array2d(dtype=wp.vec2),
        actuator_forcelimited: wp.array(dtype=bool),
        actuator_forcerange: wp.array2d(dtype=wp.vec2),
        qpos_in: wp.array2d(dtype=float),
        qvel_in: wp.array2d(dtype=float),
        ctrl_in: wp.array2d(dtype=float),
        qfrc_applied_in: wp.array2d(dtype=float),
        cdof_in: wp.array2d(dtype=wp.spatial_vector),
        cinert_in: wp.array2d(dtype=_vec10),
        xipos_in: wp.array2d(dtype=wp.vec3),
        subtree_com_in: wp.array2d(dtype=wp.vec3),
        actuator_length_in: wp.array2d(dtype=float),
        M_in: wp.array2d(dtype=float),
        actuator_velocity_out: wp.array2d(dtype=float),
        cvel_out: wp.array2d(dtype=wp.spatial_vector),
        cdof_dot_out: wp.array2d(dtype=wp.spatial_vector),
        cacc_out: wp.array2d(dtype=wp.spatial_vector),
        cfrc_int_out: wp.array2d(dtype=wp.spatial_vector),
        qfrc_spring_out: wp.array2d(dtype=float),
        qfrc_damper_out: wp.array2d(dtype=float),
        qfrc_gravcomp_out: wp.array2d(dtype=float),
        qfrc_passive_out: wp.array2d(dtype=float),
        qfrc_bias_out: wp.array2d(dtype=float),
        actuator_force_out: wp.array2d(dtype=float),
        qfrc_actuator_out: wp.array2d(dtype=float),
        qfrc_smooth_out: wp.array2d(dtype=float),
        qacc_smooth_out: wp.array2d(dtype=float),
    ):
        w = wp.tid()
        qvel = vec()
        for i in range(NV):
            qvel[i] = qvel_in[w, i]

        # ---- velocities down the tree, accelerations (gravity as the world's) with them
        cvel_out[w, 0] = sv()
        g = wp.vec3(0.0)
        if wp.static(GRAVITY):
            g = opt_gravity[w % opt_gravity.shape[0]]
        cacc_out[w, 0] = pair(wp.vec3(0.0), -g)
        for b in range(1, NBODY):
            p = body_parentid[b]
            v = cvel_out[w, p]
            a = cacc_out[w, p]
            dof = body_dofadr[b]
            j0 = body_jntadr[b]
            for j in range(j0, j0 + body_jntnum[b]):
                t = jnt_type[j]
                n = 1
                if t == FREE:
                    for k in range(3):  # translations first: no velocity product
                        cdof_dot_out[w, dof + k] = sv()
                        v += cdof_in[w, dof + k] * qvel[dof + k]
                    dof += 3
                    n = 3
                elif t == BALL:
                    n = 3
                for k in range(n):
                    cd = cross_motion(v, cdof_in[w, dof + k])
                    cdof_dot_out[w, dof + k] = cd
                    a += cd * qvel[dof + k]
                for k in range(n):
                    v += cdof_in[w, dof + k] * qvel[dof + k]
                dof += n
            cvel_out[w, b] = v
            cacc_out[w, b] = a

        # ---- body forces, summed up the tree (children after parents: reverse order)
        for b in range(NBODY):
            cfrc_int_out[w, b] = sv()
        for bb in range(NBODY - 1):
            b = NBODY - 1 - bb
            c = cinert_in[w, b]
            v = cvel_out[w, b]
            f = cfrc_int_out[w, b] + inertia_times(c, cacc_out[w, b]) + cross_force(
                v, inertia_times(c, v))
            cfrc_int_out[w, b] = f
            cfrc_int_out[w, body_parentid[b]] = cfrc_int_out[w, body_parentid[b]] + f

        # ---- passive forces: hinge and slide springs, dof damping, gravity compensation
        passive = vec()
        if wp.static(SPRING):
            for j in range(NJNT):
                t = jnt_type[j]
                if t != FREE and t != BALL:
                    stiff = jnt_stiffness[w % jnt_stiffness.shape[0], j]
                    spoly = jnt_stiffnesspoly[w % jnt_stiffnesspoly.shape[0], j]
                    qa = jnt_qposadr[j]
                    x = qpos_in[w, qa] - qpos_spring[w % qpos_spring.shape[0], qa]
                    passive[jnt_dofadr[j]] = -x * (stiff + spoly[0] * x + spoly[1] * x * x)
        for i in range(NV):
            qfrc_spring_out[w, i] = passive[i]
            damper = float(0.0)
            if wp.static(DAMPER):
                b0 = dof_damping[w % dof_damping.shape[0], i]
                poly = dof_dampingpoly[w % dof_dampingpoly.shape[0], i]
                s = wp.abs(qvel[i])
                damper = -qvel[i] * (b0 + poly[0] * s + poly[1] * s * s)
            qfrc_damper_out[w, i] = damper
            passive[i] += damper
        gravcomp = vec()
        if wp.static(GRAVITY):
            for b in range(1, NBODY):
                gc = body_gravcomp[w % body_gravcomp.shape[0], b]
                if gc != 0.0:
                    weight = -g * body_mass[w % body_mass.shape[0], b] * gc
                    arm = xipos_in[w, b] - subtree_com_in[w, body_rootid[b]]
                    for i in range(NV):
                        if body_isdofancestor[b, i] != 0:
                            cd = cdof_in[w, i]
                            gravcomp[i] += wp.dot(bottom(cd) + wp.cross(top(cd), arm), weight)
        for i in range(NV):
            qfrc_gravcomp_out[w, i] = gravcomp[i]
            passive[i] += gravcomp[i]
            qfrc_passive_out[w, i] = passive[i]

        # ---- actuators on hinge and slide joints
        actuation = vec()
        for u in range(NU):
            k = act_dof[u]
            gear = actuator_gear[w % actuator_gear.shape[0], u][0]
            speed = gear * qvel[k]
            actuator_velocity_out[w, u] = speed
            ctrl = ctrl_in[w, u]
            if wp.static(CLAMPCTRL) and actuator_ctrllimited[u]:
                r = actuator_ctrlrange[w % actuator_ctrlrange.shape[0], u]
                ctrl = wp.clamp(ctrl, r[0], r[1])
            length = actuator_length_in[w, u]
            gp = actuator_gainprm[w % actuator_gainprm.shape[0], u]
            bp = actuator_biasprm[w % actuator_biasprm.shape[0], u]
            gain = gp[0]
            if actuator_gaintype[u] != 0:  # affine
                gain = gp[0] + gp[1] * length + gp[2] * speed
            bias = float(0.0)
            if actuator_biastype[u] != 0:  # affine
                bias = bp[0] + bp[1] * length + bp[2] * speed
            force = gain * ctrl + bias
            if actuator_forcelimited[u]:
                r = actuator_forcerange[w % actuator_forcerange.shape[0], u]
                force = wp.clamp(force, r[0], r[1])
            actuator_force_out[w, u] = force
            actuation[k] += gear * force

        # ---- bias forces, the smooth force and its acceleration
        rhs = vec()
        for i in range(NV):
            bias_i = wp.dot(cdof_in[w, i], cfrc_int_out[w, dof_bodyid[i]])
            qfrc_bias_out[w, i] = bias_i
            qfrc_actuator_out[w, i] = actuation[i]
            rhs[i] = passive[i] - bias_i + actuation[i] + qfrc_applied_in[w, i]
            qfrc_smooth_out[w, i] = rhs[i]
        M = mat()
        for i in range(NV):
            for j in range(NV):
                adr = m_adr[i, j]
                if adr >= 0:
                    M[i, j] = M_in[w, adr]
        y = cholesky_solve(M, rhs)
        for i in range(NV):
            qacc_smooth_out[w, i] = y[i]

    return kernel


class Velocity:
    """The fused velocity stage of one ``mujoco_warp`` model: ``stage(m, d)`` is a drop-in
    for ``mujoco_warp``'s ``fwd_velocity(m, d)``, after which ``fwd_actuation`` and
    ``fwd_acceleration`` have nothing left to do (the engine skips them), when
    :func:`unsupported` is None."""

    def __init__(self, model: Any, device: Any):
        self.m_adr = wp.array(warp_solver.dense_m_address(model), dtype=int, device=device)
        trnid = model.actuator_trnid.numpy()
        jnt_dofadr = model.jnt_dofadr.numpy()
        act_dof = np.asarray([int(jnt_dofadr[trnid[a][0]]) for a in range(int(model.nu))],
                             np.int32)
        self.act_dof = wp.array(act_dof if act_dof.size else np.zeros(1, np.int32),
                                dtype=int, device=device)

    def __call__(self, m: Any, d: Any) -> None:
        flags = int(m.opt.disableflags)
        DB = mjw.DisableBit
        kernel = _kernel(m.nv, m.njnt, m.nbody, m.nu, not flags & int(DB.GRAVITY),
                         not flags & int(DB.SPRING), not flags & int(DB.DAMPER),
                         not flags & int(DB.CLAMPCTRL))
        wp.launch(kernel, dim=d.nworld, block_dim=BLOCK_DIM,
                  inputs=[self.m_adr, m.opt.gravity, m.body_parentid, m.body_rootid,
                          m.body_jntadr, m.body_jntnum, m.body_dofadr, m.body_mass,
                          m.body_gravcomp, m.body_isdofancestor, m.jnt_type, m.jnt_qposadr,
                          m.jnt_dofadr, m.jnt_stiffness, m.jnt_stiffnesspoly,
                          m.qpos_spring, m.dof_bodyid,
                          m.dof_damping, m.dof_dampingpoly, self.act_dof,
                          m.actuator_gaintype, m.actuator_biastype, m.actuator_gainprm,
                          m.actuator_biasprm, m.actuator_gear, m.actuator_ctrllimited,
                          m.actuator_ctrlrange, m.actuator_forcelimited,
                          m.actuator_forcerange, d.qpos, d.qvel, d.ctrl, d.qfrc_applied, d.cdof,
                          d.cinert, d.xipos, d.subtree_com, d.actuator_length, d.M],
                  outputs=[d.actuator_velocity, d.cvel, d.cdof_dot, d.cacc, d.cfrc_int,
                           d.qfrc_spring, d.qfrc_damper, d.qfrc_gravcomp, d.qfrc_passive,
                           d.qfrc_bias, d.actuator_force, d.qfrc_actuator, d.qfrc_smooth,
                           d.qacc_smooth])
