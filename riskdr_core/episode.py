"""Closed-loop episodes under model mismatch.

Each trial seed fixes, through one key tree (``docs/concepts.md#seed-tree``)::

    key = PRNGKey(seed)
    k_init, k_true, k_domains, k_plan = split(key, 4)

* ``k_init``: the initial state (``task.initial_state``),
* ``k_true``: the "true" model θ* ~ D that executes the plan (same distribution as the
  planner's domains, drawn independently, so it is never one of them),
* ``k_domains``: the planner's ``R`` domains θ⁽ʳ⁾ ~ D, drawn once per episode (``R = 0``:
  the nominal model, as a single domain),
* ``k_plan``: split once per replan for the SPC samples.

The true model runs at the execution timestep (default 1 ms), the planner's models at the
planner's (default 10 ms). Every ``replan_period`` (default 20 ms, 50 Hz) the planner
replans from the executed state, warm-started from the time-shifted previous tape, and the
new tape is executed for one period. The whole episode is a ``lax.scan`` over replans, and
:meth:`Episode.run` ``vmap``-s it over seeds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core import domains, spline
from riskdr_core.planner import Planner, PlannerParams
from riskdr_core.protocols import DomainSampler, SPCState


@dataclass(frozen=True)
class EpisodeSpec:
    """Static episode timing.

    Attributes:
      seconds: simulated time per episode.
      exec_dt: the true model's timestep (execution).
      replan_period: seconds between replans (one planner step per period).
      num_domains: R; 0 plans on the nominal model.
    """

    seconds: float = 7.0
    exec_dt: float = 0.001
    replan_period: float = 0.02
    num_domains: int = 4

    @property
    def num_replans(self) -> int:
        return max(1, round(self.seconds / self.replan_period))

    @property
    def exec_steps(self) -> int:
        return max(1, round(self.replan_period / self.exec_dt))

    def validate(self) -> None:
        if self.seconds <= 0:
            raise ValueError(f"seconds must be positive, got {self.seconds}")
        if self.exec_dt <= 0 or self.replan_period <= 0:
            raise ValueError("exec_dt and replan_period must be positive")
        if self.num_domains < 0:
            raise ValueError(f"num_domains (R) must be >= 0, got {self.num_domains}")
        ratio = self.replan_period / self.exec_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"replan_period {self.replan_period} must be a multiple of "
                             f"exec_dt {self.exec_dt}")


class SeedSetup(NamedTuple):
    """What a seed fixes: initial state, true model, planner domains, planner key."""

    qpos0: jax.Array
    qvel0: jax.Array
    theta_true: dict[str, jax.Array]   # one domain, no domain axis
    theta_domains: dict[str, jax.Array]  # (R or 1, ...)
    plan_key: jax.Array


class Carry(NamedTuple):
    data: Any  # the true model's mjx.Data
    state: SPCState
    key: jax.Array


class StepRecord(NamedTuple):
    """Per replan (time ``i * replan_period``), recorded before executing the new tape."""

    cost: jax.Array  # mean running cost over the executed period ()
    position_error: jax.Array
    orientation_error: jax.Array
    qpos: jax.Array  # (nq,)
    ctrl: jax.Array  # first executed control (nu,)
    best_score: jax.Array
    nonfinite: jax.Array
    all_nonfinite: jax.Array


class EpisodeResult(NamedTuple):
    """Arrays with a leading seed axis ``S`` (and replan axis ``N`` where noted)."""

    records: StepRecord  # fields (S, N, ...)
    final_qpos: jax.Array  # (S, nq)
    final_position_error: jax.Array  # (S,)
    final_orientation_error: jax.Array  # (S,)


def seed_keys(seeds: Any) -> jax.Array:
    """``PRNGKey(seed)`` for each seed: ``(S, 2)`` uint32."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))


@dataclass(frozen=True, eq=False)
class Episode:
    """A closed-loop episode for a jittable backend. Build with :func:`make_episode`."""

    planner: Planner
    sampler: DomainSampler
    spec: EpisodeSpec
    planner_model: Any  # mjx.Model (planner dt)
    exec_model: Any  # mjx.Model (exec dt)
    fields: tuple[str, ...]
    exec_grid: np.ndarray  # (E, n)

    # ------------------------------------------------------------------ seed tree
    def setup(self, key: jax.Array) -> SeedSetup:
        """Derive everything a seed fixes from its key (see the module docstring)."""
        k_init, k_true, k_dom, k_plan = jax.random.split(key, 4)
        qpos0, qvel0 = self.planner.task.initial_state(k_init)
        theta_true = domains.select(self.sampler.sample(k_true, self.planner_model, 1), 0)
        if self.spec.num_domains == 0:
            theta_dom = domains.nominal_theta(self.planner_model, self.fields)
        else:
            theta_dom = dict(self.sampler.sample(k_dom, self.planner_model,
                                                 self.spec.num_domains))
        return SeedSetup(qpos0, qvel0, dict(theta_true), theta_dom, k_plan)

    # ------------------------------------------------------------------ one period
    def init_carry(self, setup: SeedSetup, params: PlannerParams) -> Carry:
        from mujoco import mjx

        data = mjx.make_data(self.exec_model).replace(qpos=setup.qpos0, qvel=setup.qvel0)
        return Carry(data=data, state=self.planner.init(params), key=setup.plan_key)

    def chunk(self, carry: Carry, params: PlannerParams, setup: SeedSetup
              ) -> tuple[Carry, StepRecord]:
        """Replan from the executed state, then execute one replan period on the true model."""
        from mujoco import mjx

        task = self.planner.task
        models = self.planner.rollout.prepare(setup.theta_domains)
        true_model = domains.apply_theta(self.exec_model, setup.theta_true)
        key, k_step = jax.random.split(carry.key)
        data = carry.data
        state, info = self.planner.step(carry.state, params, models, data.qpos, data.qvel,
                                        k_step)
        errors = task.errors(data.qpos, data.qvel)
        u = jnp.clip(jnp.asarray(self.exec_grid) @ state.mean, self.planner.ctrl_low,
                     self.planner.ctrl_high)  # (E, nu)

        def exec_step(d: Any, u_t: jax.Array) -> tuple[Any, jax.Array]:
            c = task.running_cost(d.qpos, d.qvel, u_t, params.task)
            return mjx.step(true_model, d.replace(ctrl=u_t)), c

        new_data, costs = jax.lax.scan(exec_step, data, u)
        record = StepRecord(cost=costs.mean(), position_error=errors["position"],
                            orientation_error=errors["orientation"], qpos=data.qpos,
                            ctrl=u[0], best_score=info.scores[info.best_index],
                            nonfinite=info.nonfinite, all_nonfinite=info.all_nonfinite)
        state = self.planner.shift(state, self.spec.replan_period)
        return Carry(new_data, state, key), record

    def final_qpos(self, carry: Carry) -> jax.Array:
        """The executed state's positions at the end of a carry ``(nq,)``."""
        return carry.data.qpos

    # ------------------------------------------------------------------ whole episode
    def run_one(self, key: jax.Array, params: PlannerParams) -> tuple[StepRecord, jax.Array]:
        """One seed: records ``(N, ...)`` and the final qpos."""
        setup = self.setup(key)
        carry = self.init_carry(setup, params)

        def body(c: Carry, _: None) -> tuple[Carry, StepRecord]:
            return self.chunk(c, params, setup)

        carry, records = jax.lax.scan(body, carry, None, length=self.spec.num_replans)
        return records, carry.data.qpos

    def run(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult:
        """All seeds at once (``vmap``); ``keys`` from :func:`seed_keys`. Jittable."""
        records, final_qpos = jax.vmap(self.run_one, in_axes=(0, None))(keys, params)
        err = jax.vmap(lambda q: self.planner.task.errors(q, jnp.zeros(self.exec_model.nv)))(
            final_qpos)
        return EpisodeResult(records, final_qpos, err["position"], err["orientation"])

    def run_cells(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult:
        """Several cells at once: ``params`` stacked with a leading cell axis ``C`` (e.g. the
        risk operators of one R, via ``risk_index``); results get shape ``(C, S, ...)``.

        On a GPU this shares the sequential-step latency between cells; under ``vmap`` the
        risk bank's ``lax.switch`` evaluates every operator (they are cheap next to physics).
        """
        return jax.vmap(self.run, in_axes=(None, 0))(keys, params)

    def compiled_run(self) -> Callable[[jax.Array, PlannerParams], EpisodeResult]:
        """``jax.jit(self.run)``; this object is frozen, so the jit never goes stale."""
        return jax.jit(self.run)


def theta_fields(sampler: DomainSampler, model: Any) -> tuple[str, ...]:
    """The model fields a sampler randomizes, found with ``jax.eval_shape`` (no sampling)."""
    shapes = jax.eval_shape(lambda k: sampler.sample(k, model, 1), jax.random.PRNGKey(0))
    return tuple(sorted(shapes))


def execution_grid(planner: Planner, spec: EpisodeSpec) -> np.ndarray:
    """The tape on the execution steps of one replan period: ``(E, n)`` float32."""
    p = planner.spec
    times = np.arange(spec.exec_steps) * spec.exec_dt
    return spline.basis(p.num_knots, p.horizon, p.interpolation, times).astype(np.float32)


def make_episode(planner: Planner, sampler: DomainSampler, spec: EpisodeSpec,
                 planner_model: Any, exec_model: Any) -> Episode:
    """Build an :class:`Episode`; ``*_model`` are ``mjx.Model``s at the two timesteps."""
    spec.validate()
    if not planner.rollout.jittable:
        raise ValueError("make_episode needs a jittable backend; use "
                         "riskdr_core.host_episode for host backends")
    fields = theta_fields(sampler, planner_model)
    grid = execution_grid(planner, spec)
    return Episode(planner=planner, sampler=sampler, spec=spec, planner_model=planner_model,
                   exec_model=exec_model, fields=fields, exec_grid=grid)
