"""Closed-loop episodes under model mismatch.

Each trial seed fixes, through one key tree (``docs/concepts.md#seed-tree``)::

    key = PRNGKey(seed)
    k_init, k_true, k_domains, k_plan = split(key, 4)

* ``k_init``: the initial state (``task.initial_state``),
* ``k_true``: the "true" model θ* ~ D that executes the plan (drawn independently of the
  planner's domains, so it is never one of them; ``DomainSampler.sample_true``: its own D*),
* ``k_domains``: the planner's ``R`` domains θ⁽ʳ⁾ ~ D, drawn once per episode (``R = 0``:
  the nominal model, as a single domain),
* ``k_plan``: split once per replan for the SPC samples.

The true model runs at the execution timestep (default 1 ms), the planner's models at the
planner's (default 10 ms). Every ``replan_period`` (default 20 ms, 50 Hz) the planner
replans from the executed state, warm-started from the time-shifted previous tape, and the
new tape is executed for one period.

:class:`Episode` is the protocol every episode follows, whatever the backend; build one with
:func:`riskdr_core.build_episode`, which picks the path from the backend:

* :class:`JaxEpisode` (jittable backends: ``mjx``, ``warp``): the whole episode is a
  ``lax.scan`` over replans, and :meth:`JaxEpisode.run` ``vmap``-s it over seeds;
* :class:`riskdr_core.episode.host.HostEpisode` (host backends: ``mujoco``): the same seed
  tree, replan schedule and per-replan step, with the physics on the host.

Both share :func:`seed_setup` (the seed tree), :attr:`EpisodeSpec.num_replans` /
:attr:`EpisodeSpec.exec_steps` (the replan-period rule), :func:`after_plan` (what a replan
does after the planner iterations: errors, the period's controls, the time shift) and
:func:`step_record`.

**Divergence.** A trial whose true-model physics diverges is never a success: a non-finite
executed state (every backend) or MuJoCo's instability warnings and automatic resets (host
backends, ``mjWARN_BADQACC`` and friends) set :attr:`StepRecord.diverged`; the trial's
metrics are then NaN (:mod:`riskdr_core.episode.metrics`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.episode.config import EpisodeConfig
from riskdr_core.protocols import DomainSampler, SPCState, Task
from riskdr_core.spc import domains, spline
from riskdr_core.spc.planner import Planner, PlannerParams, replan_keys

_EPISODE = EpisodeConfig()  # the defaults of EpisodeSpec are EpisodeConfig's
_EPISODE_KEYS = {"seconds": "seconds", "exec_dt": "exec_dt",
                 "replan_period": "replan_period", "num_domains": "domains"}
"""EpisodeSpec's attributes -> their ``[episode]`` keys."""


@dataclass(frozen=True)
class EpisodeSpec:
    """Static episode timing.

    Made from a validated ``[episode]`` table with :meth:`from_config`; its defaults are
    :class:`~riskdr_core.episode.config.EpisodeConfig`'s (one set of defaults).

    Attributes:
      seconds: simulated time per episode.
      exec_dt: the true model's timestep (execution).
      replan_period: seconds between replans (one planner step per period).
      num_domains: R; 0 plans on the nominal model.
    """

    seconds: float = _EPISODE.seconds
    exec_dt: float = _EPISODE.exec_dt
    replan_period: float = _EPISODE.replan_period
    num_domains: int = _EPISODE.domains

    @classmethod
    def from_config(cls, config: EpisodeConfig) -> EpisodeSpec:
        """The spec of a (validated) ``[episode]`` table."""
        return cls(**{a: getattr(config, k) for a, k in _EPISODE_KEYS.items()})

    @property
    def num_replans(self) -> int:
        return max(1, round(self.seconds / self.replan_period))

    @property
    def exec_steps(self) -> int:
        return max(1, round(self.replan_period / self.exec_dt))

    def validate(self) -> None:
        """Check a spec made by hand against :class:`~riskdr_core.episode.config.EpisodeConfig`
        (the one set of rules; a spec made by :meth:`from_config` passes).

        Raises:
          ValueError: one line naming the field (by its ``[episode]`` key) and the rule.
        """
        from riskdr_core.validation import check_spec

        check_spec(self, EpisodeConfig, _EPISODE_KEYS, "episode spec")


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


def _renamed_error(errors: Any, attr: str, prefix: str, record: str) -> Any:
    """riskdr 0.2's ``<prefix><name>_error`` attribute of a record, read from its errors
    dict with a DeprecationWarning (``AttributeError`` for any other name)."""
    if (attr.startswith(prefix) and attr.endswith("_error") and isinstance(errors, dict)
            and (name := attr[len(prefix):-len("_error")]) in errors):
        field = "errors" if record == "StepRecord" else "final_errors"
        warnings.warn(f"{record}.{attr} is deprecated since riskdr 0.3: read "
                      f"{record}.{field}[{name!r}]", DeprecationWarning, stacklevel=3)
        return errors[name]
    raise AttributeError(f"{record!r} object has no attribute {attr!r}")


class StepRecord(NamedTuple):
    """Per replan (time ``i * replan_period``), recorded before executing the new tape.

    ``errors`` holds the task's declared errors at the executed state (``Task.errors``,
    name -> ``()``; with leading seed / replan axes in an :class:`EpisodeResult`). riskdr
    0.2's ``<name>_error`` attributes still read them, with a DeprecationWarning.
    """

    cost: jax.Array  # mean running cost over the executed period ()
    errors: dict[str, jax.Array]  # the task's errors, name -> ()
    qpos: jax.Array  # (nq,)
    ctrl: jax.Array  # first executed control (nu,)
    best_score: jax.Array
    nonfinite: jax.Array  # tapes whose risk score was non-finite ()
    all_nonfinite: jax.Array
    diverged: Any = False  # the true model diverged during this period () bool
    # realtime episodes: the latency [s] of the replan started at this tick (NaN: none
    # started, the planner was busy; lock-step episodes record NaN everywhere)
    latency: Any = float("nan")
    replanned: Any = True  # a replan started at this tick () bool
    nonfinite_costs: Any = 0  # rollouts (tape × domain) with a non-finite total cost ()

    def __getattr__(self, attr: str) -> Any:  # riskdr 0.2's <name>_error fields
        return _renamed_error(self.errors, attr, "", "StepRecord")


class EpisodeResult(NamedTuple):
    """Arrays with a leading seed axis ``S`` (and replan axis ``N`` where noted).

    ``final_errors``: the task's errors at the final executed state, name -> ``(S,)``.
    riskdr 0.2's ``final_<name>_error`` attributes still read them, with a
    DeprecationWarning.
    """

    records: StepRecord  # fields (S, N, ...)
    final_qpos: jax.Array  # (S, nq)
    final_errors: dict[str, jax.Array]  # name -> (S,)

    def __getattr__(self, attr: str) -> Any:  # riskdr 0.2's final_<name>_error fields
        return _renamed_error(self.final_errors, attr, "final_", "EpisodeResult")


def seed_keys(seeds: Any) -> jax.Array:
    """``PRNGKey(seed)`` for each seed: ``(S, 2)`` uint32."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))


def seed_setup(planner: Planner, sampler: DomainSampler, spec: EpisodeSpec,
               planner_model: Any, fields: tuple[str, ...], key: jax.Array) -> SeedSetup:
    """Derive everything a seed fixes from its key (see the module docstring). Jittable."""
    k_init, k_true, k_dom, k_plan = jax.random.split(key, 4)
    qpos0, qvel0 = planner.task.initial_state(k_init)
    theta_true = domains.select(sampler.draw_true(k_true, planner_model, 1), 0)
    if spec.num_domains == 0:
        theta_dom = domains.nominal_theta(planner_model, fields)
    else:
        theta_dom = dict(sampler.sample(k_dom, planner_model, spec.num_domains))
    return SeedSetup(qpos0, qvel0, dict(theta_true), theta_dom, k_plan)


def after_plan(planner: Planner, exec_grid: Any, period: float, state: SPCState, info: Any,
               qpos: jax.Array, qvel: jax.Array, params: PlannerParams
               ) -> tuple[SPCState, jax.Array, dict[str, jax.Array], jax.Array]:
    """The rest of a replan once the planner iterations are done (both paths). Jittable.

    Returns the state shifted by one ``period`` and warm-started with the algorithm's
    ``warm_start`` (:meth:`Planner.shift`; the next replan starts from it), the controls of the
    period on the execution grid ``(E, nu)`` (clipped to the control limits), the task's
    errors at the executed state ``(qpos, qvel)`` and the best sample's score ``()``.
    """
    errors = planner.task.errors(qpos, qvel)
    u = jnp.clip(jnp.asarray(exec_grid) @ state.mean, planner.ctrl_low, planner.ctrl_high)
    return planner.shift(state, period, params), u, errors, info.scores[info.best_index]


def step_record(cost: Any, errors: dict[str, Any], qpos: Any, u: Any, best: Any, info: Any,
                diverged: Any, latency: Any = float("nan"), replanned: Any = True) -> StepRecord:
    """The record of one replan (``u``: the period's controls, ``(..., E, nu)``)."""
    return StepRecord(cost=cost, errors=dict(errors), qpos=qpos, ctrl=u[..., 0, :],
                      best_score=best, nonfinite=info.nonfinite,
                      all_nonfinite=info.all_nonfinite, diverged=diverged, latency=latency,
                      replanned=replanned, nonfinite_costs=info.nonfinite_costs)


def final_errors(task: Task, final_qpos: Any, nv: int) -> dict[str, jax.Array]:
    """The task's errors at each seed's end, ``final_qpos (S, nq)`` at rest (zero
    velocity, as every episode reports them): ``{name: (S,)}``."""
    q = jnp.asarray(final_qpos, jnp.float32)
    return dict(jax.vmap(lambda x: task.errors(x, jnp.zeros(nv, q.dtype)))(q))


MAX_STATE = 1e10
"""MuJoCo's ``mjMAXVAL``: a position or velocity beyond it counts as diverged (as in C)."""


def state_diverged(qpos: Any, qvel: Any) -> jax.Array:
    """Whether an executed state is non-finite or beyond :data:`MAX_STATE` (MuJoCo's own
    instability rule): ``()`` bool, any leading axes reduced."""
    ok = [jnp.all(jnp.isfinite(x) & (jnp.abs(x) < MAX_STATE)) for x in (qpos, qvel)]
    return ~(ok[0] & ok[1])


@runtime_checkable
class Episode(Protocol):
    """A closed-loop episode, for any backend (:func:`riskdr_core.build_episode` builds one).

    ``setup(key) -> SeedSetup``; ``init_carry(setup, params) -> Carry``;
    ``chunk(carry, params, setup) -> (Carry, StepRecord)`` (one replan period);
    ``final_qpos(carry) -> (nq,)``; ``executed_state(carry) -> (qpos (nq,), qvel (nv,))``;
    ``domain_models(setup)``: the planner's domains as the rollout takes them;
    ``run(keys (S, 2), params) -> EpisodeResult``;
    ``run_cells(keys, params stacked (C, ...)) -> EpisodeResult (C, S, ...)``;
    ``compiled_run() -> run`` (jitted where the backend is jittable).
    """

    planner: Planner
    sampler: DomainSampler
    spec: EpisodeSpec
    jittable: bool

    def setup(self, key: jax.Array) -> SeedSetup: ...

    def init_carry(self, setup: SeedSetup, params: PlannerParams) -> Carry: ...

    def chunk(self, carry: Carry, params: PlannerParams, setup: SeedSetup
              ) -> tuple[Carry, StepRecord]: ...

    def final_qpos(self, carry: Carry) -> jax.Array: ...

    def executed_state(self, carry: Carry) -> tuple[Any, Any]: ...

    def domain_models(self, setup: SeedSetup) -> Any: ...

    def run(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult: ...

    def run_cells(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult: ...

    def compiled_run(self) -> Callable[[jax.Array, PlannerParams], EpisodeResult]: ...


@dataclass(frozen=True, eq=False)
class JaxEpisode:
    """The :class:`Episode` of a jittable backend. Build with :func:`make_episode`."""

    planner: Planner
    sampler: DomainSampler
    spec: EpisodeSpec
    planner_model: Any  # mjx.Model (planner dt)
    exec_model: Any  # mjx.Model (exec dt)
    fields: tuple[str, ...]
    exec_grid: np.ndarray  # (E, n)
    jittable: bool = True

    # ------------------------------------------------------------------ seed tree
    def setup(self, key: jax.Array) -> SeedSetup:
        """Derive everything a seed fixes from its key (:func:`seed_setup`)."""
        return seed_setup(self.planner, self.sampler, self.spec, self.planner_model,
                          self.fields, key)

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
        models = self.domain_models(setup)
        true_model = domains.apply_theta(self.exec_model, setup.theta_true)
        key, keys = replan_keys(carry.key, self.planner.spec.iterations)
        data = carry.data
        evaluate = self.planner.evaluator(models, data.qpos, data.qvel, params)
        state, info = self.planner.step(carry.state, params, evaluate, keys)
        state, u, errors, best = after_plan(self.planner, self.exec_grid,
                                            self.spec.replan_period, state, info, data.qpos,
                                            data.qvel, params)

        def exec_step(d: Any, u_t: jax.Array) -> tuple[Any, tuple[jax.Array, jax.Array]]:
            c = task.running_cost(d.qpos, d.qvel, u_t, params.task)
            new = mjx.step(true_model, d.replace(ctrl=u_t))
            return new, (c, state_diverged(new.qpos, new.qvel))

        new_data, (costs, bad) = jax.lax.scan(exec_step, data, u)
        record = step_record(costs.mean(), errors, data.qpos, u, best, info, jnp.any(bad))
        return Carry(new_data, state, key), record

    def final_qpos(self, carry: Carry) -> jax.Array:
        """The executed state's positions at the end of a carry ``(nq,)``."""
        return carry.data.qpos

    def executed_state(self, carry: Carry) -> tuple[jax.Array, jax.Array]:
        """The executed state ``(qpos (nq,), qvel (nv,))`` of a carry."""
        return carry.data.qpos, carry.data.qvel

    def domain_models(self, setup: SeedSetup) -> Any:
        """The planner's ``R`` domain models of a seed, as the rollout takes them."""
        return self.planner.rollout.prepare(setup.theta_domains)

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
        return EpisodeResult(records, final_qpos,
                             final_errors(self.planner.task, final_qpos, self.exec_model.nv))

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
                 planner_model: Any, exec_model: Any) -> JaxEpisode:
    """Build a :class:`JaxEpisode`; ``*_model`` are ``mjx.Model``s at the two timesteps.

    For any backend, use :func:`riskdr_core.build_episode` (it picks the path).
    """
    spec.validate()
    if not planner.rollout.jittable:
        raise ValueError("make_episode needs a jittable backend; riskdr_core.build_episode "
                         "builds the host episode for host backends")
    fields = theta_fields(sampler, planner_model)
    grid = execution_grid(planner, spec)
    return JaxEpisode(planner=planner, sampler=sampler, spec=spec, planner_model=planner_model,
                   exec_model=exec_model, fields=fields, exec_grid=grid)


__all__ = ["MAX_STATE", "Carry", "Episode", "EpisodeResult", "EpisodeSpec", "JaxEpisode",
           "SeedSetup", "StepRecord", "after_plan", "execution_grid", "final_errors",
           "make_episode", "seed_keys", "seed_setup", "state_diverged", "step_record",
           "theta_fields"]
