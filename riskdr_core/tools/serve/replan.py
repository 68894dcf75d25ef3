"""The replanning side of ``riskdr serve``: the run's planner from any state, in a thread.

:class:`ServedPlanner` is the planner of one resolved run config, replanning from whatever
state it is given with the one replan loop, :meth:`~riskdr_core.spc.planner.Planner.step`:
a jittable backend's rollout (``Planner.evaluator``) in one jitted function, a host
backend's through :func:`~riskdr_core.episode.host.host_plan_step`; the carry key follows
:func:`~riskdr_core.spc.planner.replan_keys`, the one key schedule. Between two replans the
tape is time-shifted by the time between their states' timestamps
(:meth:`~riskdr_core.spc.planner.Planner.shift`, with the algorithm's ``warm_start``), where
the lock-step episode shifts by one ``replan_period``: fed states exactly one period apart,
the server plans the lock-step episode's tapes.

The planner's ``R`` domains, the tape's initial value and the key come from the run's seed
through the episode's seed tree (:func:`~riskdr_core.episode.core.seed_setup`), as in
``riskdr run``; the true model is the plant, not riskdr's.

:class:`ReplanLoop` replans every ``period`` seconds from the board's latest state (at once
after an overrun) and publishes each plan to the :class:`~riskdr_core.tools.serve.core.PlanBoard`;
it never waits on a client.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.episode.host import host_plan_step, host_stages
from riskdr_core.spc import spline
from riskdr_core.spc.planner import Planner, replan_keys
from riskdr_core.tools.serve.core import PlanBoard, StateSample


class Replanner(Protocol):
    """What the loop replans with: ``replan(qpos (nq,), qvel (nv,), shift) -> (knots (n,
    nu), nonfinite tapes)``; ``shift`` (seconds since the previous replan's state, None for
    the first replan) time-shifts the previous tape first."""

    def replan(self, qpos: np.ndarray, qvel: np.ndarray, shift: float | None
               ) -> tuple[np.ndarray, int]: ...


def _jitted_step(planner: Planner) -> Callable[..., Any]:
    """One replan of a jittable backend: the key schedule, then ``Planner.step`` with the
    backend's rollout as its evaluate stage."""
    iterations = planner.spec.iterations

    def plan(state: Any, params: Any, models: Any, qpos: jax.Array, qvel: jax.Array,
             key: jax.Array) -> tuple[Any, jax.Array, jax.Array]:
        key, keys = replan_keys(key, iterations)
        evaluate = planner.evaluator(models, qpos, qvel, params)
        state, info = planner.step(state, params, evaluate, keys)
        return state, key, info.nonfinite

    return jax.jit(plan)


class ServedPlanner:
    """The planner of a :class:`~riskdr_core.experiment.resolve.ResolvedRun`, replanning from
    any state (:class:`Replanner`). Not thread-safe: one loop calls it."""

    def __init__(self, run: Any) -> None:
        from riskdr_core.experiment.build import build_episode

        episode = self.episode = build_episode(run)  # the lock-step episode of the run
        self.run = run
        self.planner: Planner = episode.planner
        self.params = self.planner.default_params()
        setup = episode.setup(jax.random.PRNGKey(run.config.seed))
        self.models = episode.domain_models(setup)
        self.initial_state = (np.asarray(setup.qpos0, np.float64),
                              np.asarray(setup.qvel0, np.float64))
        self.state = self.planner.init(self.params)
        self.key = setup.plan_key
        self.jittable = bool(self.planner.rollout.jittable)
        if self.jittable:
            self._step = _jitted_step(self.planner)
        else:
            self._keys = host_stages(self.planner)["keys"]
        model = run.planner_model
        self.nq, self.nv, self.nu = int(model.nq), int(model.nv), int(model.nu)

    @property
    def knot_times(self) -> np.ndarray:
        """``(n,)`` seconds after a plan's state time."""
        s = self.planner.spec
        return spline.knot_times(s.num_knots, s.horizon, s.interpolation)

    def replan(self, qpos: np.ndarray, qvel: np.ndarray, shift: float | None
               ) -> tuple[np.ndarray, int]:
        """One replan from ``(qpos, qvel)``; the new tape's knots ``(n, nu)`` (not clipped:
        clip after interpolating, as the episode does) and its non-finite tape count."""
        state = self.state
        if shift is not None:
            state = self.planner.shift(state, float(shift), self.params)
        if self.jittable:
            q = jnp.asarray(qpos, jnp.float32)
            v = jnp.asarray(qvel, jnp.float32)
            state, key, nonfinite = self._step(state, self.params, self.models, q, v,
                                               self.key)
        else:
            key, keys = self._keys(self.key)
            state, info = host_plan_step(self.planner, state, self.params, self.models,
                                         np.asarray(qpos, np.float64),
                                         np.asarray(qvel, np.float64), keys)
            nonfinite = info.nonfinite
        knots = np.asarray(state.mean, np.float64)  # waits for the replan to finish
        self.state, self.key = state, key
        return knots, int(nonfinite)

    def warm_up(self) -> float:
        """Compile: one replan from the seed's initial state, then forget it (the plan
        state and the key are as before). Returns the seconds it took."""
        t0 = time.perf_counter()
        state, key = self.state, self.key
        try:
            self.replan(*self.initial_state, shift=None)
            self.replan(*self.initial_state, shift=self.planner.spec.dt)  # the shift too
        finally:
            self.state, self.key = state, key
        return time.perf_counter() - t0


class ReplanLoop:
    """Replan every ``period`` seconds from ``board``'s latest state in a daemon thread.

    Args:
      planner: a :class:`Replanner`.
      board: where states come from and plans go to.
      period: target seconds between replan starts (after an overrun the next replan
        starts at once; missed periods are not made up).
      log: one line per call (replan failures).
    """

    def __init__(self, planner: Replanner, board: PlanBoard, period: float,
                 log: Callable[[str], None] = print) -> None:
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        self.planner, self.board, self.period, self.log = planner, board, period, log
        self.replans = self.failures = self.overruns = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="riskdr-replan", daemon=True)

    def start(self) -> ReplanLoop:
        self._thread.start()
        return self

    def stop(self, timeout: float = 30.0) -> bool:
        """Stop after the replan in progress; whether the thread ended within ``timeout``."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        clock = self.board.clock
        prev: StateSample | None = None
        last_error = ""
        due = clock()
        while not self._stop.is_set():
            state = self.board.wait_state(0.1)
            if state is None:
                due = clock()
                continue
            if prev is None:
                shift = None
            else:  # a new writer lease may restart the clock: no shift then
                same = state.epoch == prev.epoch
                shift = max(0.0, state.time - prev.time) if same else 0.0
            t0 = clock()
            try:
                knots, nonfinite = self.planner.replan(state.qpos, state.qvel, shift)
            except Exception as exc:  # a bad state or a plugin's error: keep the last plan
                self.failures += 1
                msg = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
                if msg != last_error:
                    self.log(f"replan failed ({msg}); the last plan stays")
                    last_error = msg
            else:
                self.board.publish(knots, state, clock() - t0, nonfinite)
                self.replans += 1
                prev, last_error = state, ""
            due += self.period
            now = clock()
            if due < now:
                self.overruns += 1
                due = now
            self._stop.wait(due - now)
