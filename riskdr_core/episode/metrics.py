"""Episode metrics, computed on the executed closed-loop trajectory (never on predictions).

Per trial:

* ``time_avg_cost``: mean over all executed steps of the running cost (Table II) on the true
  model: the paper's "time-averaged total cost";
* ``final_position_error`` [m], ``final_orientation_error`` [rad]: at the episode's end;
* ``time_to_goal`` [s]: the first replan time at which the task's goal region is reached
  (``task.goal_reached``; Push-T: block within 2 cm and 0.1 rad of the goal), ``NaN`` if never
  (or if the trial failed or diverged);
* ``success``: whether the goal region was reached at all (and the trial neither failed
  nor diverged);
* ``failed``: whether the errors entered the task's failure region (``task.failed``, e.g.
  a cube dropped out of the hand) at any replan or at the end; always False for a task
  without a failure test. A failed trial is never a success and has no ``time_to_goal``;
  its costs and errors stay;
* ``nonfinite_rollouts``: non-finite planner rollouts over the episode (diagnostics);
* ``diverged``: whether the true model's physics diverged (a non-finite executed state, or
  MuJoCo's instability warnings and resets). A diverged trial is never a success, and its
  ``time_avg_cost``, final errors and ``time_to_goal`` are NaN;
* ``planning_ms``: wall time per replan (amortized over seeds when seeds run batched).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from riskdr_core.episode.core import EpisodeResult
from riskdr_core.protocols import Task


def curves(result: EpisodeResult) -> dict[str, np.ndarray]:
    """Per-replan curves with shape ``(S, N)``: cost, position and orientation error."""
    r = result.records
    return {"cost": np.asarray(r.cost), "position_error": np.asarray(r.position_error),
            "orientation_error": np.asarray(r.orientation_error)}


def failed_trials(task: Task, position_error: Any, orientation_error: Any,
                  final_position_error: Any, final_orientation_error: Any) -> np.ndarray:
    """Which trials met ``task.failed`` at some replan or at the end: ``(S,)`` bool.

    Args:
      task: the task (one without a failure test fails no trial).
      position_error, orientation_error: per-replan errors ``(S, N)``.
      final_position_error, final_orientation_error: the errors at the end ``(S,)``.
    """
    pos = np.asarray(position_error)
    test = getattr(task, "failed", None)  # a Task without the field has no failure test
    if test is None:
        return np.zeros(pos.shape[0], bool)
    fail = jax.vmap(lambda p, o: test({"position": p, "orientation": o}))
    return (np.asarray(jax.vmap(fail)(pos, np.asarray(orientation_error)), bool).any(axis=1)
            | np.asarray(fail(np.asarray(final_position_error),
                              np.asarray(final_orientation_error)), bool))


def trial_metrics(result: EpisodeResult, task: Task, replan_period: float,
                  planning_ms: float | np.ndarray = float("nan")) -> list[dict[str, Any]]:
    """One dict of metrics per seed (see the module docstring)."""
    r = result.records
    cost = np.asarray(r.cost)
    pos = np.asarray(r.position_error)
    ori = np.asarray(r.orientation_error)
    reached = np.asarray(jax.vmap(jax.vmap(
        lambda p, o: task.goal_reached({"position": p, "orientation": o})))(pos, ori), bool)
    final_p = np.asarray(result.final_position_error)
    final_o = np.asarray(result.final_orientation_error)
    failed = failed_trials(task, pos, ori, final_p, final_o)
    nonfinite = np.asarray(r.nonfinite).sum(axis=1)
    diverged = np.broadcast_to(np.asarray(r.diverged, bool), cost.shape).any(axis=1)
    planning = np.broadcast_to(np.asarray(planning_ms, float), (cost.shape[0],))
    out = []
    for s in range(cost.shape[0]):
        hit = np.flatnonzero(reached[s])
        nan = float("nan")
        bad = bool(diverged[s])
        out.append({
            "time_avg_cost": nan if bad else float(cost[s].mean()),
            "final_position_error": nan if bad else float(final_p[s]),
            "final_orientation_error": nan if bad else float(final_o[s]),
            "time_to_goal": (float(hit[0] * replan_period)
                             if hit.size and not bad and not failed[s] else nan),
            "success": bool(hit.size) and not bad and not bool(failed[s]),
            "failed": bool(failed[s]),
            "nonfinite_rollouts": int(nonfinite[s]),
            "diverged": bad,
            "planning_ms": float(planning[s]),
        })
    return out


def mean_se(values: Any) -> tuple[float, float]:
    """Mean and standard error (ddof = 1) of finite values; ``se = 0`` for one value."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), 0.0
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(v.size))
