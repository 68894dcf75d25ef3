"""The protocols of Algorithm 1, as small frozen records of pure functions.

Shapes used throughout (see ``docs/concepts.md``):

* ``K``: number of sampled control tapes per replan,
* ``R``: number of randomized domains (``R = 0`` plans on the nominal model, which the
  planner treats as one domain),
* ``H``: planner steps per horizon, ``n``: spline knots, ``nu``: controls.

Every protocol follows the optax / evosax pattern: *static* choices are closed over by the
factory that builds the record, *float hyper-parameters* live in a ``params`` pytree that is
passed explicitly to every function. Changing a param therefore never recompiles and params
can be ``vmap``-ed over. None of these records is itself a pytree: they are hashable
descriptions of a computation, never traced.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from riskdr_core.camera import CameraPreset, check_camera
from riskdr_core.observers import Observer
from riskdr_core.task_errors import ErrorSpec, check_errors, declared_specs, inferred_specs

if TYPE_CHECKING:  # the record of riskdr_core.spc.rollout, for annotations only
    from riskdr_core.spc.rollout import Rollout

Array = jax.Array
Params = Any  # a pytree of (mostly scalar float) arrays
PRNGKey = jax.Array


def as_params(params: Params) -> Params:
    """Turn Python floats of a params pytree into float32 arrays (so they trace, not bake)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(float)), params)

# ------------------------------------------------------------- the records' function types
# One ``typing.Protocol`` per function field (as optax's ``TransformUpdateFn``): what a
# plugin's function takes and returns, with the shapes.
class AggregateFn(Protocol):
    """``aggregate(costs (K, R), params) -> scores (K,)``: pure, permutation invariant over
    the domain axis."""

    def __call__(self, costs: Array, params: Params) -> Array: ...


class WeightsFn(Protocol):
    """``weights(scores (K,), params) -> weights (K,)``: non-negative and finite."""

    def __call__(self, scores: Array, params: Params) -> Array: ...


class InitFn(Protocol):
    """``init(mean (n, nu), params) -> SPCState``."""

    def __call__(self, mean: Array, params: Params) -> SPCState: ...


class AskFn(Protocol):
    """``ask(key, state, params, num_samples) -> samples (K, n, nu)``; ``num_samples`` is a
    static int, sample 0 the nominal."""

    def __call__(self, key: PRNGKey, state: SPCState, params: Params, num_samples: int
                 ) -> Array: ...


class TellFn(Protocol):
    """``tell(state, samples (K, n, nu), scores (K,), params) -> (SPCState, SPCInfo)``."""

    def __call__(self, state: SPCState, samples: Array, scores: Array, params: Params
                 ) -> tuple[SPCState, SPCInfo]: ...


class WarmStartFn(Protocol):
    """``warm_start(state, params) -> SPCState``: between two replans."""

    def __call__(self, state: SPCState, params: Params) -> SPCState: ...


class SampleFn(Protocol):
    """``sample(key, model, num) -> theta``: randomized fields, leaves ``(num, ...)``."""

    def __call__(self, key: PRNGKey, model: Any, num: int) -> Mapping[str, Array]: ...


class MakeModelFn(Protocol):
    """``make_model(timestep) -> mujoco.MjModel``: the nominal model at that step size."""

    def __call__(self, timestep: float) -> Any: ...


class RunningCostFn(Protocol):
    """``running_cost(qpos (nq,), qvel (nv,), ctrl (nu,), params) -> ()``."""

    def __call__(self, qpos: Array, qvel: Array, ctrl: Array, params: Params) -> Array: ...


class TerminalCostFn(Protocol):
    """``terminal_cost(qpos (nq,), qvel (nv,), params) -> ()``."""

    def __call__(self, qpos: Array, qvel: Array, params: Params) -> Array: ...


class InitialStateFn(Protocol):
    """``initial_state(key) -> (qpos (nq,), qvel (nv,))``: jittable, collision-free."""

    def __call__(self, key: PRNGKey) -> tuple[Array, Array]: ...


class ErrorsFn(Protocol):
    """``errors(qpos (nq,), qvel (nv,)) -> {name: ()}``: the task's declared errors."""

    def __call__(self, qpos: Array, qvel: Array) -> dict[str, Array]: ...


class RegionFn(Protocol):
    """``goal_reached(errors)`` / ``failed(errors) -> bool ()``, given every declared
    error."""

    def __call__(self, errors: dict[str, Array]) -> Array: ...


class MakeRolloutFn(Protocol):
    """``make_rollout(task, mj_model, fields) -> riskdr_core.Rollout`` for the planner's
    native model and the names of its randomized fields."""

    def __call__(self, task: Task, mj_model: Any, fields: tuple[str, ...]) -> Rollout: ...


class ExecutorRunFn(Protocol):
    """``run(units, commit, log) -> None`` (see :class:`Executor`)."""

    def __call__(self, units: Any, commit: Callable[[Any], bool],
                 log: Callable[[str], None]) -> None: ...



# --------------------------------------------------------------------------- risk operators
@dataclass(frozen=True, eq=False)
class RiskOperator:
    """Aggregates per-domain **total** costs of each tape into one score.

    ``aggregate(costs, params)`` maps ``costs`` of shape ``(K, R)`` to ``(K,)``; it must be
    pure, jittable and permutation invariant over the domain axis.

    Calling the operator applies its default ``params``: ``op(costs)`` or
    ``op(costs, params)``.
    """

    name: str
    aggregate: AggregateFn
    params: Params = field(default_factory=dict)
    summary: str = ""

    def __call__(self, costs: Array, params: Params | None = None) -> Array:
        costs = jnp.asarray(costs)
        if costs.ndim != 2 or costs.shape[1] == 0:
            raise ValueError(f"risk operator {self.name!r} expects costs of shape (K, R) "
                             f"with R >= 1, got shape {costs.shape} (R = 0, the nominal "
                             "model, is passed as one domain)")
        return self.aggregate(costs, self.params if params is None else params)


# ---------------------------------------------------------------------- SPC update weights
@dataclass(frozen=True, eq=False)
class UpdateWeight:
    """The weighting function g of Eq. (3).

    ``weights(scores, params)`` maps aggregated costs of shape ``(K,)`` (lower is better,
    non-finite entries possible) to non-negative, finite weights of shape ``(K,)`` that are
    not all zero whenever at least one score is finite. They need not be normalized.
    """

    name: str
    weights: WeightsFn
    params: Params = field(default_factory=dict)
    summary: str = ""

    def __call__(self, scores: Array, params: Params | None = None) -> Array:
        return self.weights(jnp.asarray(scores), self.params if params is None else params)


# ------------------------------------------------------------------------ SPC algorithms
class SPCState(NamedTuple):
    """State of an SPC algorithm (a pytree).

    Attributes:
      mean: nominal knots, shape ``(n, nu)``.
      std: per-knot sampling std, shape ``(n, nu)`` (constant for PS / MPPI, adapted by CEM).
      opt_state: state of the optax transformation applied to the update direction.
      extra: algorithm-specific state (any pytree, ``()`` if unused).
    """

    mean: Array
    std: Array
    opt_state: Any
    extra: Any = ()


class SPCInfo(NamedTuple):
    """What ``tell`` reports: the normalized weights ``(K,)`` and the chosen index."""

    weights: Array
    best_index: Array


@dataclass(frozen=True, eq=False)
class SPCAlgorithm:
    """A sampling-based predictive control update, as pure ``init / ask / tell``.

    * ``init(mean (n, nu), params) -> SPCState``
    * ``ask(key, state, params, num_samples) -> samples (K, n, nu)``; ``num_samples`` is a
      static Python int. Sample 0 should be the current nominal, so it is always a candidate.
    * ``tell(state, samples (K, n, nu), scores (K,), params) -> (SPCState, SPCInfo)``;
      scores are the risk-aggregated costs (lower is better, non-finite = invalid).
    * ``warm_start(state, params) -> SPCState`` (optional): the receding-horizon step between
      two replans, applied by the planner after it time-shifts ``state.mean`` (e.g. to let an
      adapted std or covariance return toward its initial value). ``None`` carries the state
      over unchanged.

    ``params`` is the algorithm's pytree of float hyper-parameters (e.g. ``sigma``).
    """

    name: str
    init: InitFn
    ask: AskFn
    tell: TellFn
    params: Params = field(default_factory=dict)
    summary: str = ""
    warm_start: WarmStartFn | None = None


# ------------------------------------------------------------------- domain randomization
@dataclass(frozen=True, eq=False)
class DomainSampler:
    """Draws randomized model parameters θ ~ D.

    ``sample(key, model, num) -> theta`` where ``model`` is the nominal ``mjx.Model`` and
    ``theta`` maps model field names (e.g. ``"geom_friction"``) to arrays of shape
    ``(num, *field.shape)``. Only randomized fields appear in ``theta``; see
    :func:`riskdr_core.spc.domains.batch_model` for turning it into a batched model with
    ``in_axes``. The same ``theta`` applies to any timestep of the same model.

    ``sample_true(key, model, 1)``, if given, draws each seed's true model θ* (the model
    the episode executes on) from rules of its own; None (the default): θ* is one draw of
    ``sample``. Either way it uses a key of its own (``riskdr_core.episode.core.seed_setup``),
    apart from the planner's ``R`` domains.
    """

    name: str
    sample: SampleFn
    summary: str = ""
    describe: Callable[[], str] | None = None
    sample_true: SampleFn | None = None

    def draw_true(self, key: PRNGKey, model: Any, num: int = 1) -> Mapping[str, Array]:
        """``num`` true models θ* (``sample_true``, else ``sample``): ``{field: (num, ...)}``."""
        return (self.sample_true or self.sample)(key, model, num)


# ------------------------------------------------------------------------------- tasks
@dataclass(frozen=True, eq=False)
class Task:
    """A control task on a MuJoCo model.

    * ``make_model(timestep) -> mujoco.MjModel`` (the nominal model at that step size),
    * ``running_cost(qpos (nq,), qvel (nv,), ctrl (nu,), params) -> ()``,
    * ``terminal_cost(qpos, qvel, params) -> ()``,
    * ``initial_state(key) -> (qpos (nq,), qvel (nv,))``: jittable, collision-free,
    * ``errors(qpos, qvel) -> dict[str, ()]``: task-space errors, non-negative scalars with
      exactly the names of ``error_specs``; the metrics, tables and figures report them,
    * ``error_specs``: the errors the task declares (:class:`ErrorSpec`: name, unit, goal
      bound, description), in the order reports show them; at least one. The first is the
      task's headline error,
    * ``goal_reached(errors: dict) -> bool ()``: the goal region (see the task's docs),
      given every declared error; ``riskdr_core.goal_region(*error_specs)`` builds the usual
      one (every error with a ``goal`` below it).
    * ``failed(errors: dict) -> bool ()`` or None: the failure region (e.g. an object
      dropped out of reach), given every declared error. A trial whose errors enter it at
      any replan, or at the end, has ``failed`` and is never a success, even if it reached
      the goal before. None (the default): the task has no failure test.
    * ``trace_sites``: names of bodies or sites whose paths ``riskdr view`` draws for every
      sampled tape in every domain; empty (the default) means every body but the world.
    * ``camera``: the :class:`~riskdr_core.camera.CameraPreset` ``riskdr view`` opens with
      (world coordinates); None (the default): a view fitted to the scene.
    * ``provenance``: what the task was built from that its config names but does not hold,
      as JSON values (the ``mjcf`` task: ``{"model": path, "model_sha256": hex}``). A study
      records it per cell in ``study.json`` and refuses to resume cells whose task's
      provenance changed; ``riskdr run`` writes it into ``config.json``; the report shows
      it. Empty (the default): nothing to record.

    Costs read positions/velocities only, so every simulation backend can evaluate them.

    Raises:
      PluginLoadError: ``error_specs`` is not a sequence of :class:`ErrorSpec` or names an
        error twice (one line, naming the task). Left empty, as tasks written for riskdr
        0.2 do, the names ``errors`` returns are used, with a DeprecationWarning.
    """

    name: str
    make_model: MakeModelFn
    running_cost: RunningCostFn
    terminal_cost: TerminalCostFn
    initial_state: InitialStateFn
    errors: ErrorsFn
    goal_reached: RegionFn
    params: Params = field(default_factory=dict)
    default_sampler: str = "uniform"
    summary: str = ""
    render_camera: str | None = None
    trace_sites: tuple[str, ...] = ()
    failed: RegionFn | None = None
    error_specs: tuple[ErrorSpec, ...] = ()
    provenance: Mapping[str, Any] = field(default_factory=dict)
    camera: CameraPreset | None = None

    def __post_init__(self) -> None:
        check_camera(self.name, self.camera)
        specs = self.error_specs
        if isinstance(specs, tuple | list) and not specs:  # a task written for riskdr 0.2
            specs = inferred_specs(self.name, self.initial_state, self.errors)
        object.__setattr__(self, "error_specs", declared_specs(self.name, specs))

    @property
    def error_names(self) -> tuple[str, ...]:
        """The declared errors' names, in order."""
        return tuple(s.name for s in self.error_specs)

    def check_errors(self, errors: Mapping[str, Any]) -> None:
        """Check that ``errors`` (what ``errors(qpos, qvel)`` returned, values or shapes)
        has exactly the declared names, each a scalar (raises ``PluginLoadError``, one line;
        :func:`riskdr_core.task_errors.check_errors`)."""
        check_errors(self.name, self.error_names, errors)


# ---------------------------------------------------------------------------- backends
@dataclass(frozen=True, eq=False)
class Backend:
    """A rollout engine. See :mod:`riskdr_core.spc.rollout` for the semantics both share.

    ``make_rollout(task, mj_model, fields) -> riskdr_core.Rollout`` (:class:`MakeRolloutFn`)
    for the planner's model ``mj_model`` whose domains randomize the model fields
    ``fields``. The rollout's ``run(models, qpos (nq,), qvel (nv,), controls (K, H, nu),
    task_params)`` returns ``(running (K, R, H), terminal (K, R))``: step ``t`` costs
    ``running_cost(x_t, u_t)`` and ``terminal`` is evaluated on ``x_H``. ``jittable``
    declares, before any rollout is built, whether ``run`` can be traced by JAX (MJX, Warp)
    or runs on the host (native MuJoCo); the rollout it makes must say the same
    (:attr:`riskdr_core.Rollout.jittable`; a backend whose rollout disagrees is refused by
    name when the episode is built).
    """

    name: str
    make_rollout: MakeRolloutFn
    jittable: bool = True
    summary: str = ""


# ---------------------------------------------------------------------------- executors
@dataclass(frozen=True, eq=False)
class Executor:
    """Runs a study's work units somewhere and hands the finished cells to the driver.

    ``run(units, commit, log)``: ``units`` is a sequence of
    :class:`riskdr_core.study.executor.WorkUnit` (one per compile group with unfinished
    cells); the executor runs each unit's cells (in any order, in this process or
    elsewhere; :func:`riskdr_core.study.executor.run_unit` runs one in a worker) and calls
    ``commit(result)`` in the calling process with each finished
    :class:`riskdr_core.study.executor.CellResult`. ``commit`` writes the cell atomically
    and returns False for a cell that is already committed (a duplicate is dropped), so a
    unit may be retried. ``log(message)`` prints a note. ``run`` returns when every unit is
    done and raises if one cannot be done (the cells committed so far stay committed).

    ``in_process`` says whether the cells are computed in the calling process. An executor
    whose workers compute them elsewhere sets it False: the driver then keeps its own JAX on
    the CPU, so that it does not preallocate the memory of a GPU its workers use.
    """

    name: str
    run: ExecutorRunFn
    summary: str = ""
    in_process: bool = True


PROTOCOLS: dict[str, type] = {
    "risk": RiskOperator,
    "weights": UpdateWeight,
    "spc": SPCAlgorithm,
    "samplers": DomainSampler,
    "tasks": Task,
    "backends": Backend,
    "executors": Executor,
    "observers": Observer,
}
