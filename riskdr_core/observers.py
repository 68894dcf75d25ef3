"""What the planner sees of the plant: the :class:`Observer` protocol (``riskdr.observers``).

A realtime episode (``episode.mode = "realtime"``) passes the plant's state through the
observers of ``episode.observers``, in order, after every plant step; the planner replans
from the latest observation and never reads the plant's state itself. The built-ins are
``gaussian`` (additive noise) and ``delay`` (the state of a fixed time ago).

Observers run on the host, on float64 NumPy arrays, at the plant's rate. Their state is a
value: ``observe`` returns a new one and never mutates its input, so an episode's carry
stays a value.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class ObserverInitFn(Protocol):
    """``init(seed, t, qpos (nq,), qvel (nv,)) -> state`` at the episode's start.

    ``seed``: an integer fixed by the trial seed (for the observer's own noise).
    """

    def __call__(self, seed: int, t: float, qpos: np.ndarray, qvel: np.ndarray) -> Any: ...


class ObserveFn(Protocol):
    """``observe(state, t, qpos (nq,), qvel (nv,)) -> (state, qpos_obs (nq,), qvel_obs
    (nv,))``: the observation at plant time ``t`` [s] of the state it is given."""

    def __call__(self, state: Any, t: float, qpos: np.ndarray, qvel: np.ndarray
                 ) -> tuple[Any, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True, eq=False)
class Observer:
    """A sensor model between the plant and the planner (``riskdr.observers`` group).

    Attributes:
      name: its registered name.
      init: :class:`ObserverInitFn`, called once per episode on the initial state.
      observe: :class:`ObserveFn`, called after every plant step (and once at ``t = 0``,
        right after ``init``).
      summary: one line for ``riskdr list-plugins``.
    """

    name: str
    init: ObserverInitFn
    observe: ObserveFn
    summary: str = ""


def observe_all(observers: tuple[Observer, ...], states: tuple[Any, ...], t: float,
                qpos: np.ndarray, qvel: np.ndarray
                ) -> tuple[tuple[Any, ...], np.ndarray, np.ndarray]:
    """Pass ``(qpos, qvel)`` through ``observers`` in order: ``(states, qpos, qvel)``."""
    out = []
    for obs, state in zip(observers, states, strict=True):
        state, qpos, qvel = obs.observe(state, t, qpos, qvel)
        out.append(state)
    return tuple(out), qpos, qvel


__all__ = ["ObserveFn", "Observer", "ObserverInitFn", "observe_all"]
