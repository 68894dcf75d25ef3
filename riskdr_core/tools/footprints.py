"""Top-down footprints of a model's geoms, for the 2D page of ``riskdr view``.

Every visible geom (group < 3, alpha > 0, not a plane) becomes the convex hull of its
shape's outline under its world pose, projected on the ground plane; the first plane with a
finite size is the floor.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from riskdr_core.tools.viewer_scene import geom_rgba

_GEOM_PLANE, _GEOM_SPHERE, _GEOM_CAPSULE, _GEOM_ELLIPSOID, _GEOM_CYLINDER, _GEOM_BOX = (
    0, 2, 3, 4, 5, 6)


def _circle(n: int = 16) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def geom_local_points(gtype: int, size: np.ndarray, rbound: float) -> np.ndarray:
    """Points on a geom's outline in its own frame ``(P, 3)`` (their hull is its shape)."""
    c = _circle()
    if gtype == _GEOM_BOX:
        s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return s * size[:3]
    if gtype in (_GEOM_CYLINDER, _GEOM_CAPSULE):
        r, h = size[0], size[1]
        ring = np.concatenate([c * r, np.zeros((len(c), 1))], axis=1)
        lift = np.array([0.0, 0.0, h])
        pts = [ring + lift, ring - lift]
        if gtype == _GEOM_CAPSULE:
            pts.append(np.array([[0, 0, h + r], [0, 0, -h - r]]))
        return np.concatenate(pts)
    if gtype == _GEOM_ELLIPSOID:
        z = np.zeros((len(c), 1))
        rings = [np.concatenate([c, z], 1), np.concatenate([c[:, :1], z, c[:, 1:]], 1),
                 np.concatenate([z, c], 1)]
        return np.concatenate(rings) * size[:3]
    r = size[0] if gtype == _GEOM_SPHERE else rbound
    return np.concatenate([c * r, np.zeros((len(c), 1))], axis=1)


def convex_hull(points: np.ndarray) -> np.ndarray:
    """The 2D convex hull ``(M, 2)`` of ``points (P, 2)``, counter-clockwise."""
    pts = np.unique(np.round(points, 9), axis=0)
    if len(pts) < 3:
        return pts
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[np.ndarray] = []
    upper: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


class Scene:
    """The true model's geoms, posed from ``qpos`` and flattened to top-down footprints."""

    def __init__(self, mj_model: Any) -> None:
        import mujoco

        self.model = mj_model
        self.data = mujoco.MjData(mj_model)
        m = mj_model
        # the colours MuJoCo draws (a material's where the geom's own rgba is the default)
        self.rgba = {g: [round(float(x), 3) for x in np.clip(geom_rgba(m, g), 0, 1)]
                     for g in range(m.ngeom)}
        self.geoms = [g for g in range(m.ngeom)
                      if m.geom_group[g] < 3 and self.rgba[g][3] > 0
                      and m.geom_type[g] != _GEOM_PLANE]
        self.local = {g: geom_local_points(int(m.geom_type[g]), np.asarray(m.geom_size[g]),
                                           float(m.geom_rbound[g])) for g in self.geoms}
        planes = [g for g in range(m.ngeom) if m.geom_type[g] == _GEOM_PLANE
                  and m.geom_size[g, 0] > 0]
        self.floor = None
        if planes:
            g = planes[0]
            self.floor = {"center": [float(x) for x in m.geom_pos[g, :2]],
                          "half": [float(m.geom_size[g, 0]), float(m.geom_size[g, 1])],
                          "rgba": self.rgba[g]}

    def footprints(self, qpos: np.ndarray) -> list[dict[str, Any]]:
        """Per visible geom, lowest first: ``{"poly": [[x, y], ...], "rgba": [4]}``."""
        import mujoco

        d = self.data
        d.qpos[:] = np.asarray(qpos, np.float64)
        mujoco.mj_kinematics(self.model, d)
        out = []
        for g in self.geoms:
            R = d.geom_xmat[g].reshape(3, 3)
            world = self.local[g] @ R.T + d.geom_xpos[g]
            hull = convex_hull(world[:, :2])
            out.append((float(world[:, 2].max()),
                        {"poly": np.round(hull, 5).tolist(),
                         "rgba": self.rgba[g]}))
        out.sort(key=lambda t: t[0])
        return [o for _, o in out]


__all__ = ["Scene", "convex_hull", "geom_local_points"]
