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
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.protocols import RiskOperator, SPCAlgorithm, SPCState, Task
from riskdr_core.spc import spline
from riskdr_core.spc.rollout import Rollout

RiskMode = Literal["total", "per_step"]


@dataclass(frozen=True)
class PlannerSpec:
    """Static planner sizes (changing them recompiles).

    Attributes:
      num_samples: K, tapes per iteration.
      horizon: T in seconds.
      dt: the planner model's timestep; ``H = round(T / dt)`` steps.
      num_knots: n spline knots.
      interpolation: ``"zero"``, ``"linear"`` or ``"cubic"``.
      iterations: SPC iterations per replan.
      risk_mode: ``"total"`` or ``"per_step"``.
    """

    num_samples: int = 128
    horizon: float = 0.5
    dt: float = 0.01
    num_knots: int = 6
    interpolation: spline.Interpolation = "zero"
    iterations: int = 1
    risk_mode: RiskMode = "total"

    @property
    def num_steps(self) -> int:
        return round(self.horizon / self.dt)

    def validate(self) -> None:
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {self.num_samples}")
        if self.dt <= 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.num_steps < 1:
            raise ValueError(f"horizon {self.horizon} s is shorter than one planner step "
                             f"(dt = {self.dt} s)")
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if self.risk_mode not in ("total", "per_step"):
            raise ValueError(f"risk_mode must be 'total' or 'per_step', got {self.risk_mode!r}")
        spline.knot_times(self.num_knots, self.horizon, self.interpolation)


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
    """

    costs: jax.Array
    scores: jax.Array
    weights: jax.Array
    best_index: jax.Array
    nonfinite: jax.Array
    all_nonfinite: jax.Array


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
        """The plugins' default params, as float arrays."""
        cast = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
        return PlannerParams(risk=tuple(cast(r.params) for r in self.risks),
                             risk_index=jnp.asarray(risk_index, jnp.int32),
                             spc=cast(self.spc.params), task=cast(self.task.params))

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
        info = PlannerInfo(costs=running.sum(-1) + terminal, scores=scores,
                           weights=sinfo.weights, best_index=sinfo.best_index,
                           nonfinite=jnp.sum(~finite), all_nonfinite=~jnp.any(finite))
        return new_state, info

    def step(self, state: SPCState, params: PlannerParams, models: Any, qpos: jax.Array,
             qvel: jax.Array, key: jax.Array) -> tuple[SPCState, PlannerInfo]:
        """One replan from ``(qpos, qvel)`` over the domains ``models`` (jittable backends)."""
        nonfinite = jnp.zeros((), jnp.int32)
        all_bad = jnp.zeros((), bool)
        info = None
        for key_i in jax.random.split(key, self.spec.iterations):
            samples, controls = self.propose(state, params, key_i)
            running, terminal = self.rollout.run(models, qpos, qvel, controls, params.task)
            state, info = self.update(state, params, samples, running, terminal)
            nonfinite = nonfinite + info.nonfinite
            all_bad = all_bad | info.all_nonfinite
        return state, info._replace(nonfinite=nonfinite, all_nonfinite=all_bad)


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
