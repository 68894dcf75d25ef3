"""The task's errors, goal region and failure region, from the terms named as errors.

A term with ``error = {name, unit, goal}`` declares the error ``name``: the size ``|r|`` of
its residual at the config's target (:meth:`riskdr_mjcf.cost.Term.size`). The declared
errors (:class:`riskdr_core.ErrorSpec`, in the order of the terms) name the metrics
(``final_<name>_error``), the ``trials.csv`` columns, the curves and the figures. The goal
region is every error with a ``goal`` below it (:func:`riskdr_core.goal_region`); the
failure region (``failure = {name = bound}``) is any of its errors above its bound.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp

from riskdr_core import ErrorSpec
from riskdr_mjcf.cost import Term
from riskdr_mjcf.kinematics import Kinematics

Array = jax.Array


def error_specs(terms: Sequence[Term]) -> tuple[ErrorSpec, ...]:
    """The declared errors, in term order (unit and description default to the term's)."""
    out = []
    for t in terms:
        d = t.spec.error_decl
        if d is None:
            continue
        out.append(ErrorSpec(d.name, d.unit if d.unit is not None else t.unit, goal=d.goal,
                             description=d.description or t.what))
    return tuple(out)


def make_errors(kin: Kinematics, terms: Sequence[Term]
                ) -> Callable[[Array, Array], dict[str, Array]]:
    """``errors(qpos, qvel) -> {name: ()}`` of the terms named as errors."""
    named = [(t.spec.error_decl.name, t) for t in terms if t.spec.error_decl is not None]
    frames = tuple(dict.fromkeys(f for _, t in named for f in t.frames))
    moving = tuple(dict.fromkeys(f for _, t in named for f in t.moving))

    def errors(qpos: Array, qvel: Array) -> dict[str, Array]:
        poses = kin.poses(qpos, frames)
        vels = kin.velocities(qpos, qvel, moving) if moving else {}
        return {name: t.size(poses, vels, qpos, qvel) for name, t in named}

    return errors


def make_failed(bounds: Mapping[str, float]) -> Callable[[dict[str, Array]], Array] | None:
    """``failed(errors) -> bool ()``: some error of ``bounds`` above its bound (None: no
    failure region). A non-finite error counts as above."""
    if not bounds:
        return None
    items = tuple((name, float(b)) for name, b in bounds.items())

    def failed(errors: dict[str, Array]) -> Array:
        out = None
        for name, bound in items:
            e = jnp.asarray(errors[name])
            above = ~(e <= bound)
            out = above if out is None else out | above
        return out

    return failed


__all__ = ["error_specs", "make_errors", "make_failed"]
