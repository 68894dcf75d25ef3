"""Cost term kinds: each validated :class:`~riskdr_mjcf.config.CostTerm` becomes a
:class:`Term`, a residual ``r`` of the state (or the control) with its norm and weight.

A term's cost is ``weight · norm(r)``; its error (when the term is named as one) is the
Euclidean size ``|r|`` at the config's target. Residuals, with ``p`` / ``q`` a frame's
world position / orientation (:mod:`riskdr_mjcf.kinematics`):

==============  =====================================================  ==========
kind            residual ``r``                                         error unit
==============  =====================================================  ==========
position        ``(p − target)[dims]``                                 m
orientation     ``angle(q, target)``, the geodesic angle               rad
yaw             ``wrap(twist(q, axis) − target)``                      rad
joint           ``qpos[joints] − target`` (``wrap``: hinges wrapped)   rad or m
velocity        ``qvel[joints] − target`` or ``(ṗ − target)[dims]``    rad/s, m/s
effort          ``ctrl[actuators] − target``                           (no error)
distance        ``|p_a − p_b| − target``                               m
==============  =====================================================  ==========

Norms: ``quadratic`` ``Σ r²``, ``l2`` ``|r|``, ``l1`` ``Σ |r|``, ``smooth_l2``
``sqrt(Σ r² + δ²) − δ``. Weights, targets and ``δ`` are traced params
(``params["terms"][name]``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import riskdr_core as rd
from riskdr_mjcf.config import CostTerm
from riskdr_mjcf.kinematics import HINGE, SLIDE, Frame, quat_angle, twist_angle
from riskdr_mjcf.model import Names, fail

Array = jax.Array

# residual(poses, velocities, qpos, qvel, ctrl, target) -> r (n,)
Residual = Callable[[dict, dict, Array, Array, Array, Array], Array]


def apply_norm(norm: str, r: Array, delta: Array) -> Array:
    """``norm(r)`` of a residual vector ``(n,)`` (see the module docstring)."""
    sq = jnp.sum(jnp.square(r))
    if norm == "quadratic":
        return sq
    if norm == "l2":
        return jnp.sqrt(sq)
    if norm == "l1":
        return jnp.sum(jnp.abs(r))
    return jnp.sqrt(sq + jnp.square(delta)) - delta  # smooth_l2


@dataclass(frozen=True)
class Term:
    """A compiled cost term.

    Attributes:
      name: the term's name (``params["terms"][name]`` holds its weight, target, δ).
      spec: the validated term.
      frames: frames whose poses the residual reads.
      moving: frames whose linear velocities it reads.
      residual: ``residual(poses, velocities, qpos, qvel, ctrl, target) -> r (n,)``.
      target: the config's target as an array (the error's target; the default param).
      unit: the error's natural unit.
      what: one line naming what it measures (the error's default description).
    """

    name: str
    spec: CostTerm
    frames: tuple[Frame, ...]
    moving: tuple[Frame, ...]
    residual: Residual
    target: np.ndarray
    unit: str
    what: str

    def params(self) -> dict[str, Array]:
        """The term's traced params: weight, target, δ."""
        dtype = jnp.result_type(float)
        return {"weight": jnp.asarray(self.spec.weight, dtype),
                "target": jnp.asarray(self.target, dtype),
                "delta": jnp.asarray(self.spec.delta, dtype)}

    def cost(self, poses: dict, vels: dict, qpos: Array, qvel: Array, ctrl: Array,
             p: dict[str, Array]) -> Array:
        """``weight · norm(r)`` with the params ``p`` (weight, target, δ)."""
        r = self.residual(poses, vels, qpos, qvel, ctrl, p["target"])
        return p["weight"] * apply_norm(self.spec.norm, r, p["delta"])

    def size(self, poses: dict, vels: dict, qpos: Array, qvel: Array) -> Array:
        """``|r|`` at the config's target (the term's error)."""
        target = jnp.asarray(self.target, qpos.dtype)
        r = self.residual(poses, vels, qpos, qvel, jnp.zeros((0,), qpos.dtype), target)
        return jnp.sqrt(jnp.sum(jnp.square(r)))


def _frame(spec: CostTerm, names: Names, where: str) -> Frame:
    if spec.site is not None:
        return names.frame("site", spec.site, f"{where}.site")
    assert spec.body is not None
    return names.frame("body", spec.body, f"{where}.body")


def _joint_unit(types: list[int], rate: bool) -> str:
    suffix = "/s" if rate else ""
    if all(t == HINGE for t in types):
        return "rad" + suffix
    if all(t == SLIDE for t in types):
        return "m" + suffix
    return ""


def _vector(value: Any, n: int, default: float = 0.0) -> np.ndarray:
    if value is None:
        return np.full((n,), default)
    if isinstance(value, float | int):
        return np.full((n,), float(value))
    return np.asarray(value, np.float64)


def compile_term(spec: CostTerm, index: int, names: Names) -> Term:
    """The :class:`Term` of one validated term on a model.

    Raises:
      ConfigError: a name the model does not have (listing the model's names of that kind),
        a joint of the wrong type, an actuator index out of range (one line, naming
        ``cost[index]``).
    """
    model = names.model
    name = spec.name or f"{spec.kind}{index}"
    where = f"cost.{spec.name}" if spec.name else f"cost.{index}"
    kind = spec.kind
    dims = np.asarray(spec.dims if spec.dims is not None else (0, 1, 2), int)

    if kind in ("position", "orientation", "yaw"):
        frame = _frame(spec, names, where)
        if kind == "position":
            target = np.asarray(spec.target, np.float64)

            def residual(poses, vels, qpos, qvel, ctrl, t):
                return (poses[frame][0] - t)[dims]

            return Term(name, spec, (frame,), (), residual, target, "m",
                        f"position of {frame.kind} {frame.name} to {list(target)}")
        if kind == "orientation":
            target = np.asarray(spec.target, np.float64)
            target = target / np.linalg.norm(target)

            def residual(poses, vels, qpos, qvel, ctrl, t):
                return quat_angle(poses[frame][1], t)[None]

            return Term(name, spec, (frame,), (), residual, target, "rad",
                        f"orientation of {frame.kind} {frame.name} to {list(target)}")
        axis = np.asarray(spec.axis if spec.axis is not None else (0.0, 0.0, 1.0), np.float64)
        axis = axis / np.linalg.norm(axis)
        target = np.asarray(spec.target if spec.target is not None else 0.0, np.float64)

        def residual(poses, vels, qpos, qvel, ctrl, t):
            return rd.wrap_angle(twist_angle(poses[frame][1], axis) - t)[None]

        return Term(name, spec, (frame,), (), residual, target, "rad",
                    f"angle of {frame.kind} {frame.name} about {list(axis)} to {float(target)}")

    if kind == "joint":
        assert spec.joints is not None
        ids = [names.joint(j, f"{where}.joints", (HINGE, SLIDE)) for j in spec.joints]
        types = [int(model.jnt_type[j]) for j in ids]
        if spec.wrap and any(t != HINGE for t in types):
            raise fail(f"{where}.wrap: wraps hinge angles, but "
                             f"{spec.joints[types.index(SLIDE)]!r} is a slide joint")
        adr = np.asarray([model.jnt_qposadr[j] for j in ids], int)
        target = _vector(spec.target, len(ids))
        wrap = spec.wrap

        def residual(poses, vels, qpos, qvel, ctrl, t):
            r = qpos[adr] - t
            return rd.wrap_angle(r) if wrap else r

        return Term(name, spec, (), (), residual, target, _joint_unit(types, False),
                    f"position of joints {', '.join(spec.joints)}")

    if kind == "velocity":
        if spec.joints is not None:
            ids = [names.joint(j, f"{where}.joints", (HINGE, SLIDE)) for j in spec.joints]
            types = [int(model.jnt_type[j]) for j in ids]
            dof = np.asarray([model.jnt_dofadr[j] for j in ids], int)
            target = _vector(spec.target, len(ids))

            def residual(poses, vels, qpos, qvel, ctrl, t):
                return qvel[dof] - t

            return Term(name, spec, (), (), residual, target, _joint_unit(types, True),
                        f"velocity of joints {', '.join(spec.joints)}")
        frame = _frame(spec, names, where)
        target = _vector(spec.target, len(dims))

        def residual(poses, vels, qpos, qvel, ctrl, t):
            return vels[frame][dims] - t

        return Term(name, spec, (), (frame,), residual, target, "m/s",
                    f"linear velocity of {frame.kind} {frame.name}")

    if kind == "effort":
        acts = spec.actuators
        ids = (np.arange(int(model.nu)) if acts is None else
               np.asarray([names.id("actuator", a, f"{where}.actuators") for a in acts], int))
        target = _vector(spec.target, len(ids))

        def residual(poses, vels, qpos, qvel, ctrl, t):
            return ctrl[ids] - t

        return Term(name, spec, (), (), residual, target, "",
                    "controls" + (f" of {', '.join(acts)}" if acts else ""))

    # distance
    kinds = ("site", spec.sites) if spec.sites is not None else ("body", spec.bodies)
    assert kinds[1] is not None
    key = "sites" if kinds[0] == "site" else "bodies"
    a, b = (names.frame(kinds[0], n, f"{where}.{key}") for n in kinds[1])
    target = np.asarray(spec.target if spec.target is not None else 0.0, np.float64)

    def residual(poses, vels, qpos, qvel, ctrl, t):
        return (jnp.linalg.norm(poses[a][0] - poses[b][0]) - t)[None]

    return Term(name, spec, (a, b), (), residual, target, "m",
                f"distance between {kinds[0]}s {a.name} and {b.name}")


__all__ = ["Term", "apply_norm", "compile_term"]
