"""Realtime episodes: the plant runs on while the planner computes (``episode.mode =
"realtime"``).

The timing model (``docs/robot.md#real-time-episodes``), per seed, on a simulated plant whose
clock is the true model's (native MuJoCo at ``exec_dt``, whatever the planner's backend):

* the controller ticks every ``replan_period`` (tick ``i`` at ``t_i = i P``). At a tick
  where the planner is free, a replan starts from the latest *observation* (the plant's
  state through ``episode.observers``; the planner never reads the plant's state itself),
  warm-started as in lock-step;
* the replan takes a latency ``L``: the measured wall time of the planner's call
  (``episode.latency = "measured"``, compilation excluded) or a simulated one (a number of
  seconds, plus a uniform draw from ``[0, latency_jitter]`` seeded by the trial seed);
* meanwhile the plant advances with the last finished plan, evaluated at the current time
  (a plan made from the observation at ``t_s`` gives ``u(t) = tape(t - t_s)``). The new
  plan takes over at the first plant step at or after ``t_i + L``;
* a replan that has not finished by the next tick misses its deadline: the planner is busy
  at that tick, which starts no replan (its warm start is shifted by one more period).

With ``latency = 0`` and no observers this is the lock-step episode, to the bit on the
``mujoco`` backend (a test). Records are per tick, as in lock-step (``StepRecord`` with
``latency`` and ``replanned``); :func:`riskdr_core.episode.metrics.trial_metrics` adds the
achieved replan rate, the latency distribution and the missed deadlines.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.episode.core import (
    EpisodeResult,
    EpisodeSpec,
    SeedSetup,
    StepRecord,
    execution_grid,
    final_errors,
    theta_fields,
)
from riskdr_core.episode.host import HostLoop, host_plan_step, host_stages, period_fns
from riskdr_core.episode.plant import initial_state, run_period, split_state
from riskdr_core.observers import Observer, observe_all
from riskdr_core.protocols import DomainSampler, SPCState
from riskdr_core.spc import spline
from riskdr_core.spc.planner import Planner, PlannerParams


@dataclass(frozen=True)
class Timing:
    """How long a replan takes: ``latency`` seconds (None: the measured wall time) plus a
    uniform draw from ``[0, jitter]``."""

    latency: float | None = None
    jitter: float = 0.0

    def simulated(self, seed: int, tick: int) -> float:
        """The simulated latency of the replan started at ``tick`` (seeded)."""
        extra = 0.0
        if self.jitter:
            extra = float(np.random.default_rng((seed, tick)).uniform(0.0, self.jitter))
        return float(self.latency or 0.0) + extra


class Plan(NamedTuple):
    """A finished (or pending) plan: its tape, the tick of its observation, the plant step
    from which it applies, and its controls over its own first period (or None)."""

    mean: Any  # (n, nu)
    tick: int
    ready: int
    u0: Any  # (E, nu) or None


class RealtimeCarry(NamedTuple):
    """The state of a realtime episode between ticks (a value)."""

    data: np.ndarray  # the plant's mjSTATE_INTEGRATION vector
    state: SPCState  # the warm start of the next replan (aimed at the next tick)
    key: jax.Array
    tick: int
    active: Plan
    pending: Plan | None
    obs: tuple[Any, np.ndarray, np.ndarray]  # observer states, observed qpos, qvel
    last: tuple[Any, Any]  # the latest replan's best score and its info


@dataclass(frozen=True, eq=False)
class RealtimeEpisode(HostLoop):
    """A realtime closed-loop episode, for any backend. Build with
    :func:`make_realtime_episode` (or :func:`riskdr_core.build_episode` with
    ``episode.mode = "realtime"``). The plant is ``exec_model`` (native MuJoCo, with the
    plant's options); the seed tree, the domain and true models and the state vector are
    :class:`~riskdr_core.episode.host.HostLoop`'s."""

    timing: Timing = Timing()
    observers: tuple[Observer, ...] = ()

    # ------------------------------------------------------------------ helpers
    @property
    def _fns(self) -> dict[str, Any]:
        fns = self._cache.get("fns")
        if fns is None:
            planner, period = self.planner, self.spec.replan_period

            def ctrl(mean: jax.Array, b: jax.Array) -> jax.Array:
                return jnp.clip(b @ mean, planner.ctrl_low, planner.ctrl_high)

            def errors(qpos: jax.Array, qvel: jax.Array) -> Any:
                return planner.task.errors(qpos, qvel)

            fns = {**period_fns(planner, self.exec_grid, period),
                   "keys": host_stages(planner)["keys"],  # replan_keys, jitted
                   "shift": jax.jit(lambda s, p: planner.shift(s, period, p)),
                   "ctrl": jax.jit(ctrl), "errors": jax.jit(errors)}
            if planner.rollout.jittable:
                def plan(state: SPCState, params: PlannerParams, models: Any, qpos: Any,
                         qvel: Any, keys: jax.Array) -> Any:
                    evaluate = planner.evaluator(models, qpos, qvel, params)
                    return planner.step(state, params, evaluate, keys)

                fns["plan"] = jax.jit(plan)
            self._cache["fns"] = fns
        return fns

    def _plan(self, state: SPCState, params: PlannerParams, models: Any, qpos: np.ndarray,
              qvel: np.ndarray, keys: jax.Array) -> tuple[SPCState, Any]:
        if self.planner.rollout.jittable:
            return self._fns["plan"](state, params, models, jnp.asarray(qpos, jnp.float32),
                                     jnp.asarray(qvel, jnp.float32), keys)
        return host_plan_step(self.planner, state, params, models, qpos, qvel, keys)

    def _basis(self, k: int) -> jax.Array:
        """The tape on the plant steps of the period ``k`` periods after its start."""
        memo = self._cache.setdefault("basis", {})
        if k not in memo:
            p, e = self.planner.spec, self.spec
            times = k * e.replan_period + np.arange(e.exec_steps) * e.exec_dt
            memo[k] = jnp.asarray(spline.basis(p.num_knots, p.horizon, p.interpolation,
                                               times).astype(np.float32))
        return memo[k]

    def _controls(self, plan: Plan, tick: int) -> np.ndarray:
        """A plan's controls over tick ``tick``'s period: ``(E, nu)`` float32."""
        if tick == plan.tick and plan.u0 is not None:
            return np.asarray(plan.u0)
        return np.asarray(self._fns["ctrl"](plan.mean, self._basis(tick - plan.tick)))

    def _seed_int(self, key: Any) -> int:
        k = np.asarray(key, np.uint64).ravel()
        return int(k[0]) << 32 | int(k[-1])

    # ------------------------------------------------------------------ one tick
    def init_carry(self, setup: SeedSetup, params: PlannerParams) -> RealtimeCarry:
        data = initial_state(self.exec_model, setup.qpos0, setup.qvel0)
        state = self.planner.init(params)
        q, v = (np.array(x) for x in split_state(self.exec_model, data))
        seed = self._seed_int(setup.plan_key)
        states = tuple(o.init(seed, 0.0, q, v) for o in self.observers)
        states, q, v = observe_all(self.observers, states, 0.0, q, v)
        if self.timing.latency is None and not self._cache.get("warm"):
            # compile the planner's call before any latency is measured
            _, keys = self._fns["keys"](setup.plan_key)
            out = self._plan(state, params, self.domain_models(setup), q, v, keys)
            jax.block_until_ready(self._fns["post"](*out, jnp.asarray(q, jnp.float32),
                                                    jnp.asarray(v, jnp.float32), params))
            self._cache["warm"] = True
        nominal = Plan(mean=state.mean, tick=0, ready=0, u0=None)
        last = (jnp.asarray(jnp.inf, jnp.float32), None)
        return RealtimeCarry(data=data, state=state, key=setup.plan_key, tick=0,
                             active=nominal, pending=None, obs=(states, q, v), last=last)

    def chunk(self, carry: RealtimeCarry, params: PlannerParams, setup: SeedSetup
              ) -> tuple[RealtimeCarry, StepRecord]:
        """One controller tick: maybe start a replan, then run the plant for one period."""
        fns, E, tick = self._fns, self.spec.exec_steps, carry.tick
        step0 = tick * E
        qpos64, qvel64 = self._qpos_qvel(carry.data)
        qpos, qvel = jnp.asarray(qpos64, jnp.float32), jnp.asarray(qvel64, jnp.float32)
        active, pending, key, state = carry.active, carry.pending, carry.key, carry.state
        if pending is not None and pending.ready <= step0:
            active, pending = pending, None
        latency = float("nan")
        if pending is None:  # the planner is free: replan from the latest observation
            key, keys = fns["keys"](key)
            _, q_obs, v_obs = carry.obs
            t = time.perf_counter()
            planned, info = self._plan(state, params, self.domain_models(setup), q_obs, v_obs,
                                       keys)
            state, u0, errors, best = fns["post"](planned, info, qpos, qvel, params)
            jax.block_until_ready((state, u0))
            wall = time.perf_counter() - t
            latency = (wall if self.timing.latency is None
                       else self.timing.simulated(self._seed_int(setup.plan_key), tick))
            ready = step0 + math.ceil(latency / self.spec.exec_dt - 1e-6)
            pending = Plan(mean=planned.mean, tick=tick, ready=ready, u0=u0)
            last = (best, info)
            nonfinite, all_nonfinite = info.nonfinite, info.all_nonfinite
            bad_costs = info.nonfinite_costs
        else:  # busy: the warm start moves on by one period
            state = fns["shift"](state, params)
            errors = fns["errors"](qpos, qvel)
            last = carry.last
            nonfinite, all_nonfinite = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
            bad_costs = jnp.zeros((), jnp.int32)
        u = self._controls(active, tick)
        if pending is not None and pending.ready < step0 + E:
            cut = pending.ready - step0
            u = np.concatenate([u[:cut], self._controls(pending, tick)[cut:]])
            active, pending = pending, None
        data, qs, vs, obs, bad = self._execute(setup, carry, u, step0)
        cost = fns["exec_cost"](jnp.asarray(qs, jnp.float32), jnp.asarray(vs, jnp.float32),
                                jnp.asarray(u), params.task)
        record = StepRecord(cost=cost, errors=dict(errors), qpos=qpos,
                            ctrl=jnp.asarray(u[0]), best_score=last[0], nonfinite=nonfinite,
                            all_nonfinite=all_nonfinite, diverged=np.bool_(bad),
                            latency=np.float32(latency),
                            replanned=np.bool_(math.isfinite(latency)),
                            nonfinite_costs=bad_costs)
        return RealtimeCarry(data, state, key, tick + 1, active, pending, obs, last), record

    def _execute(self, setup: SeedSetup, carry: RealtimeCarry, u: np.ndarray, step0: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any, bool]:
        """Step the plant one period with controls ``u (E, nu)``, observing after each
        step: the new state vector, the states before each step, the observation and
        whether the physics diverged."""
        obs = list(carry.obs)
        dt = self.spec.exec_dt

        def observe(t: int, d: Any) -> None:  # after every plant step
            obs[:] = observe_all(self.observers, obs[0], (step0 + t + 1) * dt,
                                 np.array(d.qpos), np.array(d.qvel))

        out, qs, vs, bad = run_period(self.true_model(setup), self._mjdata(), carry.data,
                                      np.asarray(u, np.float64),
                                      observe if self.observers else None)
        if not self.observers:
            obs[1:] = (np.array(x) for x in split_state(self.exec_model, out))
        return out, qs, vs, tuple(obs), bad

    # ------------------------------------------------------------------ whole episode
    def run(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult:
        """All seeds (``keys (S, 2)``), one after the other: each seed has the machine to
        itself, so a measured latency is that seed's own."""
        keys = jnp.asarray(keys)
        per_seed, finals = [], []
        for s in range(int(keys.shape[0])):
            setup = self.setup(keys[s])
            carry = self.init_carry(setup, params)
            records = []
            for _ in range(self.spec.num_replans):
                carry, rec = self.chunk(carry, params, setup)
                records.append(rec)
            per_seed.append(jax.tree.map(lambda *xs: jnp.stack(xs), *records))
            finals.append(self.final_qpos(carry))
        recs = jax.tree.map(lambda *xs: jnp.stack(xs), *per_seed)  # (S, N, ...)
        final_qpos = jnp.stack(finals)
        return EpisodeResult(recs, final_qpos,
                             final_errors(self.planner.task, final_qpos, self.exec_model.nv))


def make_realtime_episode(planner: Planner, sampler: DomainSampler, spec: EpisodeSpec,
                          planner_model: Any, exec_model: Any, timing: Timing,
                          observers: tuple[Observer, ...] = ()) -> RealtimeEpisode:
    """Build a :class:`RealtimeEpisode`; ``planner_model``: the model the sampler reads
    (the planner's), ``exec_model``: the plant's native ``MjModel`` (exec timestep)."""
    spec.validate()
    fields = theta_fields(sampler, planner_model)
    grid = execution_grid(planner, spec)
    return RealtimeEpisode(planner=planner, sampler=sampler, spec=spec,
                           planner_model=planner_model, exec_model=exec_model, fields=fields,
                           exec_grid=grid, timing=timing, observers=tuple(observers))


__all__ = ["Plan", "RealtimeCarry", "RealtimeEpisode", "Timing", "make_realtime_episode"]
