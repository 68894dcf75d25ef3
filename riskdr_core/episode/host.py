"""Closed-loop episodes for host backends (native MuJoCo on CPU threads).

:class:`HostEpisode` is an :class:`riskdr_core.episode.core.Episode` (the protocol every episode
follows); :func:`riskdr_core.build_episode` builds it for host backends. It shares the
jitted path's seed tree (:func:`~riskdr_core.episode.core.seed_setup`: same initial states, true
model and domains for a seed), replan schedule and per-replan step
(:func:`~riskdr_core.episode.core.after_plan`), but runs the physics on the host:

* each replan is :meth:`~riskdr_core.spc.planner.Planner.step`, the one replan loop, with
  jitted stages (:func:`host_stages`) and a host call as its rollout stage
  (:func:`host_evaluate`: one ``mujoco.rollout`` call for all ``K × R`` rollouts), with the
  same key schedule (:func:`~riskdr_core.spc.planner.replan_keys`);
* one replan period runs on the true model (the exec-timestep ``MjModel`` with θ* applied)
  with ``mujoco.mj_step``, controls from the tape on the exec grid as in the jitted path;
  MuJoCo's instability warnings (it resets the data on a bad acceleration, position or
  velocity) and non-finite states mark the period ``diverged``;
* :meth:`HostEpisode.run` advances all seeds together and rolls out every seed's
  ``K × R`` tapes in one ``mujoco.rollout`` call per replan.

The carry's ``data`` is the true model's ``mjSTATE_INTEGRATION`` vector (time, qpos, qvel,
act, warm start, ...), a NumPy array: carries are values, so ``chunk`` never mutates its input.
Results are close to, not identical with, the MJX episode of the same seed (float64 C
physics instead of float32 MJX).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.episode.core import (
    Carry,
    EpisodeResult,
    EpisodeSpec,
    SeedSetup,
    StepRecord,
    after_plan,
    execution_grid,
    final_errors,
    seed_setup,
    step_record,
    theta_fields,
)
from riskdr_core.episode.plant import (
    diverged_data,
    initial_state,
    run_period,
    split_state,
    true_plant,
)
from riskdr_core.protocols import DomainSampler, SPCState
from riskdr_core.spc.planner import (
    Evaluate,
    Planner,
    PlannerInfo,
    PlannerParams,
    PlannerStages,
    replan_keys,
)
from riskdr_core.spc.rollout import Rollout

# ---------------------------------------------------------------------- jitted planner parts
_STAGES: dict[int, tuple[Planner, dict[str, Any]]] = {}


def host_stages(planner: Planner) -> dict[str, Any]:
    """The jitted pieces a host loop runs :meth:`Planner.step` with, built once per planner.

    * ``one``: :class:`~riskdr_core.spc.planner.PlannerStages` of jitted ``propose`` and
      ``update``; ``seeds``: the same ``vmap``-ed over a leading seed axis (params shared);
    * ``keys`` / ``keys_s``: :func:`~riskdr_core.spc.planner.replan_keys`, jitted (and
      ``vmap``-ed over seeds).
    """
    hit = _STAGES.get(id(planner))
    if hit is not None and hit[0] is planner:
        return hit[1]
    iters = planner.spec.iterations

    def keys(key: jax.Array) -> tuple[jax.Array, jax.Array]:
        return replan_keys(key, iters)

    fns = {"one": PlannerStages(jax.jit(planner.propose), jax.jit(planner.update)),
           "seeds": PlannerStages(jax.jit(jax.vmap(planner.propose, in_axes=(0, None, 0))),
                                  jax.jit(jax.vmap(planner.update,
                                                   in_axes=(0, None, 0, 0, 0)))),
           "keys": jax.jit(keys), "keys_s": jax.jit(jax.vmap(keys))}
    if len(_STAGES) > 16:
        _STAGES.clear()
    _STAGES[id(planner)] = (planner, fns)  # keeps the planner alive: its id stays valid
    return fns


def host_evaluate(rollout: Rollout, groups: Sequence[Any], qpos: np.ndarray,
                  qvel: np.ndarray, task_params: Any, batched: bool) -> Evaluate:
    """The host path's :class:`~riskdr_core.spc.planner.Evaluate`: one host call for the
    tapes of one seed (``groups = [models]``, ``qpos (nq,)``, ``qvel (nv,)``), or, with
    ``batched``, of every seed at once (``groups[s]``, ``qpos (S, nq)``, ``qvel (S, nv)``,
    float64; :meth:`~riskdr_core.spc.rollout.Rollout.run_seeds`)."""
    if not batched:
        return lambda controls: rollout.run(groups[0], qpos, qvel, np.asarray(controls),
                                            task_params)
    return lambda controls: rollout.run_seeds(groups, qpos, qvel, np.asarray(controls),
                                              task_params)


def host_plan_step(planner: Planner, state: SPCState, params: PlannerParams, models: Any,
                   qpos: Any, qvel: Any, keys: jax.Array) -> tuple[SPCState, PlannerInfo]:
    """:meth:`Planner.step` on a host rollout from ``(qpos, qvel)`` (float64) in the
    domains ``models``, with jitted stages; ``keys (iterations, 2)`` as from
    :func:`~riskdr_core.spc.planner.replan_keys`, so a jittable and a host backend see the
    same samples."""
    evaluate = host_evaluate(planner.rollout, [models], np.asarray(qpos, np.float64),
                             np.asarray(qvel, np.float64), params.task, batched=False)
    return planner.step(state, params, evaluate, keys, stages=host_stages(planner)["one"])


def period_fns(planner: Planner, exec_grid: np.ndarray, period: float) -> dict[str, Any]:
    """The jitted per-period pieces of a host loop: ``post`` (:func:`after_plan`) and
    ``exec_cost`` (the mean running cost of an executed period, from the states before
    each step ``(E, nq)``, ``(E, nv)`` and the controls ``(E, nu)``); ``*_s``: vmapped over
    seeds."""
    grid = jnp.asarray(exec_grid)

    def post(state: SPCState, info: PlannerInfo, qpos: jax.Array, qvel: jax.Array,
             params: PlannerParams
             ) -> tuple[SPCState, jax.Array, dict[str, jax.Array], jax.Array]:
        return after_plan(planner, grid, period, state, info, qpos, qvel, params)

    def exec_cost(qpos: jax.Array, qvel: jax.Array, u: jax.Array, task_params: Any
                  ) -> jax.Array:
        c = jax.vmap(planner.task.running_cost, in_axes=(0, 0, 0, None))(qpos, qvel, u,
                                                                         task_params)
        return c.mean()

    return {"post": jax.jit(post), "exec_cost": jax.jit(exec_cost),
            "post_s": jax.jit(jax.vmap(post, in_axes=(0, 0, 0, 0, None))),
            "exec_cost_s": jax.jit(jax.vmap(exec_cost, in_axes=(0, 0, 0, None)))}


# ----------------------------------------------------------------------------- host loops
@dataclass(frozen=True, eq=False)
class HostLoop:
    """What every episode run by a Python loop on a native MuJoCo plant shares (the
    :class:`HostEpisode`, the :class:`~riskdr_core.episode.realtime.RealtimeEpisode`):
    the seed tree, the planner's domain models and the true model (built once per θ, then
    reused), the plant's state vector and the per-cell loop."""

    planner: Planner
    sampler: DomainSampler
    spec: EpisodeSpec
    planner_model: Any  # the planner's model as its sampler reads it (planner dt)
    exec_model: Any  # native MjModel (exec dt), nominal
    fields: tuple[str, ...]
    exec_grid: np.ndarray  # (E, n)
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)
    jittable: bool = False

    def _memo(self, kind: str, theta: dict[str, Any], build: Any) -> Any:
        """Models built from ``theta``, memoized on the identity of its arrays."""
        memo = self._cache.setdefault(kind, {})
        key = tuple((k, id(v)) for k, v in sorted(theta.items()))
        hit = memo.get(key)
        if hit is None or any(hit[1][k] is not v for k, v in theta.items()):
            if len(memo) > 64:
                memo.clear()
            hit = (build(theta), dict(theta))  # keeps theta alive: the ids stay valid
            memo[key] = hit
        return hit[0]

    def domain_models(self, setup: SeedSetup) -> Any:
        """The planner's ``R`` domain models of a seed (built once, then reused)."""
        return self._memo("domains", setup.theta_domains, self.planner.rollout.prepare)

    def true_model(self, setup: SeedSetup) -> Any:
        """The exec-timestep ``MjModel`` with θ* applied (built once, then reused)."""
        return self._memo("true", setup.theta_true,
                          lambda theta: true_plant(self.exec_model, theta))

    def _qpos_qvel(self, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return split_state(self.exec_model, data)

    def _mjdata(self) -> Any:
        """The scratch ``MjData`` the plant steps in (one per episode)."""
        import mujoco

        d = self._cache.get("mjdata")
        if d is None:
            d = self._cache["mjdata"] = mujoco.MjData(self.exec_model)
        return d

    # ------------------------------------------------------------------ seed tree
    def setup(self, key: jax.Array) -> SeedSetup:
        """The seed tree of every episode (:func:`~riskdr_core.episode.core.seed_setup`)."""
        return seed_setup(self.planner, self.sampler, self.spec, self.planner_model,
                          self.fields, key)

    def executed_state(self, carry: Any) -> tuple[np.ndarray, np.ndarray]:
        """The executed state ``(qpos (nq,), qvel (nv,))`` of a carry, float64."""
        qpos, qvel = self._qpos_qvel(carry.data)
        return np.array(qpos), np.array(qvel)

    def final_qpos(self, carry: Any) -> jax.Array:
        """The executed state's positions at the end of a carry ``(nq,)`` (float32)."""
        return jnp.asarray(self._qpos_qvel(carry.data)[0], jnp.float32)

    def run_cells(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult:
        """Several cells, ``params`` stacked with a leading cell axis ``C``: results
        ``(C, S, ...)`` (one :meth:`run` per cell; a host loop has no cell batching)."""
        C = int(jax.tree.leaves(params)[0].shape[0])
        outs = [self.run(keys, jax.tree.map(lambda x, c=c: x[c], params)) for c in range(C)]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *outs)

    def compiled_run(self) -> Any:
        """``self.run`` (a host loop is not jitted as a whole; its parts are)."""
        return self.run


# ----------------------------------------------------------------------------- the episode
@dataclass(frozen=True, eq=False)
class HostEpisode(HostLoop):
    """A closed-loop episode on a host backend. Build with :func:`make_host_episode`."""

    # ------------------------------------------------------------------ helpers
    @property
    def _fns(self) -> dict[str, Any]:
        fns = self._cache.get("fns")
        if fns is None:
            fns = {**host_stages(self.planner),
                   **period_fns(self.planner, self.exec_grid, self.spec.replan_period)}
            self._cache["fns"] = fns
        return fns

    def _execute(self, setup: SeedSetup, data: np.ndarray, u: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Step the true model from ``data`` with controls ``u (E, nu)``
        (:func:`~riskdr_core.episode.plant.run_period`)."""
        return run_period(self.true_model(setup), self._mjdata(), data, u)

    # ------------------------------------------------------------------ one period
    def init_carry(self, setup: SeedSetup, params: PlannerParams) -> Carry:
        data = initial_state(self.exec_model, setup.qpos0, setup.qvel0)
        return Carry(data=data, state=self.planner.init(params), key=setup.plan_key)

    def chunk(self, carry: Carry, params: PlannerParams, setup: SeedSetup
              ) -> tuple[Carry, StepRecord]:
        """Replan from the executed state, then execute one replan period on the true model."""
        fns = self._fns
        key, keys = fns["keys"](carry.key)
        qpos64, qvel64 = self._qpos_qvel(carry.data)
        qpos, qvel = jnp.asarray(qpos64, jnp.float32), jnp.asarray(qvel64, jnp.float32)
        state, info = host_plan_step(self.planner, carry.state, params,
                                     self.domain_models(setup), qpos64, qvel64, keys)
        new_state, u, errors, best = fns["post"](state, info, qpos, qvel, params)
        u64 = np.asarray(u, np.float64)
        data, qs, vs, bad = self._execute(setup, carry.data, u64)
        cost = fns["exec_cost"](jnp.asarray(qs, jnp.float32), jnp.asarray(vs, jnp.float32),
                                u, params.task)
        record = step_record(cost, errors, qpos, u, best, info, np.bool_(bad))
        return Carry(data, new_state, key), record

    # ------------------------------------------------------------------ whole episode
    def run(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult:
        """All seeds (``keys (S, 2)``): every replan rolls out all seeds in one call."""
        keys = jnp.asarray(keys)
        setup_s = self._cache.get("setup_s")
        if setup_s is None:  # as in Episode.run: the seed tree vmapped over seeds, jitted
            setup_s = self._cache["setup_s"] = jax.jit(jax.vmap(self.setup))
        batched = setup_s(keys)
        S = int(keys.shape[0])
        setups = [jax.tree.map(lambda x, s=s: x[s], batched) for s in range(S)]
        carries = [self.init_carry(s, params) for s in setups]
        stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
        state = stack([c.state for c in carries])
        key = jnp.stack([c.key for c in carries])
        data = [c.data for c in carries]
        groups = [self.domain_models(s) for s in setups]
        fns = self._fns
        records = []
        for _ in range(self.spec.num_replans):
            key, ks = fns["keys_s"](key)  # ks (S, iterations, 2)
            qv = [self._qpos_qvel(d) for d in data]
            qpos64 = np.stack([q for q, _ in qv])
            qvel64 = np.stack([v for _, v in qv])
            qpos, qvel = jnp.asarray(qpos64, jnp.float32), jnp.asarray(qvel64, jnp.float32)
            evaluate = host_evaluate(self.planner.rollout, groups, qpos64, qvel64,
                                     params.task, batched=True)
            state, info = self.planner.step(state, params, evaluate, ks, stages=fns["seeds"])
            state, u, errors, best = fns["post_s"](state, info, qpos, qvel, params)
            u64 = np.asarray(u, np.float64)
            ex = [self._execute(setups[s], data[s], u64[s]) for s in range(S)]
            data = [e[0] for e in ex]
            qs = jnp.asarray(np.stack([e[1] for e in ex]), jnp.float32)
            vs = jnp.asarray(np.stack([e[2] for e in ex]), jnp.float32)
            cost = fns["exec_cost_s"](qs, vs, u, params.task)
            bad = np.array([e[3] for e in ex], bool)
            records.append(step_record(cost, errors, qpos, u, best, info, bad,
                                       latency=np.full(S, np.nan, np.float32),
                                       replanned=np.ones(S, bool)))
        recs = jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *records)  # (S, N, ...)
        final_qpos = jnp.stack([jnp.asarray(self._qpos_qvel(d)[0], jnp.float32)
                                for d in data])
        return EpisodeResult(recs, final_qpos,
                             final_errors(self.planner.task, final_qpos, self.exec_model.nv))


def make_host_episode(planner: Planner, sampler: DomainSampler, spec: EpisodeSpec,
                      planner_model: Any, exec_model: Any) -> HostEpisode:
    """Build a :class:`HostEpisode`; ``*_model`` are native ``MjModel``s at the two steps."""
    spec.validate()
    if planner.rollout.jittable:
        raise ValueError("make_host_episode needs a host backend; use "
                         "riskdr_core.episode.core.make_episode for jittable ones")
    fields = theta_fields(sampler, planner_model)
    grid = execution_grid(planner, spec)
    return HostEpisode(planner=planner, sampler=sampler, spec=spec,
                       planner_model=planner_model, exec_model=exec_model, fields=fields,
                       exec_grid=grid)


__all__ = ["HostEpisode", "HostLoop", "diverged_data", "host_evaluate", "host_plan_step",
           "host_stages", "make_host_episode", "period_fns"]
