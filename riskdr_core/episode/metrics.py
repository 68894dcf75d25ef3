"""Episode metrics, computed on the executed closed-loop trajectory (never on predictions).

Per trial:

* ``time_avg_cost``: mean over all executed steps of the running cost (Table II) on the true
  model: the paper's "time-averaged total cost";
* ``final_<name>_error``: each error the task declares (``Task.error_specs``, in their
  order; in its unit) at the episode's end;
* ``time_to_goal`` [s]: the first replan time at which the task's goal region is reached
  (``task.goal_reached``, given every declared error), ``NaN`` if never
  (or if the trial failed or diverged);
* ``success``: whether the goal region was reached at all (and the trial neither failed
  nor diverged);
* ``failed``: whether the errors entered the task's failure region (``task.failed``, e.g.
  a cube dropped out of the hand) at any replan or at the end; always False for a task
  without a failure test. A failed trial is never a success and has no ``time_to_goal``;
  its costs and errors stay;
* ``nonfinite_rollouts``: planner rollouts (tape × domain) with a non-finite total cost,
  over the episode's replans and SPC iterations (diagnostics: unstable physics in the
  planner's domains);
* ``nonfinite_scores``: tapes whose risk score was non-finite, over the same replans and
  iterations. Such a tape ranks last and is never chosen; where every tape's score is
  non-finite the planner keeps its nominal tape. Scores non-finite while the rollouts are
  finite point at the risk operator (:func:`nonfinite_warning`);
* ``diverged``: whether the true model's physics diverged (a non-finite executed state, or
  MuJoCo's instability warnings and resets). A diverged trial is never a success, and its
  ``time_avg_cost``, final errors and ``time_to_goal`` are NaN;
* ``planning_ms``: wall time per replan (amortized over seeds when seeds run batched).

Realtime episodes (``episode.mode = "realtime"``) add :data:`REALTIME_METRICS`:

* ``replan_hz``: replans started per simulated second (the achieved replan rate; at most
  ``1 / replan_period``);
* ``latency_ms_median``, ``latency_ms_p95``, ``latency_ms_max``: the replans' latencies
  (measured or simulated);
* ``missed_deadlines``: replans that had not finished by the next tick (latency above
  ``replan_period``); the tick after each starts no replan.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np

from riskdr_core.episode.core import EpisodeResult
from riskdr_core.protocols import Task

REALTIME_METRICS = ("replan_hz", "latency_ms_median", "latency_ms_p95", "latency_ms_max",
                    "missed_deadlines")
"""The trial metrics of a realtime episode's timing (see the module docstring)."""


def is_realtime(result: EpisodeResult) -> bool:
    """Whether ``result`` comes from a realtime episode (it records replan latencies)."""
    lat = np.asarray(result.records.latency, float)
    return bool(np.isfinite(lat).any())


def realtime_metrics(latency: Any, replan_period: float) -> dict[str, float]:
    """:data:`REALTIME_METRICS` of one trial from its per-tick latencies ``(N,)`` [s]
    (NaN where no replan started)."""
    lat = np.asarray(latency, float)
    done = lat[np.isfinite(lat)]
    nan = float("nan")
    ms = done * 1e3
    return {"replan_hz": float(done.size / (lat.size * replan_period)),
            "latency_ms_median": float(np.median(ms)) if done.size else nan,
            "latency_ms_p95": float(np.percentile(ms, 95)) if done.size else nan,
            "latency_ms_max": float(ms.max()) if done.size else nan,
            "missed_deadlines": int((done > replan_period * (1 + 1e-9)).sum())}


def error_order(result: EpisodeResult, task: Task | None = None) -> tuple[str, ...]:
    """The error names of a result: the task's declared order, else the result's own."""
    if task is not None:
        return task.error_names
    return tuple(result.final_errors)


def curves(result: EpisodeResult, task: Task | None = None) -> dict[str, np.ndarray]:
    """Per-replan curves with shape ``(S, N)``: ``cost``, then ``<name>_error`` for each of
    the task's declared errors (in their order; without ``task``, the result's)."""
    r = result.records
    out = {"cost": np.asarray(r.cost)}
    for name in error_order(result, task):
        out[f"{name}_error"] = np.asarray(r.errors[name])
    return out


def failed_trials(task: Task, errors: Mapping[str, Any], final_errors: Mapping[str, Any]
                  ) -> np.ndarray:
    """Which trials met ``task.failed`` at some replan or at the end: ``(S,)`` bool.

    Args:
      task: the task (one without a failure test fails no trial).
      errors: per-replan errors, name -> ``(S, N)``, every error the task declares.
      final_errors: the errors at the end, name -> ``(S,)``.
    """
    errors = {k: np.asarray(v) for k, v in errors.items()}
    S = next(iter(errors.values())).shape[0]
    test = task.failed
    if test is None:
        return np.zeros(S, bool)
    fail = jax.vmap(test)
    final = {k: np.asarray(v) for k, v in final_errors.items()}
    return (np.asarray(jax.vmap(fail)(errors), bool).any(axis=1)
            | np.asarray(fail(final), bool))


def trial_metrics(result: EpisodeResult, task: Task, replan_period: float,
                  planning_ms: float | np.ndarray = float("nan")) -> list[dict[str, Any]]:
    """One dict of metrics per seed (see the module docstring)."""
    r = result.records
    cost = np.asarray(r.cost)
    names = error_order(result, task)
    errors = {k: np.asarray(r.errors[k]) for k in names}
    reached = np.asarray(jax.vmap(jax.vmap(task.goal_reached))(errors), bool)
    final = {k: np.asarray(result.final_errors[k]) for k in names}
    failed = failed_trials(task, errors, final)
    nonfinite = np.asarray(r.nonfinite).sum(axis=1)
    bad_costs = np.broadcast_to(np.asarray(r.nonfinite_costs), cost.shape).sum(axis=1)
    diverged = np.broadcast_to(np.asarray(r.diverged, bool), cost.shape).any(axis=1)
    planning = np.broadcast_to(np.asarray(planning_ms, float), (cost.shape[0],))
    realtime = is_realtime(result)
    out = []
    for s in range(cost.shape[0]):
        hit = np.flatnonzero(reached[s])
        nan = float("nan")
        bad = bool(diverged[s])
        row: dict[str, Any] = {"time_avg_cost": nan if bad else float(cost[s].mean())}
        for k in names:
            row[f"final_{k}_error"] = nan if bad else float(final[k][s])
        row.update({
            "time_to_goal": (float(hit[0] * replan_period)
                             if hit.size and not bad and not failed[s] else nan),
            "success": bool(hit.size) and not bad and not bool(failed[s]),
            "failed": bool(failed[s]),
            "nonfinite_rollouts": int(bad_costs[s]),
            "nonfinite_scores": int(nonfinite[s]),
            "diverged": bad,
            "planning_ms": float(planning[s]),
        })
        if realtime:
            row.update(realtime_metrics(np.asarray(r.latency, float)[s], replan_period))
        out.append(row)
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


NONFINITE_WARNING = 0.5
"""Share of the planner's scores that may be non-finite before :func:`nonfinite_warning`
warns."""


def nonfinite_warning(trials: Sequence[Mapping[str, Any]], samples: int, iterations: int,
                      replans: int, domains: int, risk: str) -> str | None:
    """A one-line warning when more than :data:`NONFINITE_WARNING` of the planner's scores
    were non-finite in ``trials`` (each with ``nonfinite_scores`` and
    ``nonfinite_rollouts``; ``replans × iterations × samples`` scores per trial), else None.

    It names the cause: more non-finite scores than non-finite rollouts means the risk
    operator ``risk`` returned non-finite scores for tapes whose costs were all finite.
    """
    scores = sum(int(t.get("nonfinite_scores", 0)) for t in trials)
    total = len(trials) * replans * iterations * samples
    if total == 0 or scores <= NONFINITE_WARNING * total:
        return None
    rollouts = sum(int(t.get("nonfinite_rollouts", 0)) for t in trials)
    cause = (f"the risk operator {risk!r} returned non-finite scores for tapes whose rollout "
             "costs were all finite" if scores > rollouts else
             f"{rollouts} of {total * max(domains, 1)} planner rollouts had a non-finite cost "
             "(unstable physics in the planner's domains)")
    return (f"warning: {scores} of {total} planner scores ({scores / total:.0%}) were "
            f"non-finite: {cause}; a tape with a non-finite score is never chosen, and "
            "while every score is non-finite the planner keeps its nominal tape")
