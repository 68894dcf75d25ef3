"""A fused position stage for MuJoCo Warp: kinematics, com, cinert, cdof, crb and ``M``.

MuJoCo Warp's position stage launches a kernel per quantity — body poses down the kinematic
tree, body and inertial frames, geom poses, subtree centres of mass (two kernels), the
com-based inertias ``cinert``, the motion axes ``cdof``, the composite inertias ``crb``, a
memset and the sparse inertia ``M`` — ~11 graph nodes per step before collision.
:class:`Position` computes all of them with one thread per world, walking the body tree:

* body poses: a free joint's body takes its pose from ``qpos``; any other body its
  parent's pose composed with its own offset, then each joint in turn (a hinge rotates
  about its world axis through its anchor by ``q - qpos0``, a slide translates along it, a
  ball rotates by its quaternion), with the joints' world anchors and axes;
* ``xmat``, the inertial frames ``xipos``/``ximat``, and the poses of geoms on moving
  bodies (world-welded geoms keep the poses ``make_data`` gave them, as in MuJoCo Warp);
* subtree centres of mass (mass-weighted sums up the tree over ``body_subtreemass``),
  ``cinert`` (rotational inertia about the root's subtree com, ``m·offset``, ``m``), ``cdof``
  (``(axis, axis × (com - anchor))`` per dof), ``crb`` (``cinert`` summed up the tree) and
  ``M`` (``cdof_i · crb cdof_j`` along each dof's ancestors, plus armature) in MuJoCo
  Warp's sparse layout.

The same quantities to float32 rounding (rotations through matrices, sums in another
order); ``tests/test_warp_fused.py`` compares them on every task. :func:`unsupported` names
why a model cannot use it (mocap bodies, sites, cameras, lights, flex, tendons, actuator
armature, and the velocity stage's conditions); the engine then keeps MuJoCo Warp's kernels.
"""

# no `from __future__ import annotations`: Warp resolves the @wp.func annotations (closure
# types) at definition
import functools
from typing import Any

import mujoco_warp as mjw
import warp as wp
from mujoco_warp._src import types as _types

from riskdr_backends import warp_algebra, warp_solver, warp_velocity

BLOCK_DIM = warp_solver.BLOCK_DIM
_vec10 = _types.vec10
_FREE, _BALL, _SLIDE = (int(mjw.JointType.FREE), int(mjw.JointType.BALL),
                        int(mjw.JointType.SLIDE))
_MINVAL = warp_algebra.MINVAL


def unsupported(model: Any, fields: tuple[str, ...] = ()) -> str | None:
    """Why ``model`` (a ``mujoco_warp`` Model, ``MjModel`` fields ``fields`` randomized)
    cannot use :class:`Position`, or None if it can."""
    reason = warp_velocity.unsupported(model, fields)
    if reason is not None:
        return reason
    for name in ("nmocap", "nsite", "ncam", "nlight", "nflex", "ntendon"):
        if int(getattr(model, name, 0)):
            return f"{name} = {int(getattr(model, name))} (the fused position stage needs 0)"
    if "actuator_armature" in fields or warp_velocity.warp_tail._nonzero(
            model, "actuator_armature"):
        return "actuator armature is not supported"
    return None


@functools.cache
def _kernel(nv: int, njnt: int, nbody: int, ngeom: int) -> Any:
    """The stage's kernel for the model's sizes."""
    NV, NJNT, NBODY, NGEOM = nv, njnt, nbody, ngeom
    FREE, BALL, SLIDE, MINVAL = _FREE, _BALL, _SLIDE, _MINVAL
    sv = wp.spatial_vector

    @wp.func
    def qmul(a: wp.quat, b: wp.quat) -> wp.quat:
        """Hamilton product of quaternions stored (w, x, y, z)."""
        return wp.quat(a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                       a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                       a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                       a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0])

    @wp.func
    def unit(q: wp.quat) -> wp.quat:
        return wp.normalize(q)

    @wp.func
    def rotation(q: wp.quat) -> wp.mat33:
        """The rotation matrix of the quaternion ``q`` (w, x, y, z; the homogeneous form,
        as MuJoCo's, so that nearly unit quaternions round the same way)."""
        ww = q[0] * q[0]
        xx = q[1] * q[1]
        yy = q[2] * q[2]
        zz = q[3] * q[3]
        return wp.mat33(ww + xx - yy - zz, 2.0 * (q[1] * q[2] - q[0] * q[3]),
                        2.0 * (q[1] * q[3] + q[0] * q[2]),
                        2.0 * (q[1] * q[2] + q[0] * q[3]), ww - xx + yy - zz,
                        2.0 * (q[2] * q[3] - q[0] * q[1]),
                        2.0 * (q[1] * q[3] - q[0] * q[2]), 2.0 * (q[2] * q[3] + q[0] * q[1]),
                        ww - xx - yy + zz)

    @wp.func
    def rotate(v: wp.vec3, q: wp.quat) -> wp.vec3:
        """``v`` rotated by the quaternion ``q``: ``2 (u·v) u + (s² - u·u) v + 2 s u × v``
        with ``q = (s, u)`` (MuJoCo's form, for the same rounding)."""
        s = q[0]
        u = wp.vec3(q[1], q[2], q[3])
        r = 2.0 * (wp.dot(u, v) * u) + (s * s - wp.dot(u, u)) * v
        return r + 2.0 * s * wp.cross(u, v)

    pair, inertia_times = warp_algebra.pair, warp_algebra.inertia_times

    @wp.kernel(module="unique", enable_backward=False)
    def kernel(
        m_adr: wp.array2d(dtype=int),
        qpos0: wp.array2d(dtype=float),
        body_parentid: wp.array(dtype=int),
        body_rootid: wp.array(dtype=int),
        body_weldid: wp.array(dtype=int),
        body_jntadr: wp.array(dtype=int),
        body_jntnum: wp.array(dtype=int),
        body_pos: wp.array2d(dtype=wp.vec3),
        body_quat: wp.array2d(dtype=wp.quat),
        body_ipos: wp.array2d(dtype=wp.vec3),
        body_iquat: wp.array2d(dtype=wp.quat),
        body_mass: wp.array2d(dtype=float),
        body_subtreemass: wp.array2d(dtype=float),
        body_inertia: wp.array2d(dtype=wp.vec3),
        jnt_type: wp.array(dtype=int),
        jnt_qposadr: wp.array(dtype=int),
        jnt_dofadr: wp.array(dtype=int),
        jnt_bodyid: wp.array(dtype=int),
        jnt_pos: wp.array2d(dtype=wp.vec3),
        jnt_axis: wp.array2d(dtype=wp.vec3),
        dof_bodyid: wp.array(dtype=int),
        dof_parentid: wp.array(dtype=int),
        dof_armature: wp.array2d(dtype=float),
        geom_bodyid: wp.array(dtype=int),
        geom_pos: wp.array2d(dtype=wp.vec3),
        geom_quat: wp.array2d(dtype=wp.quat),
        qpos_in: wp.array2d(dtype=float),
        xpos_out: wp.array2d(dtype=wp.vec3),
        xquat_out: wp.array2d(dtype=wp.quat),
        xmat_out: wp.array2d(dtype=wp.mat33),
        xipos_out: wp.array2d(dtype=wp.vec3),
        ximat_out: wp.array2d(dtype=wp.mat33),
        xanchor_out: wp.array2d(dtype=wp.vec3),
        xaxis_out: wp.array2d(dtype=wp.vec3),
        geom_xpos_out: wp.array2d(dtype=wp.vec3),
        geom_xmat_out: wp.array2d(dtype=wp.mat33),
        subtree_com_out: wp.array2d(dtype=wp.vec3),
        cinert_out: wp.array2d(dtype=_vec10),
        cdof_out: wp.array2d(dtype=wp.spatial_vector),
        crb_out: wp.array2d(dtype=_vec10),
        M_out: wp.array2d(dtype=float),
    ):
        w = wp.tid()
        # ---- body poses down the tree, joint anchors and axes
        for b in range(1, NBODY):
            j0 = body_jntadr[b]
            nj = body_jntnum[b]
            if nj == 1 and jnt_type[j0] == FREE:
                qa = jnt_qposadr[j0]
                pos = wp.vec3(qpos_in[w, qa], qpos_in[w, qa + 1], qpos_in[w, qa + 2])
                quat = unit(wp.quat(qpos_in[w, qa + 3], qpos_in[w, qa + 4],
                                    qpos_in[w, qa + 5], qpos_in[w, qa + 6]))
                xanchor_out[w, j0] = pos
                xaxis_out[w, j0] = jnt_axis[w % jnt_axis.shape[0], j0]
            else:
                p = body_parentid[b]
                pquat = xquat_out[w, p]
                pos = rotate(body_pos[w % body_pos.shape[0], b], pquat) + xpos_out[w, p]
                quat = qmul(pquat, body_quat[w % body_quat.shape[0], b])
                for j in range(j0, j0 + nj):
                    t = jnt_type[j]
                    qa = jnt_qposadr[j]
                    jpos = jnt_pos[w % jnt_pos.shape[0], j]
                    axis = jnt_axis[w % jnt_axis.shape[0], j]
                    anchor = rotate(jpos, quat) + pos
                    waxis = rotate(axis, quat)
                    if t == BALL:
                        quat = qmul(quat, unit(wp.quat(qpos_in[w, qa], qpos_in[w, qa + 1],
                                                       qpos_in[w, qa + 2], qpos_in[w, qa + 3])))
                        pos = anchor - rotate(jpos, quat)
                    elif t == SLIDE:
                        pos = pos + waxis * (qpos_in[w, qa] - qpos0[w % qpos0.shape[0], qa])
                    else:  # hinge
                        angle = qpos_in[w, qa] - qpos0[w % qpos0.shape[0], qa]
                        s = wp.sin(angle * 0.5)
                        saxis = axis * s
                        quat = qmul(quat, wp.quat(wp.cos(angle * 0.5), saxis[0], saxis[1],
                                                  saxis[2]))
                        pos = anchor - rotate(jpos, quat)
                    xanchor_out[w, j] = anchor
                    xaxis_out[w, j] = waxis
                quat = unit(quat)
            xpos_out[w, b] = pos
            xquat_out[w, b] = quat

        # ---- frames, inertial frames; subtree mass moments summed up the tree
        for b in range(NBODY):
            quat = xquat_out[w, b]
            R = rotation(quat)
            xmat_out[w, b] = R
            xi = xpos_out[w, b] + rotate(body_ipos[w % body_ipos.shape[0], b], quat)
            xipos_out[w, b] = xi
            ximat_out[w, b] = rotation(qmul(quat, body_iquat[w % body_iquat.shape[0], b]))
            subtree_com_out[w, b] = xi * body_mass[w % body_mass.shape[0], b]
        for bb in range(NBODY - 1):
            b = NBODY - 1 - bb
            p = body_parentid[b]
            subtree_com_out[w, p] = subtree_com_out[w, p] + subtree_com_out[w, b]
        for b in range(NBODY):
            mass = body_subtreemass[w % body_subtreemass.shape[0], b]
            if mass < MINVAL:
                subtree_com_out[w, b] = xipos_out[w, b]
            else:
                subtree_com_out[w, b] = subtree_com_out[w, b] / mass

        # ---- geoms on moving bodies
        for g in range(NGEOM):
            b = geom_bodyid[g]
            if body_weldid[b] != 0:
                quat = xquat_out[w, b]
                geom_xpos_out[w, g] = xpos_out[w, b] + rotate(
                    geom_pos[w % geom_pos.shape[0], g], quat)
                geom_xmat_out[w, g] = rotation(qmul(quat, geom_quat[w % geom_quat.shape[0], g]))

        # ---- com-based inertias, and their sums over subtrees (not into the world)
        for b in range(NBODY):
            R = ximat_out[w, b]
            d = body_inertia[w % body_inertia.shape[0], b]
            mass = body_mass[w % body_mass.shape[0], b]
            x = xipos_out[w, b] - subtree_com_out[w, body_rootid[b]]
            Ir = R @ wp.diag(d) @ wp.transpose(R)
            c = _vec10()
            c[0] = Ir[0, 0] + mass * (x[1] * x[1] + x[2] * x[2])
            c[1] = Ir[1, 1] + mass * (x[0] * x[0] + x[2] * x[2])
            c[2] = Ir[2, 2] + mass * (x[0] * x[0] + x[1] * x[1])
            c[3] = Ir[0, 1] - mass * x[0] * x[1]
            c[4] = Ir[0, 2] - mass * x[0] * x[2]
            c[5] = Ir[1, 2] - mass * x[1] * x[2]
            c[6] = mass * x[0]
            c[7] = mass * x[1]
            c[8] = mass * x[2]
            c[9] = mass
            cinert_out[w, b] = c
            crb_out[w, b] = c
        for bb in range(NBODY - 1):
            b = NBODY - 1 - bb
            p = body_parentid[b]
            if p > 0:
                crb_out[w, p] = crb_out[w, p] + crb_out[w, b]

        # ---- motion axes of the dofs
        for j in range(NJNT):
            t = jnt_type[j]
            b = jnt_bodyid[j]
            k = jnt_dofadr[j]
            offset = subtree_com_out[w, body_rootid[b]] - xanchor_out[w, j]
            waxis = xaxis_out[w, j]
            if t == FREE or t == BALL:  # noqa: SIM109 (a Warp kernel: no `in`)
                R = xmat_out[w, b]
                r0 = k
                if t == FREE:
                    cdof_out[w, k] = sv(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
                    cdof_out[w, k + 1] = sv(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
                    cdof_out[w, k + 2] = sv(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
                    r0 = k + 3
                for ax in range(3):
                    col = wp.vec3(R[0, ax], R[1, ax], R[2, ax])
                    cdof_out[w, r0 + ax] = pair(col, wp.cross(col, offset))
            elif t == SLIDE:
                cdof_out[w, k] = pair(wp.vec3(0.0), waxis)
            else:
                cdof_out[w, k] = pair(waxis, wp.cross(waxis, offset))

        # ---- M: cdof_i · crb cdof_j along each dof's ancestors, plus armature
        for i in range(NV):
            cd = cdof_out[w, i]
            buf = inertia_times(crb_out[w, dof_bodyid[i]], cd)
            M_out[w, m_adr[i, i]] = dof_armature[w % dof_armature.shape[0], i] + wp.dot(cd, buf)
            j = dof_parentid[i]
            while j >= 0:
                adr = m_adr[i, j]
                if adr < 0:
                    break
                M_out[w, adr] = wp.dot(cdof_out[w, j], buf)
                j = dof_parentid[j]

    return kernel


class Position:
    """The fused position stage of one ``mujoco_warp`` model: ``stage(m, d)`` is a drop-in
    for ``mujoco_warp``'s ``fwd_kinematics(m, d)`` after which ``smooth.crb`` and
    ``smooth.tendon_armature`` have nothing left to do (the engine skips them), when
    :func:`unsupported` is None."""

    def __init__(self, model: Any, device: Any):
        self.m_adr = wp.array(warp_solver.dense_m_address(model), dtype=int, device=device)

    def __call__(self, m: Any, d: Any) -> None:
        kernel = _kernel(m.nv, m.njnt, m.nbody, m.ngeom)
        wp.launch(kernel, dim=d.nworld, block_dim=BLOCK_DIM,
                  inputs=[self.m_adr, m.qpos0, m.body_parentid, m.body_rootid,
                          m.body_weldid, m.body_jntadr, m.body_jntnum, m.body_pos,
                          m.body_quat, m.body_ipos, m.body_iquat, m.body_mass,
                          m.body_subtreemass, m.body_inertia, m.jnt_type, m.jnt_qposadr,
                          m.jnt_dofadr, m.jnt_bodyid, m.jnt_pos, m.jnt_axis, m.dof_bodyid,
                          m.dof_parentid, m.dof_armature, m.geom_bodyid, m.geom_pos,
                          m.geom_quat, d.qpos],
                  outputs=[d.xpos, d.xquat, d.xmat, d.xipos, d.ximat, d.xanchor, d.xaxis,
                           d.geom_xpos, d.geom_xmat, d.subtree_com, d.cinert, d.cdof, d.crb,
                           d.M])
