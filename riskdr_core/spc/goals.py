"""Goal regions of tasks: a goal test built from bounds on the task-space errors.

A task's ``errors(qpos, qvel)`` returns the errors it declares (``Task.error_specs``); its
``goal_reached(errors)`` says whether a state is in the goal region. :func:`goal_region`
builds the common one, "every bounded error below its bound", from the declared errors'
``goal`` bounds or from keyword tolerances::

    ERRORS = (rd.ErrorSpec("distance", "m", goal=0.02), rd.ErrorSpec("angle", "rad", goal=0.1))
    goal_reached = rd.goal_region(*ERRORS)        # or rd.goal_region(distance=0.02, angle=0.1)
    goal_reached({"distance": jnp.asarray(0.01), "angle": jnp.asarray(0.3)})  # False
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from riskdr_core.errors import ConfigError
from riskdr_core.protocols import ErrorSpec

Array = jax.Array


def goal_region(*specs: ErrorSpec, **tolerances: float
                ) -> Callable[[Mapping[str, Array]], Array]:
    """``goal_reached(errors) -> bool``: every bounded error strictly below its bound.

    Args:
      *specs: declared errors (:class:`~riskdr_core.ErrorSpec`); each with a ``goal`` is
        bounded by it, those without one are not tested.
      **tolerances: more bounds, error name -> tolerance (a positive finite number), e.g.
        ``distance=0.02, angle=0.1``; a name given both ways takes the keyword's.
        Errors not named are not tested.

    Returns:
      ``goal_reached(errors: dict[str, ()]) -> bool ()``, pure and jittable. Errors of any
      common shape broadcast: ``(S,)`` errors give a ``(S,)`` answer. A non-finite error is
      never below its tolerance, so a diverged state is never in the goal region. The
      tolerances are static (closed over), as the task's config fixes them.

    Raises:
      ConfigError: no bound at all, or one that is not a positive finite number (names it).
    """
    bounds = {s.name: s.goal for s in specs if s.goal is not None}
    tolerances = {**bounds, **tolerances}
    if not tolerances:
        raise ConfigError("goal_region needs at least one bound: an ErrorSpec with a goal or "
                          "a tolerance, e.g. distance=0.02")
    tol: dict[str, float] = {}
    for name, value in tolerances.items():
        ok = (isinstance(value, numbers.Real) and not isinstance(value, bool)
              and math.isfinite(value) and value > 0)
        if not ok:
            raise ConfigError(f"goal tolerance {name}={value!r}: must be a positive finite "
                              "number")
        tol[name] = float(value)

    def goal_reached(errors: Mapping[str, Array]) -> Array:
        missing = [name for name in tol if name not in errors]
        if missing:
            raise KeyError(f"goal_reached: errors have no {missing[0]!r} (they have "
                           f"{', '.join(sorted(errors)) or 'none'})")
        inside = None
        for name, bound in tol.items():
            below = jnp.asarray(errors[name]) < bound
            inside = below if inside is None else inside & below
        return inside

    return goal_reached
