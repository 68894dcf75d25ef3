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
from riskdr_backends.warp_topology import Topology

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
def _kernel(top: Topology, gravity: bool, spring: bool, damper: bool,
            clampctrl: bool) -> Any:
    """The stage's kernel for the model's topology ``top``: every loop over bodies, joints,
    dofs and actuators unrolled with constant indices, ``cdof`` read once and the bodies'
    ``cvel``, ``cacc`` and ``cfrc_int`` kept in registers (written once)."""
    NV, NJNT, NBODY, NU = top.nv, top.njnt, top.nbody, top.nu
    LAST, BACK = NBODY - 1, -1  # the bodies leaf to root: range(LAST, 0, BACK)
    GRAVITY, SPRING, DAMPER, CLAMPCTRL = gravity, spring, damper, clampctrl
    FREE, BALL = _FREE, _BALL
    vec = wp.types.vector(length=NV, dtype=float)
    mat = wp.types.matrix(shape=(NV, NV), dtype=float)
    vec6 = wp.types.vector(length=6, dtype=float)
    bodies6 = wp.types.matrix(shape=(NBODY, 6), dtype=float)  # a row per body
    dofs6 = wp.types.matrix(shape=(max(NV, 1), 6), dtype=float)  # a row per dof
    sv = wp.spatial_vector

    pair, top_, bottom = warp_algebra.pair, warp_algebra.top, warp_algebra.bottom
    inertia_times = warp_algebra.inertia_times
    cholesky_solve = warp_algebra.cholesky_solve(NV)

    @wp.func
    def as_sv(r: vec6) -> sv:
        return sv(r[0], r[1], r[2], r[3], r[4], r[5])

    @wp.func
    def cross_motion(u: sv, v: sv) -> sv:
        """``u × v`` of two motion vectors (angular, linear)."""
        return pair(wp.cross(top_(u), top_(v)),
                    wp.cross(bottom(u), top_(v)) + wp.cross(top_(u), bottom(v)))

    @wp.func
    def cross_force(v: sv, f: sv) -> sv:
        """``v ×* f`` of a motion and a force vector."""
        return pair(wp.cross(top_(v), top_(f)) + wp.cross(bottom(v), bottom(f)),
                    wp.cross(top_(v), bottom(f)))

    @wp.kernel(module="unique", enable_backward=False, name="riskdr_fused_velocity")
    def kernel(
        opt_gravity: wp.array(dtype=wp.vec3),
        body_mass: wp.array2d(dtype=float),
        body_gravcomp: wp.array2d(dtype=float),
        jnt_stiffness: wp.array2d(dtype=float),
        jnt_stiffnesspoly: wp.array2d(dtype=wp.vec2),
        qpos_spring: wp.array2d(dtype=float),
        dof_damping: wp.array2d(dtype=float),
        dof_dampingpoly: wp.array2d(dtype=wp.vec2),
        actuator_gainprm: wp.array2d(dtype=_vec10),
        actuator_biasprm: wp.array2d(dtype=_vec10),
        actuator_gear: wp.array2d(dtype=wp.spatial_vector),
        actuator_ctrlrange: wp.array2d(dtype=wp.vec2),
        actuator_forcerange: wp.array2d(dtype=wp.vec2),
        qpos_in: wp.array2d(dtype=float),
        qvel_in: wp.array2d(dtype=float),
        ctrl_in: wp.array2d(dtype=float),
        qfrc_applied_in: wp.array2d(dtype=float),
        cdof_in: wp.array2d(dtype=wp.spatial_vector),
        cinert_in: wp.array2d(dtype=_vec10),
        xipos_in: wp.array2d(dtype=wp.vec3),
        subtree_com_in: wp.array2d(dtype=wp.vec3),
        M_in: wp.array2d(dtype=float),
        actuator_length_out: wp.array2d(dtype=float),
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
        cdof = dofs6()
        for i in range(NV):
            qvel[i] = qvel_in[w, i]
            cdof[i] = cdof_in[w, i]

        # ---- velocities down the tree, accelerations (gravity as the world's) with them
        cvel = bodies6()
        cacc = bodies6()
        g = wp.vec3(0.0)
        if wp.static(GRAVITY):
            g = opt_gravity[w % opt_gravity.shape[0]]
        cacc[0] = pair(wp.vec3(0.0), -g)
        for b in range(1, NBODY):
            p = wp.static(top.body_parentid[b])
            v = as_sv(cvel[p])
            a = as_sv(cacc[p])
            for j in range(wp.static(top.body_jntadr[b]),
                           wp.static(top.body_jntadr[b] + top.body_jntnum[b])):
                if wp.static(top.jnt_type[j] == FREE):
                    for k in range(3):  # translations first: no velocity product
                        dk = wp.static(top.jnt_dofadr[j] + k)
                        cdof_dot_out[w, dk] = sv()
                        v += as_sv(cdof[dk]) * qvel[dk]
                for k in range(wp.static(3 if top.jnt_type[j] in (FREE, BALL) else 1)):
                    dk = wp.static(top.jnt_dofadr[j] + (3 if top.jnt_type[j] == FREE else 0)
                                   + k)
                    cd = cross_motion(v, as_sv(cdof[dk]))
                    cdof_dot_out[w, dk] = cd
                    a += cd * qvel[dk]
                for k in range(wp.static(3 if top.jnt_type[j] in (FREE, BALL) else 1)):
                    dk = wp.static(top.jnt_dofadr[j] + (3 if top.jnt_type[j] == FREE else 0)
                                   + k)
                    v += as_sv(cdof[dk]) * qvel[dk]
            cvel[b] = v
            cacc[b] = a
        for b in range(NBODY):
            cvel_out[w, b] = as_sv(cvel[b])
            cacc_out[w, b] = as_sv(cacc[b])

        # ---- body forces, summed up the tree (children after parents: reverse order)
        cfrc = bodies6()
        for b in range(LAST, 0, BACK):
            c = cinert_in[w, b]
            v = as_sv(cvel[b])
            f = as_sv(cfrc[b]) + inertia_times(c, as_sv(cacc[b])) + cross_force(
                v, inertia_times(c, v))
            cfrc[b] = f
            p = wp.static(top.body_parentid[b])
            cfrc[p] = as_sv(cfrc[p]) + f
        for b in range(NBODY):
            cfrc_int_out[w, b] = as_sv(cfrc[b])

        # ---- passive forces: hinge and slide springs, dof damping, gravity compensation
        passive = vec()
        if wp.static(SPRING):
            for j in range(NJNT):
                if wp.static(top.jnt_type[j] != FREE and top.jnt_type[j] != BALL):
                    stiff = jnt_stiffness[w % jnt_stiffness.shape[0], j]
                    spoly = jnt_stiffnesspoly[w % jnt_stiffnesspoly.shape[0], j]
                    qa = wp.static(top.jnt_qposadr[j])
                    x = qpos_in[w, qa] - qpos_spring[w % qpos_spring.shape[0], qa]
                    passive[wp.static(top.jnt_dofadr[j])] = -x * (
                        stiff + spoly[0] * x + spoly[1] * x * x)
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
                    arm = xipos_in[w, b] - subtree_com_in[w, wp.static(top.body_rootid[b])]
                    for n in range(wp.static(len(top.body_ancestor_dofs[b]))):
                        i = wp.static(top.body_ancestor_dofs[b][n])
                        cd = as_sv(cdof[i])
                        gravcomp[i] += wp.dot(bottom(cd) + wp.cross(top_(cd), arm), weight)
        for i in range(NV):
            qfrc_gravcomp_out[w, i] = gravcomp[i]
            passive[i] += gravcomp[i]
            qfrc_passive_out[w, i] = passive[i]

        # ---- actuators on hinge and slide joints
        actuation = vec()
        for u in range(NU):
            k = wp.static(top.act_dof[u])
            gear = actuator_gear[w % actuator_gear.shape[0], u][0]
            speed = gear * qvel[k]
            actuator_velocity_out[w, u] = speed
            ctrl = ctrl_in[w, u]
            if wp.static(CLAMPCTRL and top.actuator_ctrllimited[u]):
                r = actuator_ctrlrange[w % actuator_ctrlrange.shape[0], u]
                ctrl = wp.clamp(ctrl, r[0], r[1])
            # the joint transmission's length, as MuJoCo Warp's transmission writes it
            length = qpos_in[w, wp.static(top.act_qposadr[u])] * gear
            actuator_length_out[w, u] = length
            gp = actuator_gainprm[w % actuator_gainprm.shape[0], u]
            bp = actuator_biasprm[w % actuator_biasprm.shape[0], u]
            gain = gp[0]
            if wp.static(top.actuator_gaintype[u] != 0):  # affine
                gain = gp[0] + gp[1] * length + gp[2] * speed
            bias = float(0.0)
            if wp.static(top.actuator_biastype[u] != 0):  # affine
                bias = bp[0] + bp[1] * length + bp[2] * speed
            force = gain * ctrl + bias
            if wp.static(top.actuator_forcelimited[u]):
                r = actuator_forcerange[w % actuator_forcerange.shape[0], u]
                force = wp.clamp(force, r[0], r[1])
            actuator_force_out[w, u] = force
            actuation[k] += gear * force

        # ---- bias forces, the smooth force and its acceleration
        rhs = vec()
        for i in range(NV):
            bias_i = wp.dot(as_sv(cdof[i]), as_sv(cfrc[wp.static(top.dof_bodyid[i])]))
            qfrc_bias_out[w, i] = bias_i
            qfrc_actuator_out[w, i] = actuation[i]
            rhs[i] = passive[i] - bias_i + actuation[i] + qfrc_applied_in[w, i]
            qfrc_smooth_out[w, i] = rhs[i]
        M = mat()
        for e in range(wp.static(len(top.m_dense))):
            M[wp.static(top.m_dense[e][0]), wp.static(top.m_dense[e][1])] = M_in[
                w, wp.static(top.m_dense[e][2])]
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
        self.topology = Topology.of(model)

    def __call__(self, m: Any, d: Any) -> None:
        flags = int(m.opt.disableflags)
        DB = mjw.DisableBit
        kernel = _kernel(self.topology, not flags & int(DB.GRAVITY),
                         not flags & int(DB.SPRING), not flags & int(DB.DAMPER),
                         not flags & int(DB.CLAMPCTRL))
        wp.launch(kernel, dim=d.nworld, block_dim=BLOCK_DIM,
                  inputs=[m.opt.gravity, m.body_mass, m.body_gravcomp, m.jnt_stiffness,
                          m.jnt_stiffnesspoly, m.qpos_spring, m.dof_damping,
                          m.dof_dampingpoly, m.actuator_gainprm, m.actuator_biasprm,
                          m.actuator_gear, m.actuator_ctrlrange, m.actuator_forcerange,
                          d.qpos, d.qvel, d.ctrl, d.qfrc_applied, d.cdof, d.cinert, d.xipos,
                          d.subtree_com, d.M],
                  outputs=[d.actuator_length, d.actuator_velocity, d.cvel, d.cdof_dot,
                           d.cacc, d.cfrc_int, d.qfrc_spring, d.qfrc_damper,
                           d.qfrc_gravcomp, d.qfrc_passive,
                           d.qfrc_bias, d.actuator_force, d.qfrc_actuator, d.qfrc_smooth,
                           d.qacc_smooth])
