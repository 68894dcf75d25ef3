"""A MuJoCo model's geoms as viser scene nodes, posed per replan; camera presets.

Every visible geom (group < 3, alpha > 0) gets one node, ``/geoms/<geom id>``, in the
geom's rgba colour (alpha < 1 drawn translucent), of the primitive of its type
(:data:`PRIMITIVES`):

==============  =====================================================================
MuJoCo geom     viser node
==============  =====================================================================
``plane``       ``add_grid`` in the geom's colour (a plane of size 0, infinite in
                MuJoCo, is drawn ``PLANE_MARGIN`` times the scene's extent wide)
``sphere``      ``add_icosphere``
``capsule``     ``add_mesh_simple`` of a capsule (cylinder and two hemispheres)
``ellipsoid``   ``add_icosphere`` scaled by the three semi-axes
``cylinder``    ``add_cylinder`` (along the geom's z axis, as in MuJoCo)
``box``         ``add_box``
``mesh``        ``add_mesh_simple`` of the model's ``mesh_vert`` / ``mesh_face``
==============  =====================================================================

Height fields and SDF geoms are not drawn (:attr:`SceneModel.skipped`). Poses come from the
executed ``qpos`` through ``mj_kinematics`` (:meth:`SceneModel.poses`); a node is sent again
only when its pose changed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from riskdr_core.camera import CameraPreset

PRIMITIVES = {0: "grid", 2: "icosphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder",
              6: "box", 7: "mesh"}  # mjtGeom -> what the node is
PLANE_MARGIN = 4.0
CAMERA_PRESETS = ("task", "top", "front", "side")


@dataclass(frozen=True)
class GeomShape:
    """One visible geom: ``node`` (its scene name), ``kind`` (:data:`PRIMITIVES`),
    ``size (3,)`` (MuJoCo's ``geom_size``), ``rgb (3,)`` uint8, ``opacity`` (None:
    opaque) and, for a mesh, ``vertices (V, 3)`` / ``faces (F, 3)`` in the geom's frame."""

    geom: int
    node: str
    kind: str
    size: np.ndarray
    rgb: tuple[int, int, int]
    opacity: float | None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None


def capsule_mesh(radius: float, half_length: float, around: int = 16, cap: int = 4
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along z: ``vertices (V, 3)``, ``faces (F, 3)`` (outward, counter-
    clockwise)."""
    # rings from the bottom pole to the top pole: (z, ring radius)
    polar = np.linspace(-np.pi / 2, np.pi / 2, 2 * cap + 1)
    rings = [(-half_length + radius * np.sin(a), radius * np.cos(a)) for a in polar[:cap + 1]]
    rings += [(half_length + radius * np.sin(a), radius * np.cos(a)) for a in polar[cap:]]
    phi = np.linspace(0, 2 * np.pi, around, endpoint=False)
    verts = [[0.0, 0.0, rings[0][0]]]
    for z, rr in rings[1:-1]:
        verts += [[rr * np.cos(p), rr * np.sin(p), z] for p in phi]
    verts.append([0.0, 0.0, rings[-1][0]])
    n_rings = len(rings) - 2
    faces = [[0, 1 + (i + 1) % around, 1 + i] for i in range(around)]
    for r in range(n_rings - 1):
        a, b = 1 + r * around, 1 + (r + 1) * around
        for i in range(around):
            j = (i + 1) % around
            faces += [[a + i, a + j, b + j], [a + i, b + j, b + i]]
    top, last = len(verts) - 1, 1 + (n_rings - 1) * around
    faces += [[last + i, last + (i + 1) % around, top] for i in range(around)]
    return np.asarray(verts, np.float32), np.asarray(faces, np.uint32)


def geom_rgba(m: Any, g: int) -> np.ndarray:
    """Geom ``g``'s colour ``(4,)``: its material's where it has an untextured one and its
    own ``rgba`` is the default (0.5, 0.5, 0.5, 1), as MuJoCo draws it; else its own (a
    textured material, e.g. a checker floor, is not drawn: its default grey stands in)."""
    rgba = np.asarray(m.geom_rgba[g], np.float64)
    mat = int(m.geom_matid[g])
    textured = mat >= 0 and bool((np.asarray(m.mat_texid[mat]) >= 0).any())
    if mat >= 0 and not textured and np.allclose(rgba, (0.5, 0.5, 0.5, 1.0)):
        return np.asarray(m.mat_rgba[mat], np.float64)
    return rgba


class SceneModel:
    """The visible geoms of a ``mujoco.MjModel`` and their poses for a ``qpos``."""

    def __init__(self, mj_model: Any) -> None:
        import mujoco

        m = self.model = mj_model
        self.data = mujoco.MjData(m)
        self.shapes: list[GeomShape] = []
        self.skipped: list[int] = []  # visible geoms of a type not drawn (hfield, sdf)
        for g in range(m.ngeom):
            rgba = np.clip(geom_rgba(m, g), 0, 1)
            if m.geom_group[g] >= 3 or rgba[3] <= 0:
                continue
            kind = PRIMITIVES.get(int(m.geom_type[g]))
            if kind is None:
                self.skipped.append(g)
                continue
            verts = faces = None
            if kind == "mesh":
                i = int(m.geom_dataid[g])
                v0, nv = int(m.mesh_vertadr[i]), int(m.mesh_vertnum[i])
                f0, nf = int(m.mesh_faceadr[i]), int(m.mesh_facenum[i])
                verts = np.asarray(m.mesh_vert[v0:v0 + nv], np.float32)
                faces = np.asarray(m.mesh_face[f0:f0 + nf], np.uint32)
            self.shapes.append(GeomShape(
                g, f"/geoms/{g}", kind, np.asarray(m.geom_size[g], np.float64).copy(),
                tuple(int(np.round(255 * c)) for c in rgba[:3]),  # type: ignore[arg-type]
                None if rgba[3] >= 1 else float(rgba[3]), verts, faces))
        self.ids = np.array([s.geom for s in self.shapes], int)

    def poses(self, qpos: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World poses of the shapes at ``qpos (nq,)`` (None: the model's ``qpos0``):
        ``positions (G, 3)``, quaternions ``wxyz (G, 4)``."""
        import mujoco

        d = self.data
        d.qpos[:] = self.model.qpos0 if qpos is None else np.asarray(qpos, np.float64)
        mujoco.mj_kinematics(self.model, d)
        pos = np.array(d.geom_xpos[self.ids], np.float64).reshape(-1, 3)
        quat = np.empty((len(self.ids), 4))
        for n, g in enumerate(self.ids):
            mujoco.mju_mat2Quat(quat[n], d.geom_xmat[g])
        return pos, quat

    def bounds(self, qpos: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(lo (3,), hi (3,))`` of the shapes that are not planes
        (their bounding spheres at ``qpos``); a unit box if there are none."""
        pos, _ = self.poses(qpos)
        keep = [n for n, s in enumerate(self.shapes) if s.kind != "grid"]
        if not keep:
            return -np.ones(3) * 0.5, np.ones(3) * 0.5
        rb = np.asarray(self.model.geom_rbound)[self.ids[keep]][:, None]
        return (pos[keep] - rb).min(0), (pos[keep] + rb).max(0)


def add_shape(scene: Any, s: GeomShape, extent: float) -> Any:
    """One viser node for a shape (``scene``: a viser ``SceneApi``; ``extent``: the
    scene's size [m], for infinite planes)."""
    common = {"color": s.rgb, "opacity": s.opacity}
    size = np.maximum(s.size, 1e-5)  # flat geoms (a size of 0) stay drawable
    if s.kind == "box":
        return scene.add_box(s.node, dimensions=tuple(2 * size[:3]), **common)
    if s.kind == "icosphere":
        return scene.add_icosphere(s.node, radius=float(size[0]), **common)
    if s.kind == "ellipsoid":
        return scene.add_icosphere(s.node, radius=1.0, scale=tuple(size[:3]), **common)
    if s.kind == "cylinder":
        return scene.add_cylinder(s.node, radius=float(size[0]), height=float(2 * size[1]),
                                  **common)
    if s.kind in ("capsule", "mesh"):
        v, f = (capsule_mesh(float(size[0]), float(s.size[1])) if s.kind == "capsule"
                else (s.vertices, s.faces))
        return scene.add_mesh_simple(s.node, vertices=v, faces=f, **common)
    if s.kind == "grid":
        w, h = (2 * s.size[0], 2 * s.size[1]) if s.size[0] > 0 and s.size[1] > 0 else (
            PLANE_MARGIN * extent, PLANE_MARGIN * extent)
        cell = float(10 ** np.floor(np.log10(max(w, h) / 4)))
        return scene.add_grid(s.node, width=float(w), height=float(h), plane="xy",
                              cell_size=cell / 5, section_size=cell, plane_color=s.rgb,
                              plane_opacity=1.0 if s.opacity is None else s.opacity,
                              cell_color=tuple(max(c - 25, 0) for c in s.rgb),
                              section_color=tuple(max(c - 50, 0) for c in s.rgb))
    raise ValueError(f"geom {s.geom}: no viser primitive for {s.kind!r}")


class SceneNodes:
    """The nodes of a :class:`SceneModel` in one viser scene, moved per replan."""

    def __init__(self, scene: Any, model: SceneModel, qpos: np.ndarray | None = None
                 ) -> None:
        self.model = model
        lo, hi = model.bounds(qpos)
        self.extent = float(max(np.max(hi - lo), 0.05))
        self.handles = {s.geom: add_shape(scene, s, self.extent) for s in model.shapes}
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self.pose(qpos)

    def pose(self, qpos: np.ndarray | None) -> int:
        """Move every node to its pose at ``qpos``; returns how many nodes moved."""
        pos, quat = self.model.poses(qpos)
        moved = 0
        for n, s in enumerate(self.model.shapes):
            if self._last is not None and np.allclose(self._last[0][n], pos[n], atol=1e-7) \
                    and np.allclose(self._last[1][n], quat[n], atol=1e-7):
                continue
            h = self.handles[s.geom]
            h.position, h.wxyz = pos[n], quat[n]
            moved += 1
        self._last = (pos, quat)
        return moved

    def remove(self) -> None:
        for h in self.handles.values():
            h.remove()
        self.handles = {}


def camera_presets(task_camera: CameraPreset | dict[str, Any] | None, lo: np.ndarray,
                   hi: np.ndarray) -> dict[str, CameraPreset]:
    """The viewer's presets (:data:`CAMERA_PRESETS`) for a scene with bounds ``lo``,
    ``hi`` ``(3,)``: ``task`` is the task's own (``Task.camera``) or, without one, a view
    from the front and above fitted to the bounds; ``top`` looks down (+y up), ``front``
    along +y, ``side`` along -x, each from far enough to see the bounds."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    c = (lo + hi) / 2
    dist = 2.4 * max(float(np.linalg.norm(hi - lo)) / 2, 0.05)  # ~50 degree field of view

    def at(direction: tuple[float, float, float], up: tuple[float, float, float] = (0, 0, 1)
           ) -> CameraPreset:
        d = np.asarray(direction, np.float64)
        pos = c + dist * d / np.linalg.norm(d)
        return CameraPreset(tuple(pos), tuple(c), up)  # type: ignore[arg-type]

    if isinstance(task_camera, dict):
        task_camera = CameraPreset(**task_camera)
    return {"task": task_camera or at((0.0, -0.8, 0.6)), "top": at((0, 0, 1), (0, 1, 0)),
            "front": at((0, -1, 0.02)), "side": at((1, 0, 0.02))}


__all__ = ["CAMERA_PRESETS", "PLANE_MARGIN", "PRIMITIVES", "GeomShape", "SceneModel",
           "SceneNodes", "add_shape", "camera_presets", "capsule_mesh", "geom_rgba"]
