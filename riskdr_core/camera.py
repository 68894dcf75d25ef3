"""A task's viewpoint for ``riskdr view``: :class:`CameraPreset`.

A task may declare one (``Task.camera``); the 3D viewer opens with it and offers it as the
``task`` entry of its camera presets. Without one, the viewer fits a view to the scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from riskdr_core.errors import PluginLoadError

Vec3 = tuple[float, float, float]


def _vec3(what: str, value: Any) -> Vec3:
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        out = ()
    if len(out) != 3 or not all(math.isfinite(x) for x in out):
        raise ValueError(f"camera {what} {value!r} must be three finite numbers [m]")
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class CameraPreset:
    """A viewpoint in world coordinates.

    Attributes:
      position: where the camera is, ``(3,)`` [m].
      look_at: the point it looks at, ``(3,)`` [m] (the centre of orbiting).
      up: the direction shown upwards, ``(3,)`` (any length but zero; +z by default).

    Raises:
      ValueError: a vector that is not three finite numbers, ``position == look_at``, or an
        ``up`` of length zero or along the line of sight.
    """

    position: Vec3
    look_at: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        names = [f.name for f in fields(self)]  # position, look_at, up
        p, a, u = (_vec3(n, getattr(self, n)) for n in names)
        d = tuple(x - y for x, y in zip(a, p, strict=True))
        cross = (d[1] * u[2] - d[2] * u[1], d[2] * u[0] - d[0] * u[2],
                 d[0] * u[1] - d[1] * u[0])
        if math.hypot(*d) == 0:
            raise ValueError(f"camera position {p} equals look_at: nothing to look at")
        if math.hypot(*cross) <= 1e-9 * math.hypot(*d) * max(math.hypot(*u), 1e-300):
            raise ValueError(f"camera up {u} is zero or along the line of sight {d}")
        for name, v in zip(names, (p, a, u), strict=True):
            object.__setattr__(self, name, v)


def check_camera(task: str, camera: Any) -> None:
    """Raise :class:`PluginLoadError` (one line, naming the task) unless ``camera`` is a
    :class:`CameraPreset` or None."""
    if camera is not None and not isinstance(camera, CameraPreset):
        raise PluginLoadError(f"task {task!r}: camera must be a riskdr_core.CameraPreset or "
                              f"None, not {type(camera).__name__}")


__all__ = ["CameraPreset", "check_camera"]
