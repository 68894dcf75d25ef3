"""Forward kinematics of a MuJoCo model in pure ``jnp``: frame poses and velocities from
``qpos`` / ``qvel`` alone.

Cost terms read positions and velocities only (every backend evaluates the same function;
``riskdr_core.Task``), so the frames a term names are posed here from ``qpos``, exactly as
``mj_kinematics`` poses them, with the nominal model's constants (``body_pos``,
``body_quat``, ``jnt_axis``, ``jnt_pos``, ``qpos0``, ``site_pos``, ``site_quat``):

* a free joint sets its body's position and orientation from ``qpos``;
* otherwise a body is its parent's frame moved by ``body_pos`` / ``body_quat``, then each of
  its joints in order: a slide translates along its axis by ``qpos - qpos0``, a hinge
  rotates about its axis through its anchor by ``qpos - qpos0``, a ball rotates by its
  (normalized) quaternion;
* a site is its body's frame moved by ``site_pos`` / ``site_quat``.

Only the bodies on the paths from the world to the frames asked for are computed, once per
call. The linear velocity of a frame origin is the directional derivative of its position
along the state's velocity (``jax.jvp``): ``d/dt x(qpos)`` with ``dq/dt`` from ``qvel``
(free joints: world linear velocity, local angular velocity, as MuJoCo defines them).

Quaternions are ``(w, x, y, z)`` (MuJoCo's convention), products are Hamilton's.
Geometry that a domain randomizes (``body_pos``, ``site_pos``, ...) keeps its nominal value
here: costs are defined on the nominal model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

Array = jax.Array

FREE, BALL, SLIDE, HINGE = (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL),
                            int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))


# ------------------------------------------------------------------ quaternions (w, x, y, z)
def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b`` of quaternions ``(..., 4)``."""
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_rotate(q: Array, v: Array) -> Array:
    """``v`` ``(..., 3)`` rotated by the unit quaternion ``q`` ``(..., 4)``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def axis_angle_quat(axis: np.ndarray, angle: Array) -> Array:
    """The rotation by ``angle`` about the unit ``axis`` ``(3,)``: ``(4,)``."""
    half = 0.5 * angle
    return jnp.concatenate([jnp.cos(half)[None], jnp.sin(half) * jnp.asarray(axis, angle.dtype)])


def quat_angle(a: Array, b: Array) -> Array:
    """Geodesic angle between the rotations of ``a`` and ``b`` ``(..., 4)``, in ``[0, pi]``
    (inputs need not be normalized; ``2 atan2(|vec(a* ⊗ b)|, |w(a* ⊗ b)|)``)."""
    conj = a * jnp.asarray([1.0, -1.0, -1.0, -1.0], a.dtype)
    d = quat_mul(conj, b)
    return 2.0 * jnp.arctan2(jnp.linalg.norm(d[..., 1:], axis=-1), jnp.abs(d[..., 0]))


def twist_angle(q: Array, axis: np.ndarray) -> Array:
    """The rotation angle of ``q`` about the unit ``axis`` (its twist, in ``(-pi, pi]``):
    exactly the angle for a rotation about that axis (a planar frame's yaw)."""
    s = jnp.sum(q[..., 1:] * jnp.asarray(axis, q.dtype), axis=-1)
    angle = 2.0 * jnp.arctan2(s, q[..., 0])
    return jnp.where(angle > jnp.pi, angle - 2.0 * jnp.pi,
                     jnp.where(angle <= -jnp.pi, angle + 2.0 * jnp.pi, angle))


def _normalize(q: Array) -> Array:
    return q / jnp.linalg.norm(q)


# ------------------------------------------------------------------------------ frames
@dataclass(frozen=True)
class Frame:
    """A named frame of the model: a body's frame (``kind = "body"``) or a site's."""

    kind: str  # "body" or "site"
    id: int
    name: str

    @property
    def body(self) -> int:
        return self.id if self.kind == "body" else -1


class Kinematics:
    """Frame poses of one model (nominal constants, closed over as numpy arrays).

    ``poses(qpos, frames) -> {frame: (pos (3,), quat (4,))}`` and
    ``velocities(qpos, qvel, frames) -> {frame: linear velocity (3,)}``, pure and jittable.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.nq, self.nv = int(model.nq), int(model.nv)
        self.parent = np.asarray(model.body_parentid, int)
        self.body_pos = np.array(model.body_pos, np.float64)
        self.body_quat = np.array(model.body_quat, np.float64)
        self.jnt_body = np.asarray(model.jnt_bodyid, int)
        self.jnt_type = np.asarray(model.jnt_type, int)
        self.jnt_axis = np.array(model.jnt_axis, np.float64)
        self.jnt_pos = np.array(model.jnt_pos, np.float64)
        self.qposadr = np.asarray(model.jnt_qposadr, int)
        self.dofadr = np.asarray(model.jnt_dofadr, int)
        self.qpos0 = np.array(model.qpos0, np.float64)
        self.site_body = np.asarray(model.site_bodyid, int)
        self.site_pos = np.array(model.site_pos, np.float64)
        self.site_quat = np.array(model.site_quat, np.float64)
        self.body_joints = [np.flatnonzero(self.jnt_body == b).tolist()
                            for b in range(int(model.nbody))]

    # ---------------------------------------------------------------- poses
    def _body(self, b: int, qpos: Array, memo: dict[int, tuple[Array, Array]]
              ) -> tuple[Array, Array]:
        if b in memo:
            return memo[b]
        dtype = qpos.dtype
        joints = self.body_joints[b]
        if b == 0:
            out = (jnp.zeros(3, dtype), jnp.asarray([1.0, 0.0, 0.0, 0.0], dtype))
        elif joints and self.jnt_type[joints[0]] == FREE:
            a = self.qposadr[joints[0]]
            out = (qpos[a:a + 3], _normalize(qpos[a + 3:a + 7]))
        else:
            ppos, pquat = self._body(int(self.parent[b]), qpos, memo)
            pos = ppos + quat_rotate(pquat, jnp.asarray(self.body_pos[b], dtype))
            quat = quat_mul(pquat, jnp.asarray(self.body_quat[b], dtype))
            for j in joints:
                a = self.qposadr[j]
                axis = quat_rotate(quat, jnp.asarray(self.jnt_axis[j], dtype))
                anchor = pos + quat_rotate(quat, jnp.asarray(self.jnt_pos[j], dtype))
                if self.jnt_type[j] == SLIDE:
                    pos = pos + axis * (qpos[a] - self.qpos0[a])
                    continue
                if self.jnt_type[j] == BALL:
                    qloc = _normalize(qpos[a:a + 4])
                else:  # hinge
                    qloc = axis_angle_quat(self.jnt_axis[j], qpos[a] - self.qpos0[a])
                quat = quat_mul(quat, qloc)
                pos = anchor - quat_rotate(quat, jnp.asarray(self.jnt_pos[j], dtype))
            out = (pos, quat)
        memo[b] = out
        return out

    def poses(self, qpos: Array, frames: Sequence[Frame]) -> dict[Frame, tuple[Array, Array]]:
        """World position ``(3,)`` and orientation ``(4,)`` of each frame at ``qpos``."""
        memo: dict[int, tuple[Array, Array]] = {}
        out = {}
        for f in frames:
            if f.kind == "body":
                out[f] = self._body(f.id, qpos, memo)
            else:
                bpos, bquat = self._body(int(self.site_body[f.id]), qpos, memo)
                dtype = qpos.dtype
                out[f] = (bpos + quat_rotate(bquat, jnp.asarray(self.site_pos[f.id], dtype)),
                          quat_mul(bquat, jnp.asarray(self.site_quat[f.id], dtype)))
        return out

    # ---------------------------------------------------------------- velocities
    def qpos_rate(self, qpos: Array, qvel: Array) -> Array:
        """``d qpos / dt`` ``(nq,)`` of the velocity ``qvel`` (quaternion rates of ball and
        free joints from their angular velocities, which MuJoCo gives in the local frame)."""
        rate = jnp.zeros((self.nq,), qpos.dtype)
        for j, kind in enumerate(self.jnt_type):
            a, d = self.qposadr[j], self.dofadr[j]
            if kind == FREE:
                rate = rate.at[a:a + 3].set(qvel[d:d + 3])
                a, d = a + 3, d + 3
            if kind in (FREE, BALL):
                omega = jnp.concatenate([jnp.zeros((1,), qpos.dtype), qvel[d:d + 3]])
                rate = rate.at[a:a + 4].set(0.5 * quat_mul(qpos[a:a + 4], omega))
            else:
                rate = rate.at[a].set(qvel[d])
        return rate

    def velocities(self, qpos: Array, qvel: Array, frames: Sequence[Frame]
                   ) -> dict[Frame, Array]:
        """World linear velocity ``(3,)`` of each frame's origin at ``(qpos, qvel)``."""
        frames = tuple(frames)
        if not frames:
            return {}

        def positions(q: Array) -> tuple[Array, ...]:
            poses = self.poses(q, frames)
            return tuple(poses[f][0] for f in frames)

        _, tangents = jax.jvp(positions, (qpos,), (self.qpos_rate(qpos, qvel),))
        return dict(zip(frames, tangents, strict=True))


__all__ = ["Frame", "Kinematics", "axis_angle_quat", "quat_angle", "quat_mul",
           "quat_rotate", "twist_angle"]
