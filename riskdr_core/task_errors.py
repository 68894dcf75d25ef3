"""The errors a task declares: :class:`ErrorSpec` and the checks of a declaration.

A task's ``errors(qpos, qvel)`` returns task-space errors by name; ``Task.error_specs``
declares those names with their units, goal bounds and descriptions. Everything the core
reports per error is named after the declaration: the trial metric ``final_<name>_error``
(:mod:`riskdr_core.episode.metrics`), the curve ``<name>_error``, the ``trials.csv``
column, the figure ``fig2b_<name>_error``, the table columns of ``summary.md`` and of the
report. The core names no error itself.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from riskdr_core.errors import PluginLoadError


@dataclass(frozen=True)
class ErrorSpec:
    """One task-space error a task declares (``Task.error_specs``).

    Attributes:
      name: a Python identifier, unique within the task (``"distance"``, ``"angle"``). The
        metrics, tables and figures are named after it: ``final_<name>_error`` in
        ``trials.csv``, the curve ``<name>_error``, the figure ``fig2b_<name>_error``.
      unit: the unit shown in tables and on axes (``"m"``, ``"rad"``; ``""``: none).
      goal: the goal region's bound on this error, if it has one: a positive finite number
        that the error is below in the goal region (:func:`riskdr_core.goal_region` builds
        ``goal_reached`` from the declared bounds). None: the goal does not bound it.
      description: one line on what it measures (shown in ``summary.md`` and reports).

    Raises:
      ValueError: a name that is not an identifier, or a goal that is not a positive
        finite number.
    """

    name: str
    unit: str = ""
    goal: float | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ValueError(f"error name {self.name!r} must be a Python identifier (it names "
                             "columns such as final_<name>_error)")
        goal = self.goal
        if goal is None:
            return
        if not (isinstance(goal, numbers.Real) and not isinstance(goal, bool)
                and math.isfinite(goal) and goal > 0):
            raise ValueError(f"error {self.name!r}: goal {goal!r} must be a positive finite "
                             "number or None")
        object.__setattr__(self, "goal", float(goal))

    @property
    def label(self) -> str:
        """``"<name> error [<unit>]"`` (without brackets when there is no unit)."""
        return f"{self.name} error" + (f" [{self.unit}]" if self.unit else "")

    @property
    def metric(self) -> str:
        """The trial metric of its value at the episode's end: ``final_<name>_error``."""
        return f"final_{self.name}_error"

    @property
    def curve(self) -> str:
        """The per-replan curve of a study cell and a run's trajectory: ``<name>_error``."""
        return f"{self.name}_error"

    def as_dict(self) -> dict[str, Any]:
        """Its fields as JSON-ready values (as study cell files store it)."""
        return {"name": self.name, "unit": self.unit, "goal": self.goal,
                "description": self.description}


def declared_specs(task: str, specs: Any) -> tuple[ErrorSpec, ...]:
    """A task's ``error_specs`` as a tuple (one :class:`ErrorSpec` alone is allowed).

    Raises:
      PluginLoadError: none declared, not :class:`ErrorSpec` records, or a name declared
        twice (one line, naming the task).
    """
    if isinstance(specs, ErrorSpec):
        specs = (specs,)
    specs = tuple(specs) if isinstance(specs, list | tuple) else specs
    if not isinstance(specs, tuple) or not all(isinstance(s, ErrorSpec) for s in specs):
        raise PluginLoadError(f"task {task!r}: error_specs must be a tuple of "
                              f"riskdr_core.ErrorSpec, got {specs!r}")
    if not specs:
        raise PluginLoadError(
            f"task {task!r} declares no errors: give Task(error_specs=(ErrorSpec('distance', "
            "'m', goal=0.02), ...)) with the names its errors() returns (riskdr 0.3: the "
            "metrics are named after the task's declared errors)")
    names = [s.name for s in specs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise PluginLoadError(f"task {task!r} declares the error {twice[0]!r} twice")
    return specs


def inferred_specs(task: str, initial_state: Any, errors: Any) -> tuple[ErrorSpec, ...]:
    """The declaration of a task written for riskdr 0.2, which declared no errors: one
    :class:`ErrorSpec` (no unit, no goal bound) per name its ``errors`` returns at the zero
    state, in its order, with a DeprecationWarning.

    Raises:
      PluginLoadError: the names cannot be found that way (as :func:`declared_specs`).
    """
    import warnings

    import jax

    try:  # the shapes from eval_shape, the names in errors()' own order from one call
        qpos, qvel = jax.eval_shape(initial_state, jax.random.PRNGKey(0))
        names = list(errors(jax.numpy.zeros(qpos.shape, qpos.dtype),
                            jax.numpy.zeros(qvel.shape, qvel.dtype)))
    except Exception:  # any failure: the task must declare them
        return declared_specs(task, ())
    if not names or not all(isinstance(n, str) and n.isidentifier() for n in names):
        return declared_specs(task, ())
    warnings.warn(f"task {task!r} declares no error_specs: using {', '.join(names)} from "
                  "its errors(), without units or goal bounds; declare them with "
                  "Task(error_specs=(riskdr_core.ErrorSpec(name, unit, goal), ...)) "
                  "(riskdr 0.3)", DeprecationWarning, stacklevel=4)
    return tuple(ErrorSpec(n) for n in names)


def check_errors(task: str, declared: Sequence[str], errors: Any) -> None:
    """Check what a task's ``errors(qpos, qvel)`` returned (values, or shapes from
    ``jax.eval_shape``): exactly the ``declared`` names, each a scalar.

    Raises:
      PluginLoadError: one line naming the task, what it returned and what it declares.
    """
    if not isinstance(errors, Mapping):
        raise PluginLoadError(f"task {task!r}: errors() must return a dict of scalars, got "
                              f"a {type(errors).__name__}")
    got = sorted(errors)
    if got != sorted(declared):
        raise PluginLoadError(f"task {task!r}: errors() returns "
                              f"{', '.join(map(repr, got)) or 'nothing'} but the task "
                              f"declares {', '.join(map(repr, declared))} (error_specs)")
    for k in declared:
        shape = tuple(np.shape(errors[k]))
        if shape != ():
            raise PluginLoadError(f"task {task!r}: errors()[{k!r}] must be a scalar, got "
                                  f"shape {shape}")


__all__ = ["ErrorSpec", "check_errors", "declared_specs", "inferred_specs"]
