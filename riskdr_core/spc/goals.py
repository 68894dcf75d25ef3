"""Goal regions of tasks: a goal test built from tolerances on the task-space errors.

A task's ``errors(qpos, qvel)`` returns named error sizes (at least ``position`` and
``orientation``); its ``goal_reached(errors)`` says whether a state is in the goal region.
:func:`goal_region` builds the common one, "every named error below its tolerance"::

    goal_reached = rd.goal_region(position=0.02, orientation=0.1)
    goal_reached({"position": jnp.asarray(0.01), "orientation": jnp.asarray(0.3)})  # False
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from riskdr_core.errors import ConfigError

Array = jax.Array


def goal_region(**tolerances: float) -> Callable[[Mapping[str, Array]], Array]:
    """``goal_reached(errors) -> bool``: every named error strictly below its tolerance.

    Args:
      **tolerances: error name -> tolerance (a positive finite number), e.g.
        ``position=0.02, orientation=0.1``. Errors not named are not tested.

    Returns:
      ``goal_reached(errors: dict[str, ()]) -> bool ()``, pure and jittable. Errors of any
      common shape broadcast: ``(S,)`` errors give a ``(S,)`` answer. A non-finite error is
      never below its tolerance, so a diverged state is never in the goal region. The
      tolerances are static (closed over), as the task's config fixes them.

    Raises:
      ConfigError: no tolerance, or one that is not a positive finite number (names it).
    """
    if not tolerances:
        raise ConfigError("goal_region needs at least one tolerance, e.g. position=0.02")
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
