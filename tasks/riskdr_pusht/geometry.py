"""Planar geometry of Push-T as pure ``jax.numpy`` functions.

The T is two rectangles (``bar`` and ``stem``) fixed in the block frame; the pusher is a disc
of radius ``r`` in the plane (a sphere at the block's mid-height). All functions are pure,
jittable and broadcast over leading axes where noted. ``wrap_angle`` is
:func:`riskdr_core.wrap_angle`, re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from riskdr_core import wrap_angle

Array = jax.Array

BOX_GEOMS = ("bar", "stem")
PUSHER_GEOM = "pusher"


def rotate(yaw: Array, xy: Array) -> Array:
    """Rotate planar vectors ``xy (..., 2)`` by ``yaw`` (counter-clockwise)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x, y = xy[..., 0], xy[..., 1]
    return jnp.stack([c * x - s * y, s * x + c * y], axis=-1)


def box_signed_distance(point: Array, center: Array, half: Array) -> Array:
    """Signed distance from 2-D ``point (..., 2)`` to an axis-aligned box (negative inside)."""
    q = jnp.abs(point - center) - half
    outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


@dataclass(frozen=True)
class TGeometry:
    """Planar T shape in the block frame, read from the MuJoCo model.

    Attributes:
      centers: ``(2, 2)`` box centres (bar, stem) in the block frame [m].
      halves: ``(2, 2)`` box half-extents in x, y [m].
      pusher_radius: pusher sphere radius [m].
    """

    centers: np.ndarray
    halves: np.ndarray
    pusher_radius: float

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> TGeometry:
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in BOX_GEOMS]
        pid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, PUSHER_GEOM)
        quats = model.geom_quat[ids]
        if not np.allclose(quats, [1.0, 0.0, 0.0, 0.0]):
            raise ValueError("Push-T boxes must be axis-aligned in the block frame")
        return cls(centers=np.array(model.geom_pos[ids, :2], dtype=np.float64),
                   halves=np.array(model.geom_size[ids, :2], dtype=np.float64),
                   pusher_radius=float(model.geom_size[pid, 0]))

    def pusher_distance(self, block_xy: Array, block_yaw: Array, pusher_xy: Array) -> Array:
        """Planar clearance between the pusher disc and the T (negative = overlap).

        ``min`` over both boxes of the signed distance from the pusher centre, minus the
        pusher radius.
        """
        local = rotate(-block_yaw, pusher_xy - block_xy)
        centers = jnp.asarray(self.centers, dtype=local.dtype)
        halves = jnp.asarray(self.halves, dtype=local.dtype)
        dist = box_signed_distance(local[..., None, :], centers, halves)
        return jnp.min(dist, axis=-1) - self.pusher_radius


__all__ = ["BOX_GEOMS", "PUSHER_GEOM", "TGeometry", "box_signed_distance", "rotate",
           "wrap_angle"]
