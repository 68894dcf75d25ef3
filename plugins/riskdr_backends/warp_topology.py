"""A model's tree and index maps as Python constants, for kernels generated per model.

Domain randomization changes a model's floats (masses, inertias, friction, gains …), never
its structure: the body tree, which joints and dofs sit on which body, the sparse layout of
``M``, which dof each actuator drives. The fused position and velocity stages generate their
kernel for a :class:`Topology`: every loop over bodies, joints, geoms, dofs and actuators is
unrolled with these indices as constants (``wp.static``), so that a step walks no index
arrays and keeps per-body quantities in registers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from riskdr_backends.warp_solver import dense_m_address


@dataclass(frozen=True)
class Topology:
    """The integer structure of one ``mujoco_warp`` Model (hashable: a kernel cache key).
    Each field is a tuple of MuJoCo's array of the same name, one entry per body, joint,
    dof, geom or actuator."""

    body_parentid: tuple[int, ...]
    body_rootid: tuple[int, ...]
    body_weldid: tuple[int, ...]
    body_jntadr: tuple[int, ...]
    body_jntnum: tuple[int, ...]
    body_dofadr: tuple[int, ...]
    jnt_type: tuple[int, ...]
    jnt_qposadr: tuple[int, ...]
    jnt_dofadr: tuple[int, ...]
    jnt_bodyid: tuple[int, ...]
    dof_bodyid: tuple[int, ...]
    geom_bodyid: tuple[int, ...]
    actuator_gaintype: tuple[int, ...]
    actuator_biastype: tuple[int, ...]
    actuator_ctrllimited: tuple[bool, ...]
    actuator_forcelimited: tuple[bool, ...]
    #: per actuator: the dof and the ``qpos`` address of the joint it drives (the fused
    #: stages' joint actuators)
    act_dof: tuple[int, ...]
    act_qposadr: tuple[int, ...]
    #: per body: the dofs among its ancestors' (its own included)
    body_ancestor_dofs: tuple[tuple[int, ...], ...]
    #: per dof ``i``: ``M``'s address of ``(i, i)``, then ``((j, address), ...)`` for each
    #: ancestor dof ``j`` with an entry in ``M``'s sparse layout (nearest first)
    m_rows: tuple[tuple[int, tuple[tuple[int, int], ...]], ...]
    #: ``((i, j, address), ...)``: every structurally nonzero ``M[i, j]``, both triangles
    m_dense: tuple[tuple[int, int, int], ...]

    @property
    def nbody(self) -> int:
        return len(self.body_parentid)

    @property
    def njnt(self) -> int:
        return len(self.jnt_type)

    @property
    def nv(self) -> int:
        return len(self.dof_bodyid)

    @property
    def ngeom(self) -> int:
        return len(self.geom_bodyid)

    @property
    def nu(self) -> int:
        return len(self.act_dof)

    @classmethod
    def of(cls, model: Any) -> Topology:
        """The topology of a ``mujoco_warp`` Model."""
        def ints(name: str) -> tuple[int, ...]:
            return tuple(int(v) for v in getattr(model, name).numpy().reshape(-1))

        def bools(name: str) -> tuple[bool, ...]:
            return tuple(bool(v) for v in getattr(model, name).numpy().reshape(-1))

        nv, nu = int(model.nv), int(model.nu)
        adr = dense_m_address(model)
        dof_parentid = ints("dof_parentid")
        rows = []
        for i in range(nv):
            anc, j = [], dof_parentid[i]
            while j >= 0 and adr[i, j] >= 0:
                anc.append((j, int(adr[i, j])))
                j = dof_parentid[j]
            rows.append((int(adr[i, i]), tuple(anc)))
        jnt_dofadr, jnt_qposadr = ints("jnt_dofadr"), ints("jnt_qposadr")
        trnid = model.actuator_trnid.numpy().reshape(-1, 2) if nu else np.zeros((0, 2), int)
        isanc = model.body_isdofancestor.numpy()[:, :nv]  # (nbody, nv_pad)
        return cls(
            *(ints(n) for n in ("body_parentid", "body_rootid", "body_weldid", "body_jntadr",
                                "body_jntnum", "body_dofadr", "jnt_type")),
            jnt_qposadr, jnt_dofadr, ints("jnt_bodyid"), ints("dof_bodyid"), ints("geom_bodyid"),
            ints("actuator_gaintype"), ints("actuator_biastype"),
            bools("actuator_ctrllimited"), bools("actuator_forcelimited"),
            tuple(jnt_dofadr[int(trnid[a][0])] for a in range(nu)),
            tuple(jnt_qposadr[int(trnid[a][0])] for a in range(nu)),
            tuple(tuple(int(i) for i in np.flatnonzero(r)) for r in isanc),
            tuple(rows),
            tuple((i, j, int(adr[i, j])) for i in range(nv) for j in range(nv)
                  if adr[i, j] >= 0))

