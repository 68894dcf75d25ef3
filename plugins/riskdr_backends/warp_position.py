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
from riskdr_backends.warp_topology import Topology

BLOCK_DIM = warp_solver.BLOCK_DIM
_vec10 = _types.vec10
_FREE, _BALL, _SLIDE = (int(mjw.JointType.FREE), int(mjw.JointType.BALL),
                        int(mjw.JointType.SLIDE))
_MINVAL = warp_algebra.MINVAL


#: the ``mujoco_warp`` kernel (``(python module, kernel key)``) whose work
#: :class:`Position` with ``resets`` does
RESET_KERNELS: frozenset[tuple[str, str]] = frozenset({
    ("mujoco_warp._src.constraint", "_zero_constraint_counts"),
})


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
def _kernel(top: Topology, resets: bool = False) -> Any:
    """The stage's kernel for the model's topology ``top``: every loop over bodies, joints,
    geoms and dofs unrolled with constant indices, and the bodies' poses, com, ``crb`` and
    the dofs' ``cdof`` kept in registers between the passes (written once). With
    ``resets`` it also zeroes the step's contact and constraint counts (:class:`Position`'s
    ``resets``)."""
    RESETS = resets
    NBODY, NJNT, NGEOM, NV = top.nbody, top.njnt, top.ngeom, top.nv
    LAST, BACK = NBODY - 1, -1  # the bodies leaf to root: range(LAST, 0, BACK)
    FREE, BALL, SLIDE, MINVAL = _FREE, _BALL, _SLIDE, _MINVAL
    sv = wp.spatial_vector
    # locals with a row per body / joint / dof (rows indexed by constants: registers)
    rows3 = wp.types.matrix(shape=(NBODY, 3), dtype=float)
    rows4 = wp.types.matrix(shape=(NBODY, 4), dtype=float)
    rows10 = wp.types.matrix(shape=(NBODY, 10), dtype=float)
    joints3 = wp.types.matrix(shape=(max(NJNT, 1), 3), dtype=float)
    dofs6 = wp.types.matrix(shape=(max(NV, 1), 6), dtype=float)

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

    @wp.func
    def as_quat(v: wp.vec4) -> wp.quat:
        return wp.quat(v[0], v[1], v[2], v[3])

    pair, inertia_times = warp_algebra.pair, warp_algebra.inertia_times

    @wp.kernel(module="unique", enable_backward=False, name="riskdr_fused_position")
    def kernel(
        qpos0: wp.array2d(dtype=float),
        body_pos: wp.array2d(dtype=wp.vec3),
        body_quat: wp.array2d(dtype=wp.quat),
        body_ipos: wp.array2d(dtype=wp.vec3),
        body_iquat: wp.array2d(dtype=wp.quat),
        body_mass: wp.array2d(dtype=float),
        body_subtreemass: wp.array2d(dtype=float),
        body_inertia: wp.array2d(dtype=wp.vec3),
        jnt_pos: wp.array2d(dtype=wp.vec3),
        jnt_axis: wp.array2d(dtype=wp.vec3),
        dof_armature: wp.array2d(dtype=float),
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
        ne_out: wp.array(dtype=int),
        nf_out: wp.array(dtype=int),
        nl_out: wp.array(dtype=int),
        nefc_out: wp.array(dtype=int),
        jtdaj_nblock_out: wp.array(dtype=int),
        nacon_out: wp.array(dtype=int),
        ncollision_out: wp.array(dtype=int),
    ):
        w = wp.tid()
        if wp.static(RESETS):  # the counts collision and make_constraint start from
            ne_out[w] = 0
            nf_out[w] = 0
            nl_out[w] = 0
            nefc_out[w] = 0
            jtdaj_nblock_out[w] = 0
            if w == 0:
                nacon_out[0] = 0
                ncollision_out[0] = 0
        xpos = rows3()
        xquat = rows4()
        xipos = rows3()
        com = rows3()
        crb = rows10()
        anchor = joints3()
        axis_w = joints3()
        cdof = dofs6()
        # the world body's pose, as make_data set it (no step writes it)
        xpos[0] = xpos_out[w, 0]
        q0 = xquat_out[w, 0]
        xquat[0] = wp.vec4(q0[0], q0[1], q0[2], q0[3])
        # ---- body poses down the tree, joint anchors and axes
        for b in range(1, NBODY):
            j0 = wp.static(top.body_jntadr[b])
            if wp.static(top.body_jntnum[b] == 1 and top.jnt_type[top.body_jntadr[b]] == FREE):
                qa = wp.static(top.jnt_qposadr[top.body_jntadr[b]])
                pos = wp.vec3(qpos_in[w, qa], qpos_in[w, qa + 1], qpos_in[w, qa + 2])
                quat = unit(wp.quat(qpos_in[w, qa + 3], qpos_in[w, qa + 4],
                                    qpos_in[w, qa + 5], qpos_in[w, qa + 6]))
                anchor[j0] = pos
                axis_w[j0] = jnt_axis[w % jnt_axis.shape[0], j0]
            else:
                p = wp.static(top.body_parentid[b])
                pquat = as_quat(xquat[p])
                pos = rotate(body_pos[w % body_pos.shape[0], b], pquat) + xpos[p]
                quat = qmul(pquat, body_quat[w % body_quat.shape[0], b])
                for j in range(wp.static(top.body_jntadr[b]),
                               wp.static(top.body_jntadr[b] + top.body_jntnum[b])):
                    qa = wp.static(top.jnt_qposadr[j])
                    jpos = jnt_pos[w % jnt_pos.shape[0], j]
                    axis = jnt_axis[w % jnt_axis.shape[0], j]
                    janchor = rotate(jpos, quat) + pos
                    waxis = rotate(axis, quat)
                    if wp.static(top.jnt_type[j] == BALL):
                        quat = qmul(quat, unit(wp.quat(qpos_in[w, qa], qpos_in[w, qa + 1],
                                                       qpos_in[w, qa + 2], qpos_in[w, qa + 3])))
                        pos = janchor - rotate(jpos, quat)
                    elif wp.static(top.jnt_type[j] == SLIDE):
                        pos = pos + waxis * (qpos_in[w, qa] - qpos0[w % qpos0.shape[0], qa])
                    else:  # hinge
                        angle = qpos_in[w, qa] - qpos0[w % qpos0.shape[0], qa]
                        s = wp.sin(angle * 0.5)
                        saxis = axis * s
                        quat = qmul(quat, wp.quat(wp.cos(angle * 0.5), saxis[0], saxis[1],
                                                  saxis[2]))
                        pos = janchor - rotate(jpos, quat)
                    anchor[j] = janchor
                    axis_w[j] = waxis
                quat = unit(quat)
            xpos[b] = pos
            xquat[b] = wp.vec4(quat[0], quat[1], quat[2], quat[3])
            xpos_out[w, b] = pos
            xquat_out[w, b] = quat
        for j in range(NJNT):
            xanchor_out[w, j] = anchor[j]
            xaxis_out[w, j] = axis_w[j]

        # ---- frames, inertial frames; subtree mass moments summed up the tree
        for b in range(NBODY):
            quat = as_quat(xquat[b])
            xmat_out[w, b] = rotation(quat)
            xi = xpos[b] + rotate(body_ipos[w % body_ipos.shape[0], b], quat)
            xipos[b] = xi
            xipos_out[w, b] = xi
            ximat_out[w, b] = rotation(qmul(quat, body_iquat[w % body_iquat.shape[0], b]))
            com[b] = xi * body_mass[w % body_mass.shape[0], b]
        for b in range(LAST, 0, BACK):
            p = wp.static(top.body_parentid[b])
            com[p] = com[p] + com[b]
        for b in range(NBODY):
            mass = body_subtreemass[w % body_subtreemass.shape[0], b]
            if mass < MINVAL:
                com[b] = xipos[b]
            else:
                com[b] = com[b] / mass
            subtree_com_out[w, b] = com[b]

        # ---- geoms on moving bodies
        for g in range(NGEOM):
            if wp.static(top.body_weldid[top.geom_bodyid[g]] != 0):
                gb = wp.static(top.geom_bodyid[g])
                quat = as_quat(xquat[gb])
                geom_xpos_out[w, g] = xpos[gb] + rotate(geom_pos[w % geom_pos.shape[0], g], quat)
                geom_xmat_out[w, g] = rotation(qmul(quat, geom_quat[w % geom_quat.shape[0], g]))

        # ---- com-based inertias, and their sums over subtrees (not into the world)
        for b in range(NBODY):
            R = rotation(qmul(as_quat(xquat[b]), body_iquat[w % body_iquat.shape[0], b]))
            d = body_inertia[w % body_inertia.shape[0], b]
            mass = body_mass[w % body_mass.shape[0], b]
            x = xipos[b] - com[wp.static(top.body_rootid[b])]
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
            crb[b] = c
        for b in range(LAST, 0, BACK):
            if wp.static(top.body_parentid[b] > 0):
                p = wp.static(top.body_parentid[b])
                crb[p] = crb[p] + crb[b]
        for b in range(NBODY):
            crb_out[w, b] = crb[b]

        # ---- motion axes of the dofs
        for j in range(NJNT):
            b = wp.static(top.jnt_bodyid[j])
            k = wp.static(top.jnt_dofadr[j])
            offset = com[wp.static(top.body_rootid[top.jnt_bodyid[j]])] - anchor[j]
            waxis = axis_w[j]
            if wp.static(top.jnt_type[j] == FREE or top.jnt_type[j] == BALL):
                R = rotation(as_quat(xquat[b]))
                r0 = k
                if wp.static(top.jnt_type[j] == FREE):
                    cdof[k] = sv(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
                    cdof[k + 1] = sv(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
                    cdof[k + 2] = sv(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
                    r0 = k + 3
                for ax in range(3):
                    col = wp.vec3(R[0, ax], R[1, ax], R[2, ax])
                    cdof[r0 + ax] = pair(col, wp.cross(col, offset))
            elif wp.static(top.jnt_type[j] == SLIDE):
                cdof[k] = pair(wp.vec3(0.0), waxis)
            else:
                cdof[k] = pair(waxis, wp.cross(waxis, offset))
        for i in range(NV):
            cdof_out[w, i] = sv(cdof[i, 0], cdof[i, 1], cdof[i, 2], cdof[i, 3], cdof[i, 4],
                                cdof[i, 5])

        # ---- M: cdof_i · crb cdof_j along each dof's ancestors, plus armature
        for i in range(NV):
            cd = sv(cdof[i, 0], cdof[i, 1], cdof[i, 2], cdof[i, 3], cdof[i, 4], cdof[i, 5])
            buf = inertia_times(crb[wp.static(top.dof_bodyid[i])], cd)
            M_out[w, wp.static(top.m_rows[i][0])] = (
                dof_armature[w % dof_armature.shape[0], i] + wp.dot(cd, buf))
            for a in range(wp.static(len(top.m_rows[i][1]))):
                jj = wp.static(top.m_rows[i][1][a][0])
                M_out[w, wp.static(top.m_rows[i][1][a][1])] = wp.dot(
                    sv(cdof[jj, 0], cdof[jj, 1], cdof[jj, 2], cdof[jj, 3], cdof[jj, 4],
                       cdof[jj, 5]), buf)

    return kernel


class Position:
    """The fused position stage of one ``mujoco_warp`` model: ``stage(m, d)`` is a drop-in
    for ``mujoco_warp``'s ``fwd_kinematics(m, d)`` after which ``smooth.crb`` and
    ``smooth.tendon_armature`` have nothing left to do (the engine skips them), when
    :func:`unsupported` is None.

    With ``resets`` the same launch also zeroes what the step's collision and
    ``make_constraint`` start by zeroing: the contact and broadphase pair counts
    (``d.nacon``, ``d.ncollision``: two memsets) and each world's constraint counts
    (``ne``, ``nf``, ``nl``, ``nefc``, ``efc.jtdaj_nblock``: ``_zero_constraint_counts``),
    which nothing reads between the position stage and them. The engine then skips those
    three nodes per step (:data:`RESET_KERNELS`; dense Jacobians only: the sparse ones'
    ``efc_nnz`` count is not zeroed here)."""

    def __init__(self, model: Any, device: Any, resets: bool = False):
        self.top = Topology.of(model)
        self.resets = bool(resets)

    def __call__(self, m: Any, d: Any) -> None:
        wp.launch(_kernel(self.top, self.resets), dim=d.nworld, block_dim=BLOCK_DIM,
                  inputs=[m.qpos0, m.body_pos, m.body_quat, m.body_ipos, m.body_iquat,
                          m.body_mass, m.body_subtreemass, m.body_inertia, m.jnt_pos,
                          m.jnt_axis, m.dof_armature, m.geom_pos, m.geom_quat, d.qpos],
                  outputs=[d.xpos, d.xquat, d.xmat, d.xipos, d.ximat, d.xanchor, d.xaxis,
                           d.geom_xpos, d.geom_xmat, d.subtree_com, d.cinert, d.cdof, d.crb,
                           d.M, d.ne, d.nf, d.nl, d.nefc, d.efc.jtdaj_nblock, d.nacon,
                           d.ncollision])
