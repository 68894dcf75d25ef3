"""The planner step of Algorithm 1, as pure functions.

One replan (``Planner.step``), for each of ``iterations`` iterations:

1. ``samples = spc.ask(key, state, params.spc, K)``: ``K`` knot tapes ``(K, n, nu)`` around
   the nominal (sample 0 is the nominal), clipped to the actuator limits;
2. ``controls = M @ samples``: the tapes on the planner's ``dt`` grid, ``(K, H, nu)``;
3. roll each tape out in each of the ``R`` domains: running costs ``(K, R, H)`` and
   terminal costs ``(K, R)`` (:mod:`riskdr_core.spc.rollout`);
4. reduce with the risk operator: ``scores (K,)``. Mode ``"total"`` (default, the paper's
   equations) applies it to per-domain totals ``J (K, R)``; mode ``"per_step"`` applies it
   to the ``R`` costs of each time step (terminal cost as one more step) and sums over time,
   which is what some implementations do; for ``max``/``VaR``/``CVaR`` it is *not* the risk
   of the total;
5. ``state = spc.tell(state, samples, scores, params.spc)``: the weighted update of Eq. (3).

Non-finite rollouts (exploding contacts) get non-finite scores, which the update weights
rank last and never choose; if every tape is non-finite the nominal is kept and
``PlannerInfo.all_nonfinite`` is set.

Static sizes live in :class:`PlannerSpec`; floats live in :class:`PlannerParams`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.protocols import RiskOperator, SPCAlgorithm, SPCState, Task
from riskdr_core.spc import spline
from riskdr_core.spc.config import PlannerConfig
from riskdr_core.spc.rollout import Rollout

RiskMode = Literal["total", "per_step"]


_PLANNER = PlannerConfig()  # the defaults of PlannerSpec are PlannerConfig's
_PLANNER_KEYS = {"num_samples": "samples", "horizon": "horizon", "dt": "dt",
                 "num_knots": "knots", "interpolation": "interpolation",
                 "iterations": "iterations", "risk_mode": "risk_mode"}
"""PlannerSpec's attributes -> their ``[planner]`` keys."""


@dataclass(frozen=True)
class PlannerSpec:
    """Static planner sizes (changing them recompiles).

    Made from a validated ``[planner]`` table with :meth:`from_config`; its defaults are
    :class:`~riskdr_core.spc.config.PlannerConfig`'s (one set of defaults), so
    ``PlannerSpec(num_samples=32, horizon=0.3)`` works for library code too.

    Attributes:
      num_samples: K, tapes per iteration.
      horizon: T in seconds.
      dt: the planner model's timestep; ``H = round(T / dt)`` steps.
      num_knots: n spline knots.
      interpolation: ``"zero"``, ``"linear"`` or ``"cubic"``.
      iterations: SPC iterations per replan.
      risk_mode: ``"total"`` or ``"per_step"``.
    """

    num_samples: int = _PLANNER.samples
    horizon: float = _PLANNER.horizon
    dt: float = _PLANNER.dt
    num_knots: int = _PLANNER.knots
    interpolation: spline.Interpolation = _PLANNER.interpolation
    iterations: int = _PLANNER.iterations
    risk_mode: RiskMode = _PLANNER.risk_mode

    @classmethod
    def from_config(cls, config: PlannerConfig) -> PlannerSpec:
        """The spec of a (validated) ``[planner]`` table."""
        return cls(**{a: getattr(config, k) for a, k in _PLANNER_KEYS.items()})

    @property
    def num_steps(self) -> int:
        return round(self.horizon / self.dt)

    def validate(self) -> None:
        """Check a spec made by hand against :class:`~riskdr_core.spc.config.PlannerConfig`
        (the one set of rules; a spec made by :meth:`from_config` passes).

        Raises:
          ValueError: one line naming the field (by its ``[planner]`` key) and the rule.
        """
        from riskdr_core.validation import check_spec

        check_spec(self, PlannerConfig, _PLANNER_KEYS, "planner spec")


class PlannerParams(NamedTuple):
    """Traced hyper-parameters: changing them never recompiles; vmappable.

    Attributes:
      risk: a tuple with the params of each risk operator of the planner's bank.
      risk_index: which operator of the bank scores the tapes (int32 scalar).
      spc: the SPC algorithm's params.
      task: the task's cost params.
    """

    risk: tuple[Any, ...]
    risk_index: jax.Array
    spc: Any
    task: Any


class PlannerInfo(NamedTuple):
    """Diagnostics of one replan (of its last iteration).

    Attributes:
      costs: per-domain total costs ``(K, R)``.
      scores: risk-aggregated costs ``(K,)``.
      weights: normalized update weights ``(K,)``.
      best_index: the lowest finite score's index ``()``.
      nonfinite: number of tapes with a non-finite score ``()``, summed over iterations.
      all_nonfinite: whether, in some iteration, every tape was non-finite and the nominal
        was kept ``()``.
      nonfinite_costs: number of rollouts (tape × domain) with a non-finite total cost
        ``()``, summed over iterations: with ``nonfinite`` it tells a risk operator that
        returns non-finite scores for finite costs from rollouts that blew up.
    """

    costs: jax.Array
    scores: jax.Array
    weights: jax.Array
    best_index: jax.Array
    nonfinite: jax.Array
    all_nonfinite: jax.Array
    nonfinite_costs: Any = 0


class Evaluate(Protocol):
    """The rollout stage of the replan loop: ``controls (..., K, H, nu) -> (running (..., K,
    R, H), terminal (..., K, R))``, the per-domain costs of each tape (leading seed axes as
    the caller's stages have them)."""

    def __call__(self, controls: jax.Array) -> tuple[jax.Array, jax.Array]: ...


class ProposeFn(Protocol):
    """``propose(state, params, key) -> (samples (K, n, nu), controls (K, H, nu))``."""

    def __call__(self, state: SPCState, params: PlannerParams, key: jax.Array
                 ) -> tuple[jax.Array, jax.Array]: ...


class UpdateFn(Protocol):
    """``update(state, params, samples, running, terminal) -> (state, PlannerInfo)``."""

    def __call__(self, state: SPCState, params: PlannerParams, samples: jax.Array,
                 running: jax.Array, terminal: jax.Array) -> tuple[SPCState, PlannerInfo]: ...


class PlannerStages(NamedTuple):
    """How the loop's two JAX stages run: as they are (inside a caller's ``jit``), jitted
    for a host loop, or jitted and ``vmap``-ed over seeds."""

    propose: ProposeFn
    update: UpdateFn


def aggregate(risks: Sequence[RiskOperator], index: jax.Array, params: Sequence[Any],
              running: jax.Array, terminal: jax.Array, mode: RiskMode = "total") -> jax.Array:
    """Risk-aggregate rollout costs into tape scores.

    Args:
      risks: the operator bank; ``index`` selects one (``lax.switch``, so every operator of
        the bank shares one compiled planner).
      params: the params of each operator of the bank.
      running: ``(K, R, H)`` running costs; terminal: ``(K, R)``.
      mode: ``"total"``: ``risk(Σ_t running + terminal)``; ``"per_step"``:
        ``Σ_t risk(running_t) + risk(terminal)``.

    Returns:
      scores ``(K,)``.
    """

    def apply(op: RiskOperator, p: Any) -> jax.Array:
        if mode == "total":
            return op.aggregate(running.sum(-1) + terminal, p)
        steps = jnp.concatenate([running, terminal[..., None]], axis=-1)  # (K, R, H+1)
        per_step = jax.vmap(op.aggregate, in_axes=(2, None), out_axes=1)(steps, p)
        return per_step.sum(-1)

    if len(risks) == 1:
        return apply(risks[0], params[0])
    branches = [lambda ps, op=op, i=i: apply(op, ps[i]) for i, op in enumerate(risks)]
    return jax.lax.switch(index, branches, tuple(params))


def plugin_params(risks: Sequence[RiskOperator], spc: SPCAlgorithm, task: Task,
                  risk_index: int = 0) -> PlannerParams:
    """The plugins' own params as :class:`PlannerParams` of float32 arrays (what
    :meth:`Planner.default_params` returns, without building a planner)."""
    cast = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    return PlannerParams(risk=tuple(cast(r.params) for r in risks),
                         risk_index=jnp.asarray(risk_index, jnp.int32),
                         spc=cast(spc.params), task=cast(task.params))


@dataclass(frozen=True, eq=False)
class Planner:
    """Algorithm 1's planner for one task, backend rollout, risk bank and SPC algorithm.

    Build it with :func:`make_planner`; its functions are pure and jittable (for jittable
    backends): :meth:`init`, :meth:`shift`, :meth:`propose`, :meth:`update`, :meth:`step`.
    """

    spec: PlannerSpec
    task: Task
    rollout: Rollout
    risks: tuple[RiskOperator, ...]
    spc: SPCAlgorithm
    ctrl_low: np.ndarray
    ctrl_high: np.ndarray
    grid: np.ndarray  # (H, n)

    @property
    def nu(self) -> int:
        return int(self.ctrl_low.shape[0])

    def default_params(self, risk_index: int = 0) -> PlannerParams:
        """The plugins' default params, as float arrays (:func:`plugin_params`)."""
        return plugin_params(self.risks, self.spc, self.task, risk_index)

    def init(self, params: PlannerParams, mean: jax.Array | None = None) -> SPCState:
        """Initial SPC state: nominal knots ``(n, nu)`` (zeros, clipped to limits, if None)."""
        if mean is None:
            mean = jnp.clip(jnp.zeros((self.spec.num_knots, self.nu)), self.ctrl_low,
                            self.ctrl_high)
        return self.spc.init(jnp.asarray(mean, jnp.float32), params.spc)

    def shift(self, state: SPCState, delta: float, params: PlannerParams | None = None
              ) -> SPCState:
        """Warm start: the nominal tape time-shifted by ``delta`` seconds (static).

        With ``params``, the algorithm's ``warm_start`` (if it has one) then prepares the rest
        of its state for the next replan (e.g. re-inflates an adapted std toward σ).
        """
        S = spline.shift_matrix(self.spec.num_knots, self.spec.horizon,
                                self.spec.interpolation, float(delta))
        state = state._replace(mean=jnp.asarray(S) @ state.mean)
        if self.spc.warm_start is not None:
            if params is None:
                warnings.warn("Planner.shift without params skips the algorithm's warm_start "
                              "(its search distribution is carried over unchanged); pass the "
                              "planner params", RuntimeWarning, stacklevel=2)
            else:
                state = self.spc.warm_start(state, params.spc)
        return state

    def controls(self, knots: jax.Array) -> jax.Array:
        """Knots ``(..., n, nu)`` on the planner grid: ``(..., H, nu)``, clipped."""
        u = jnp.einsum("hn,...nu->...hu", jnp.asarray(self.grid), knots)
        return jnp.clip(u, self.ctrl_low, self.ctrl_high)

    def propose(self, state: SPCState, params: PlannerParams, key: jax.Array
                ) -> tuple[jax.Array, jax.Array]:
        """Sample tapes: knots ``(K, n, nu)`` (clipped) and controls ``(K, H, nu)``."""
        samples = self.spc.ask(key, state, params.spc, self.spec.num_samples)
        samples = jnp.clip(samples, self.ctrl_low, self.ctrl_high)
        return samples, self.controls(samples)

    def update(self, state: SPCState, params: PlannerParams, samples: jax.Array,
               running: jax.Array, terminal: jax.Array
               ) -> tuple[SPCState, PlannerInfo]:
        """Score rollouts and apply the SPC update. Shapes as in :func:`aggregate`."""
        scores = aggregate(self.risks, params.risk_index, params.risk, running, terminal,
                           self.spec.risk_mode)
        finite = jnp.isfinite(scores)
        scores = jnp.where(finite, scores, jnp.inf)
        new_state, sinfo = self.spc.tell(state, samples, scores, params.spc)
        costs = running.sum(-1) + terminal
        info = PlannerInfo(costs=costs, scores=scores,
                           weights=sinfo.weights, best_index=sinfo.best_index,
                           nonfinite=jnp.sum(~finite), all_nonfinite=~jnp.any(finite),
                           nonfinite_costs=jnp.sum(~jnp.isfinite(costs)))
        return new_state, info

    def stages(self) -> PlannerStages:
        """The loop's two JAX stages, as they are (traced inside a caller's ``jit``)."""
        return PlannerStages(propose=self.propose, update=self.update)

    def step(self, state: SPCState, params: PlannerParams, evaluate: Evaluate,
             keys: jax.Array, *legacy: Any, stages: PlannerStages | None = None
             ) -> tuple[SPCState, PlannerInfo]:
        """One replan: ``iterations`` rounds of propose → ``evaluate`` → update.

        This is the only replan loop: the jitted episode passes the backend's rollout
        (:meth:`evaluator`), the host episode a host call and jitted ``stages``
        (:func:`riskdr_core.episode.host.host_stages`), the viewer's tracer a recording
        wrapper; a real-time loop may pass its own.

        Args:
          state: the SPC state (leading axes allowed where ``stages`` are vmapped).
          params: the planner params.
          evaluate: :class:`Evaluate`, ``controls (..., K, H, nu) -> (running (..., K, R,
            H), terminal (..., K, R))``.
          keys: ``(..., iterations, 2)`` from :func:`replan_keys` (the one key schedule).
          stages: how propose and update run (default: as they are, for tracing inside a
            caller's ``jit``; a host loop passes jitted ones).

        Returns:
          the updated state and the last iteration's :class:`PlannerInfo`, with
          ``nonfinite`` and ``nonfinite_costs`` summed and ``all_nonfinite`` or-ed over the
          iterations.

        The 0.2 form ``step(state, params, models, qpos, qvel, key)`` (a jittable rollout,
        ``key`` split into the iterations) still works, with a DeprecationWarning.
        """
        if legacy:  # 0.2: step(state, params, models, qpos, qvel, key)
            if len(legacy) != 2:
                raise TypeError("Planner.step(state, params, evaluate, keys, stages=None)")
            warnings.warn("Planner.step(state, params, models, qpos, qvel, key) is "
                          "deprecated: pass planner.evaluator(models, qpos, qvel, params) "
                          "and replan_keys(key, iterations)[1] (riskdr 0.3)",
                          DeprecationWarning, stacklevel=2)
            models, qpos, (qvel, key) = evaluate, keys, legacy
            evaluate = self.evaluator(models, qpos, qvel, params)
            keys = iteration_keys(key, self.spec.iterations)
        stages = stages or self.stages()
        nonfinite, bad_costs, all_bad, info = 0, 0, False, None
        for i in range(self.spec.iterations):
            samples, controls = stages.propose(state, params, keys[..., i, :])
            running, terminal = evaluate(controls)
            state, info = stages.update(state, params, samples, running, terminal)
            nonfinite = nonfinite + info.nonfinite
            bad_costs = bad_costs + info.nonfinite_costs
            all_bad = all_bad | info.all_nonfinite
        assert info is not None
        return state, info._replace(nonfinite=nonfinite, all_nonfinite=all_bad,
                                    nonfinite_costs=bad_costs)

    def evaluator(self, models: Any, qpos: jax.Array, qvel: jax.Array,
                  params: PlannerParams) -> Evaluate:
        """The jitted path's :class:`Evaluate`: the rollout's ``run`` in ``models`` from
        ``(qpos (nq,), qvel (nv,))`` with the task's params."""
        run = self.rollout.run

        def evaluate(controls: jax.Array) -> tuple[jax.Array, jax.Array]:
            return run(models, qpos, qvel, controls, params.task)

        return evaluate


# --------------------------------------------------------------------------- the key schedule
def iteration_keys(key: jax.Array, iterations: int) -> jax.Array:
    """A replan's key split into one key per SPC iteration: ``(iterations, 2)``."""
    return jax.random.split(key, iterations)


def replan_keys(key: jax.Array, iterations: int) -> tuple[jax.Array, jax.Array]:
    """The key schedule of every replan loop (jitted, host, traced, real time).

    An episode's carry key becomes the next replan's carry key and this replan's iteration
    keys ``(iterations, 2)``, which :meth:`Planner.step` takes: ``key, k = split(key)``, then
    ``split(k, iterations)``. Vmap it for several seeds.
    """
    key, k_step = jax.random.split(key)
    return key, iteration_keys(k_step, iterations)


def control_limits(mj_model: Any) -> tuple[np.ndarray, np.ndarray]:
    """Actuator control limits ``(nu,)`` each; raises if any actuator is unbounded."""
    limited = np.asarray(mj_model.actuator_ctrllimited, bool)
    rng = np.asarray(mj_model.actuator_ctrlrange, np.float32)
    if mj_model.nu == 0:
        raise ValueError("the task's model has no actuators")
    if not limited.all() or not np.isfinite(rng).all() or (rng[:, 0] >= rng[:, 1]).any():
        bad = [i for i in range(mj_model.nu) if not limited[i] or rng[i, 0] >= rng[i, 1]]
        raise ValueError(f"actuators {bad} have no control limits (set ctrllimited and "
                         "ctrlrange): sampling-based planning needs bounded controls")
    return rng[:, 0], rng[:, 1]


def make_planner(spec: PlannerSpec, task: Task, rollout: Rollout,
                 risks: Sequence[RiskOperator] | RiskOperator, spc: SPCAlgorithm,
                 mj_model: Any) -> Planner:
    """Build a :class:`Planner` (validates ``spec`` and the model's control limits)."""
    spec.validate()
    if isinstance(risks, RiskOperator):
        risks = (risks,)
    low, high = control_limits(mj_model)
    grid = spline.grid_matrix(spec.num_knots, spec.horizon, spec.interpolation, spec.dt,
                              spec.num_steps)
    return Planner(spec=spec, task=task, rollout=rollout, risks=tuple(risks), spc=spc,
                   ctrl_low=low, ctrl_high=high, grid=grid)
