"""Closed-loop episodes for host backends (native MuJoCo on CPU threads).

:class:`HostEpisode` is an :class:`riskdr_core.episode.core.Episode` (the protocol every episode
follows); :func:`riskdr_core.build_episode` builds it for host backends. It shares the
jitted path's seed tree (:func:`~riskdr_core.episode.core.seed_setup`: same initial states, true
model and domains for a seed), replan schedule and per-replan step
(:func:`~riskdr_core.episode.core.after_plan`), but runs the physics on the host:

* each planner iteration is jitted ``planner.propose`` → one ``mujoco.rollout`` call for all
  ``K × R`` rollouts → jitted ``planner.update`` (:func:`host_plan_step`, which mirrors
  ``Planner.step``, keys included);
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

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.episode.core import (
    MAX_STATE,
    Carry,
    EpisodeResult,
    EpisodeSpec,
    SeedSetup,
    StepRecord,
    after_plan,
    execution_grid,
    seed_setup,
    step_record,
    theta_fields,
)
from riskdr_core.protocols import DomainSampler, RiskOperator, SPCState
from riskdr_core.spc import domains
from riskdr_core.spc.planner import Planner, PlannerInfo, PlannerParams

# ---------------------------------------------------------------------- jitted planner parts
_PLANNER_FNS: dict[int, tuple[Planner, dict[str, Any]]] = {}


def planner_fns(planner: Planner) -> dict[str, Any]:
    """Jitted pieces of a planner, built once per planner object.

    * ``keys(key) -> (key, keys (iterations, 2))``: ``Episode.chunk``'s split followed by
      ``Planner.step``'s; ``split(key) -> (iterations, 2)``: ``Planner.step``'s alone;
    * ``propose``: the planner's;
    * ``update(state, params, samples, running, terminal, nonfinite, all_bad)``: the
      planner's, with the diagnostics of earlier iterations accumulated as in
      ``Planner.step``;
    * ``finish(state, params, samples, controls, q0, v0, traj, ok, nonfinite, all_bad)``:
      for rollouts that offer ``states`` / ``cost_fn`` (the ``mujoco`` backend), costs and
      update fused in one call;
    * ``*_s``: the same ``vmap``-ed over seeds (params shared; ``finish_s`` computes all
      seeds' costs at once).
    """
    hit = _PLANNER_FNS.get(id(planner))
    if hit is not None and hit[0] is planner:
        return hit[1]
    iters = planner.spec.iterations

    def split(key: jax.Array) -> jax.Array:
        return jax.random.split(key, iters)

    def keys(key: jax.Array) -> tuple[jax.Array, jax.Array]:
        key, k_step = jax.random.split(key)
        return key, split(k_step)

    def update(state: SPCState, params: PlannerParams, samples: jax.Array,
               running: jax.Array, terminal: jax.Array, nonfinite: jax.Array,
               all_bad: jax.Array) -> tuple[SPCState, PlannerInfo]:
        state, info = planner.update(state, params, samples, running, terminal)
        return state, info._replace(nonfinite=nonfinite + info.nonfinite,
                                    all_nonfinite=all_bad | info.all_nonfinite)

    def propose_nth(state: SPCState, params: PlannerParams, key: jax.Array, i: jax.Array
                    ) -> tuple[jax.Array, jax.Array]:
        # Planner.step's i-th iteration key, split inside the same call (one dispatch less)
        return planner.propose(state, params, split(key)[i])

    update_s = jax.vmap(update, in_axes=(0, None, 0, 0, 0, 0, 0))
    fns = {"split": jax.jit(split), "keys": jax.jit(keys), "propose": jax.jit(planner.propose),
           "propose_nth": jax.jit(propose_nth),
           "update": jax.jit(update), "keys_s": jax.jit(jax.vmap(keys)),
           "propose_s": jax.jit(jax.vmap(planner.propose, in_axes=(0, None, 0))),
           "update_s": jax.jit(update_s)}
    run = planner.rollout.run
    cost_fn = getattr(run, "cost_fn", None)
    if cost_fn is not None and hasattr(run, "states"):
        def finish_s(state: SPCState, params: PlannerParams, samples: jax.Array,
                     controls: jax.Array, q0: jax.Array, v0: jax.Array, traj: jax.Array,
                     ok: jax.Array, nonfinite: jax.Array, all_bad: jax.Array
                     ) -> tuple[SPCState, PlannerInfo]:
            running, terminal = cost_fn(q0, v0, traj, ok, controls, params.task)
            return update_s(state, params, samples, running, terminal, nonfinite, all_bad)

        def finish(state: SPCState, params: PlannerParams, samples: jax.Array,
                   controls: jax.Array, q0: jax.Array, v0: jax.Array, traj: jax.Array,
                   ok: jax.Array, nonfinite: jax.Array, all_bad: jax.Array
                   ) -> tuple[SPCState, PlannerInfo]:
            running, terminal = cost_fn(q0[None], v0[None], traj, ok, controls[None],
                                        params.task)
            return update(state, params, samples, running[0], terminal[0], nonfinite,
                          all_bad)

        fns["finish"] = jax.jit(finish)
        fns["finish_s"] = jax.jit(finish_s)
    if len(_PLANNER_FNS) > 16:
        _PLANNER_FNS.clear()
    _PLANNER_FNS[id(planner)] = (planner, fns)  # keeps the planner alive: its id stays valid
    return fns


def plan_iterations(planner: Planner, state: SPCState, params: PlannerParams,
                    groups: Sequence[Any], qpos: np.ndarray, qvel: np.ndarray,
                    keys: jax.Array, batched: bool, split: bool = False
                    ) -> tuple[SPCState, PlannerInfo]:
    """The iterations of one replan on a host rollout (``Planner.step``'s loop).

    ``batched``: ``state`` and ``keys (S, iterations, 2)`` have a seed axis, ``groups`` holds
    each seed's domain models and ``qpos (S, nq)`` / ``qvel (S, nv)`` (float64) the seeds'
    states; all seeds' rollouts go into one call. Otherwise ``groups = [models]`` and
    ``qpos (nq,)``, ``qvel (nv,)``, ``keys (iterations, 2)``, or, with ``split``, the key
    that ``Planner.step`` would split into them (unbatched only).
    """
    fns = planner_fns(planner)
    run = planner.rollout.run
    sfx = "_s" if batched else ""
    shape = (len(groups),) if batched else ()
    nonfinite = np.zeros(shape, np.int32)
    all_bad = np.zeros(shape, bool)
    q32, v32 = np.asarray(qpos, np.float32), np.asarray(qvel, np.float32)
    qs = np.asarray(qpos, np.float64).reshape(len(groups), -1)
    vs = np.asarray(qvel, np.float64).reshape(len(groups), -1)
    info = None
    for i in range(planner.spec.iterations):
        if split:
            samples, controls = fns["propose_nth"](state, params, keys, np.int32(i))
        else:
            samples, controls = fns["propose" + sfx](state, params, keys[:, i] if batched
                                                     else keys[i])
        if "finish" in fns:
            c = np.asarray(controls)
            traj, ok = run.states(groups, qs, vs, c if batched else c[None])
            state, info = fns["finish" + sfx](state, params, samples, controls, q32, v32,
                                              traj, ok, nonfinite, all_bad)
        else:
            if not batched:
                running, terminal = run(groups[0], qpos, qvel, controls, params.task)
            elif hasattr(run, "run_many"):
                running, terminal = run.run_many(groups, qs, vs, controls, params.task)
            else:
                outs = [run(groups[s], qs[s], vs[s], controls[s], params.task)
                        for s in range(len(groups))]
                running = jnp.stack([o[0] for o in outs])
                terminal = jnp.stack([o[1] for o in outs])
            state, info = fns["update" + sfx](state, params, samples, running, terminal,
                                              nonfinite, all_bad)
        nonfinite, all_bad = info.nonfinite, info.all_nonfinite
    return state, info


def _episode_fns(planner: Planner, exec_grid: np.ndarray, period: float) -> dict[str, Any]:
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


def host_plan_step(planner: Planner, state: SPCState, params: PlannerParams, models: Any,
                   qpos: Any, qvel: Any, key: jax.Array) -> tuple[SPCState, PlannerInfo]:
    """``Planner.step`` for a host rollout: jitted propose → host rollout → jitted update.

    Same keys as ``Planner.step`` (``split(key, iterations)``), so a jittable and a host
    backend see the same samples.
    """
    return plan_iterations(planner, state, params, [models], np.asarray(qpos, np.float64),
                           np.asarray(qvel, np.float64), key, batched=False, split=True)


# ----------------------------------------------------------------------------- divergence
_UNSTABLE = ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL")


def diverged_data(d: Any) -> bool:
    """Whether MuJoCo flagged ``MjData`` ``d`` unstable since its last reset.

    MuJoCo resets the data (and warns) on a non-finite or huge acceleration, position or
    velocity; the reset state looks healthy, so the warning counters are the record.
    """
    import mujoco

    return any(d.warning[int(getattr(mujoco.mjtWarning, w))].number > 0 for w in _UNSTABLE)


# ----------------------------------------------------------------------------- the episode
@dataclass(frozen=True, eq=False)
class HostEpisode:
    """A closed-loop episode on a host backend. Build with :func:`make_host_episode`."""

    planner: Planner
    sampler: DomainSampler
    spec: EpisodeSpec
    planner_model: Any  # native MjModel (planner dt)
    exec_model: Any  # native MjModel (exec dt), nominal
    fields: tuple[str, ...]
    exec_grid: np.ndarray  # (E, n)
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)
    jittable: bool = False

    # ------------------------------------------------------------------ helpers
    @property
    def _fns(self) -> dict[str, Any]:
        fns = self._cache.get("fns")
        if fns is None:
            fns = {**planner_fns(self.planner),
                   **_episode_fns(self.planner, self.exec_grid, self.spec.replan_period)}
            self._cache["fns"] = fns
        return fns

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
        def build(theta: dict[str, Any]) -> Any:
            return domains.apply_theta(copy.copy(self.exec_model),
                               {k: np.asarray(v) for k, v in theta.items()})

        return self._memo("true", setup.theta_true, build)

    def _spec_integration(self) -> int:
        import mujoco

        return mujoco.mjtState.mjSTATE_INTEGRATION.value

    def _qpos_qvel(self, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nq, nv = self.exec_model.nq, self.exec_model.nv
        return data[1:1 + nq], data[1 + nq:1 + nq + nv]

    def _execute(self, setup: SeedSetup, data: np.ndarray, u: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Step the true model from ``data`` with controls ``u (E, nu)``; returns the new
        state vector, the states *before* each step ``(E, nq)``, ``(E, nv)`` and whether the
        physics diverged (MuJoCo's instability warnings or a non-finite state)."""
        import mujoco

        m = self.true_model(setup)
        d = self._cache.get("mjdata")
        if d is None:
            d = self._cache["mjdata"] = mujoco.MjData(self.exec_model)
        spec = self._spec_integration()
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, data, spec)
        E = u.shape[0]
        qs = np.empty((E, m.nq))
        vs = np.empty((E, m.nv))
        for t in range(E):
            qs[t] = d.qpos
            vs[t] = d.qvel
            d.ctrl[:] = u[t]
            mujoco.mj_step(m, d)
        out = np.empty_like(data)
        mujoco.mj_getState(m, d, out, spec)
        bad = diverged_data(d) or not np.all(np.isfinite(out)) or (
            np.max(np.abs(out[1:1 + m.nq + m.nv]), initial=0.0) >= MAX_STATE)
        return out, qs, vs, bool(bad)

    # ------------------------------------------------------------------ seed tree
    def setup(self, key: jax.Array) -> SeedSetup:
        """The seed tree of every episode (:func:`~riskdr_core.episode.core.seed_setup`)."""
        return seed_setup(self.planner, self.sampler, self.spec, self.planner_model,
                          self.fields, key)

    # ------------------------------------------------------------------ one period
    def init_carry(self, setup: SeedSetup, params: PlannerParams) -> Carry:
        import mujoco

        m = self.exec_model
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(setup.qpos0, np.float64)
        d.qvel[:] = np.asarray(setup.qvel0, np.float64)
        spec = self._spec_integration()
        data = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, data, spec)
        return Carry(data=data, state=self.planner.init(params), key=setup.plan_key)

    def chunk(self, carry: Carry, params: PlannerParams, setup: SeedSetup
              ) -> tuple[Carry, StepRecord]:
        """Replan from the executed state, then execute one replan period on the true model."""
        fns = self._fns
        key, keys = fns["keys"](carry.key)
        qpos64, qvel64 = self._qpos_qvel(carry.data)
        qpos, qvel = jnp.asarray(qpos64, jnp.float32), jnp.asarray(qvel64, jnp.float32)
        state, info = plan_iterations(self.planner, carry.state, params,
                                      [self.domain_models(setup)], qpos64, qvel64, keys,
                                      batched=False)
        new_state, u, errors, best = fns["post"](state, info, qpos, qvel, params)
        u64 = np.asarray(u, np.float64)
        data, qs, vs, bad = self._execute(setup, carry.data, u64)
        cost = fns["exec_cost"](jnp.asarray(qs, jnp.float32), jnp.asarray(vs, jnp.float32),
                                u, params.task)
        record = step_record(cost, errors, qpos, u, best, info, np.bool_(bad))
        return Carry(data, new_state, key), record

    def final_qpos(self, carry: Carry) -> jax.Array:
        """The executed state's positions at the end of a carry ``(nq,)`` (float32)."""
        return jnp.asarray(self._qpos_qvel(carry.data)[0], jnp.float32)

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
            state, info = plan_iterations(self.planner, state, params, groups, qpos64,
                                          qvel64, ks, batched=True)
            state, u, errors, best = fns["post_s"](state, info, qpos, qvel, params)
            u64 = np.asarray(u, np.float64)
            ex = [self._execute(setups[s], data[s], u64[s]) for s in range(S)]
            data = [e[0] for e in ex]
            qs = jnp.asarray(np.stack([e[1] for e in ex]), jnp.float32)
            vs = jnp.asarray(np.stack([e[2] for e in ex]), jnp.float32)
            cost = fns["exec_cost_s"](qs, vs, u, params.task)
            bad = np.array([e[3] for e in ex], bool)
            records.append(step_record(cost, errors, qpos, u, best, info, bad))
        recs = jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *records)  # (S, N, ...)
        final_qpos = jnp.stack([jnp.asarray(self._qpos_qvel(d)[0], jnp.float32)
                                for d in data])
        nv = self.exec_model.nv
        err = jax.vmap(lambda q: self.planner.task.errors(q, jnp.zeros(nv)))(final_qpos)
        return EpisodeResult(recs, final_qpos, err["position"], err["orientation"])

    def run_cells(self, keys: jax.Array, params: PlannerParams) -> EpisodeResult:
        """Several cells, ``params`` stacked with a leading cell axis ``C``: results
        ``(C, S, ...)`` (one :meth:`run` per cell; the host has no cell batching)."""
        C = int(jax.tree.leaves(params)[0].shape[0])
        outs = [self.run(keys, jax.tree.map(lambda x, c=c: x[c], params)) for c in range(C)]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *outs)

    def compiled_run(self) -> Any:
        """``self.run`` (host episodes are not jitted as a whole; the parts are)."""
        return self.run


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


def build_host_episode(cfg: Any, risks: Sequence[RiskOperator] | None = None,
                       comps: Any = None) -> HostEpisode:
    """:func:`riskdr_core.build_episode` for a config whose backend is a host backend."""
    from riskdr_core.experiment import build
    episode = build.build_episode(cfg, risks=risks, comps=comps)
    if not isinstance(episode, HostEpisode):
        raise ValueError("build_host_episode needs a host backend (e.g. mujoco); "
                         "riskdr_core.build_episode builds any episode")
    return episode


__all__ = ["HostEpisode", "build_host_episode", "diverged_data", "host_plan_step",
           "make_host_episode", "plan_iterations", "planner_fns"]
