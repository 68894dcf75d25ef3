"""Fused contact rows for MuJoCo Warp: one kernel launch per step for every contact's rows.

MuJoCo Warp turns the step's contacts into constraint rows with three launches: one thread
per contact reserves its rows (``_efc_contact_init``); a tiled kernel over ``(world, dof
block)`` walks every contact row of the world in turn and writes its dense Jacobian row
and ``J·qvel`` (``_efc_contact_jac_dense``); one thread per ``(contact, row)`` writes the
row's position, margin, regularization ``D``, velocity and reference acceleration
(``_efc_contact_update``). For a model with a few dofs the tiled kernel is the largest
single kernel of the paper grid's step (31 % of a Push-T step at 122,880 worlds,
docs/results-2026-12.md): each world's rows are walked in sequence by a tile that is
mostly padding at ``nv = 5``.

:func:`rows` does all three with one thread per contact: it reserves the contact's rows
the same way (one atomic add on the world's row count, after the equality, friction and
limit rows; on the CPU the contacts run in order, so the rows land where MuJoCo Warp puts
them, on a GPU the order of contacts within a world depends on the atomics in both),
writes each row's Jacobian over the ``nv`` dofs (zero in the padding up to
``nv_pad``) with MuJoCo Warp's own ``_compute_jacp`` / ``_compute_jacr``, and the row's
data with MuJoCo Warp's own ``_efc_row``. Jacobians are the same arithmetic; ``J·qvel``
is summed in dof order (MuJoCo Warp reduces a tile), so rows equal MuJoCo Warp's to
float32 rounding (bit-identical on the CPU). ``tests/test_warp_fused.py`` compares them
on every task and at every pyramidal contact dimension, with overflowing row buffers.
MuJoCo Warp's memset of ``efc.Jqvel`` (the tiled kernel's atomic sums) is skipped with the
three kernels.

:func:`unsupported` names why a model cannot use it (elliptic cones, sparse Jacobians,
flex, adhesion, surface velocity, the discrete integrator, deterministic constraint
order); the engine then keeps MuJoCo Warp's three kernels.
"""

# no `from __future__ import annotations`: Warp resolves the kernel annotations at
# definition
import functools
from typing import Any

import mujoco_warp as mjw
import warp as wp
from mujoco_warp._src import types as _types
from mujoco_warp._src.constraint import _efc_row
from mujoco_warp._src.support import _compute_jacp, _compute_jacr

from riskdr_backends import warp_algebra

_vec5 = _types.vec5
_CONSTRAINT = int(_types.ContactType.CONSTRAINT)
_FRICTIONLESS = int(_types.ConstraintType.CONTACT_FRICTIONLESS)
_PYRAMIDAL = int(_types.ConstraintType.CONTACT_PYRAMIDAL)

#: the ``mujoco_warp`` kernels (``(python module, kernel key)``) this replaces; they are
#: launched only by ``constraint.make_constraint``
REPLACED: frozenset[tuple[str, str]] = frozenset({
    ("mujoco_warp._src.constraint", "_efc_contact_init__locals__kernel"),
    ("mujoco_warp._src.constraint", "_efc_contact_jac_dense__locals__kernel"),
    ("mujoco_warp._src.constraint", "_efc_contact_update__locals__kernel"),
})


def unsupported(model: Any) -> str | None:
    """Why ``model`` (a ``mujoco_warp`` Model) cannot use :func:`rows`, or None if it can."""
    opt = model.opt
    if int(opt.cone) != int(mjw.ConeType.PYRAMIDAL):
        return "elliptic friction cones are not supported"
    if model.is_sparse:
        return "sparse constraint Jacobians are not supported"
    if int(opt.integrator) == int(mjw.IntegratorType.DISCRETE):
        return "the discrete integrator is not supported"
    if int(model.nflex) > 0:
        return "flex contacts are not supported"
    if bool(getattr(model, "flg_adhesion", True)):
        return "adhesion actuators are not supported"
    if bool(getattr(model, "flg_surfacevel", True)):
        return "surface velocities are not supported"
    det = _types.DeterminismType
    if int(opt.deterministic) & (int(det.CONSTRAINT) | int(det.ATOMICS)):
        return "deterministic constraint order or atomics are not supported"
    return None


#: rows of one contact at most (pyramidal, condim 6)
MAX_ROWS = 10


def max_rows(model: Any) -> int:
    """The most constraint rows one contact of ``model`` (a ``mujoco_warp`` Model, pyramidal
    cones) can make: ``2 (condim - 1)``, or 1 for frictionless (condim 1) contacts, at the
    largest condim of its geoms and explicit pairs."""
    dims = [int(a.numpy().max()) for a in (model.geom_condim, getattr(model, "pair_dim", None))
            if a is not None and a.shape[0]]
    condim = max(dims, default=1)
    return 1 if condim <= 1 else min(2 * (condim - 1), MAX_ROWS)


@functools.cache
def _kernel(nv: int, nv_pad: int, lanes: int = 1) -> Any:
    """The contact-rows kernel for ``nv`` dofs, Jacobian rows ``nv_pad`` long, launched
    over ``(contact, lane)`` with ``lanes`` threads per contact: lane ``l`` writes the
    contact's rows ``l, l + lanes, ...`` (one lane: all of them, in order)."""
    LANES = lanes
    RPL = (MAX_ROWS + LANES - 1) // LANES  # rows per lane
    total_int = warp_algebra.block_sum(int, LANES)

    @wp.kernel(module="unique", enable_backward=False, name="riskdr_fused_contact")
    def kernel(
        # Model:
        opt_timestep: wp.array(dtype=float),
        opt_disableflags: int,
        opt_impratio_invsqrt: wp.array(dtype=float),
        body_rootid: wp.array(dtype=int),
        body_invweight0: wp.array2d(dtype=wp.vec2),
        body_isdofancestor: wp.array2d(dtype=int),
        geom_bodyid: wp.array(dtype=int),
        # Data in:
        njmax_in: int,
        nacon_in: wp.array(dtype=int),
        qvel_in: wp.array2d(dtype=float),
        subtree_com_in: wp.array2d(dtype=wp.vec3),
        cdof_in: wp.array2d(dtype=wp.spatial_vector),
        dist_in: wp.array(dtype=float),
        condim_in: wp.array(dtype=int),
        includemargin_in: wp.array(dtype=float),
        worldid_in: wp.array(dtype=int),
        geom_in: wp.array(dtype=wp.vec2i),
        pos_in: wp.array(dtype=wp.vec3),
        frame_in: wp.array2d(dtype=wp.vec3),
        friction_in: wp.array(dtype=_vec5),
        solref_in: wp.array(dtype=wp.vec2),
        solimp_in: wp.array(dtype=_vec5),
        type_in: wp.array(dtype=int),
        # Data out:
        nefc_out: wp.array(dtype=int),
        contact_efc_address_out: wp.array2d(dtype=int),
        efc_J_out: wp.array3d(dtype=float),
        efc_Jqvel_out: wp.array2d(dtype=float),
        efc_type_out: wp.array2d(dtype=int),
        efc_id_out: wp.array2d(dtype=int),
        efc_pos_out: wp.array2d(dtype=float),
        efc_margin_out: wp.array2d(dtype=float),
        efc_D_out: wp.array2d(dtype=float),
        efc_vel_out: wp.array2d(dtype=float),
        efc_aref_out: wp.array2d(dtype=float),
        efc_frictionloss_out: wp.array2d(dtype=float),
    ):
        conid, lane = wp.tid()
        if conid >= nacon_in[0]:
            return
        if not (type_in[conid] & _CONSTRAINT):
            return
        condim = condim_in[conid]
        includemargin = includemargin_in[conid]
        pos = dist_in[conid] - includemargin
        if not (pos < 0.0):
            return
        ndim = int(1)
        efc_type = int(_FRICTIONLESS)
        if condim > 1:
            ndim = 2 * (condim - 1)
            efc_type = _PYRAMIDAL
        worldid = worldid_in[conid]
        reserved = int(0)
        if lane == 0:  # one reservation per contact; every lane learns its first row
            reserved = wp.atomic_add(nefc_out, worldid, ndim)
        base = total_int(reserved)

        geom = geom_in[conid]
        body1 = geom_bodyid[geom[0]]
        body2 = geom_bodyid[geom[1]]
        con_pos = pos_in[conid]
        offset1 = con_pos - subtree_com_in[worldid, body_rootid[body1]]
        offset2 = con_pos - subtree_com_in[worldid, body_rootid[body2]]
        frame0 = frame_in[conid, 0]
        frame1 = frame_in[conid, 1]
        frame2 = frame_in[conid, 2]
        friction = friction_in[conid]

        # _efc_contact_update's regularization of the contact (pyramidal cones)
        timestep = opt_timestep[worldid % opt_timestep.shape[0]]
        impratio_invsqrt = opt_impratio_invsqrt[worldid % opt_impratio_invsqrt.shape[0]]
        wid = worldid % body_invweight0.shape[0]
        invweight = body_invweight0[wid, body1][0] + body_invweight0[wid, body2][0]
        if condim > 1:
            fri0 = friction[0]
            invweight = invweight + fri0 * fri0 * invweight
            invweight = invweight * 2.0 * fri0 * fri0 * impratio_invsqrt * impratio_invsqrt
        solref = solref_in[conid]
        solimp = solimp_in[conid]

        for k in range(RPL):
            dim = k * LANES + lane
            if dim >= ndim:
                continue
            efcid = base + dim
            if efcid >= njmax_in:
                contact_efc_address_out[conid, dim] = -1
                continue
            contact_efc_address_out[conid, dim] = efcid
            frii_sign = float(0.0)
            dimid2 = dim / 2 + 1
            if condim > 1:
                frii = friction[dimid2 - 1]
                frii_sign = frii * (1.0 - 2.0 * float(dim & 1))
            jqvel = float(0.0)
            for i in range(nv):
                cdof = cdof_in[worldid, i]
                a1 = body_isdofancestor[body1, i]
                a2 = body_isdofancestor[body2, i]
                jacp = _compute_jacp(cdof, offset2, a2) - _compute_jacp(cdof, offset1, a1)
                J = wp.dot(jacp, frame0)
                if condim > 1:
                    jacr = _compute_jacr(cdof, a2) - _compute_jacr(cdof, a1)
                    if dimid2 == 1:
                        J = J + wp.dot(jacp, frame1) * frii_sign
                    elif dimid2 == 2:
                        J = J + wp.dot(jacp, frame2) * frii_sign
                    elif dimid2 == 3:
                        J = J + wp.dot(jacr, frame0) * frii_sign
                    elif dimid2 == 4:
                        J = J + wp.dot(jacr, frame1) * frii_sign
                    else:
                        J = J + wp.dot(jacr, frame2) * frii_sign
                efc_J_out[worldid, efcid, i] = J
                jqvel += J * qvel_in[worldid, i]
            for i in range(nv, nv_pad):
                efc_J_out[worldid, efcid, i] = 0.0
            efc_Jqvel_out[worldid, efcid] = jqvel
            _efc_row(opt_disableflags, worldid, timestep, efcid, pos, pos, invweight,
                     solref, solimp, includemargin, jqvel, 0.0, efc_type, conid, False,
                     0.0, efc_type_out, efc_id_out, efc_pos_out, efc_margin_out, efc_D_out,
                     efc_vel_out, efc_aref_out, efc_frictionloss_out)

    return kernel


def rows(m: Any, d: Any, lanes: int = 1) -> None:
    """Append the constraint rows of the step's contacts (``d.contact``) to ``d.efc``, as
    MuJoCo Warp's ``make_constraint`` does after the equality, friction and limit rows
    (``d.nefc`` then holds those), with ``lanes`` threads per contact on CUDA (one on the
    CPU, where Warp's blocks are one thread wide). Nothing when contacts or constraints
    are disabled."""
    flags = int(m.opt.disableflags)
    if flags & (int(mjw.DisableBit.CONSTRAINT) | int(mjw.DisableBit.CONTACT)):
        return
    frame = wp.array(ptr=d.contact.frame.ptr, dtype=wp.vec3, shape=(d.naconmax, 3),
                     device=d.contact.frame.device, copy=False)
    if d.qvel.device.is_cpu:
        lanes = 1
    kernel = _kernel(int(m.nv), int(d.efc.J.shape[2]), int(lanes))
    launch = (functools.partial(wp.launch, dim=(d.naconmax, 1)) if lanes == 1 else
              functools.partial(wp.launch_tiled, dim=[d.naconmax], block_dim=int(lanes)))
    launch(
        kernel,
        inputs=[m.opt.timestep, flags, m.opt.impratio_invsqrt, m.body_rootid,
                m.body_invweight0, m.body_isdofancestor, m.geom_bodyid, d.njmax, d.nacon,
                d.qvel, d.subtree_com, d.cdof, d.contact.dist, d.contact.dim,
                d.contact.includemargin, d.contact.worldid, d.contact.geom, d.contact.pos,
                frame, d.contact.friction, d.contact.solref, d.contact.solimp,
                d.contact.type],
        outputs=[d.nefc, d.contact.efc_address, d.efc.J, d.efc.Jqvel, d.efc.type,
                 d.efc.id, d.efc.pos, d.efc.margin, d.efc.D, d.efc.vel, d.efc.aref,
                 d.efc.frictionloss])


class Rows:
    """The fused contact rows with ``lanes`` threads per contact on CUDA: ``rows(m, d)`` is
    :func:`rows`; ``lanes`` may be set between rollouts (a graph captured anew takes it)."""

    def __init__(self, lanes: int = 1):
        self.lanes = int(lanes)

    def __call__(self, m: Any, d: Any) -> None:
        rows(m, d, self.lanes)
