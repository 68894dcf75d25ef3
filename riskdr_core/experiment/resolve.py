"""One resolution step: a validated :class:`~riskdr_core.experiment.config.RunConfig` into an
immutable :class:`ResolvedRun`.

:func:`resolve` loads each plugin the config names once (task, sampler, SPC algorithm,
backend, the risk bank), derives the static specs from the config's models
(:class:`~riskdr_core.spc.planner.PlannerSpec`, :class:`~riskdr_core.episode.core.EpisodeSpec`),
builds the planner's native ``MjModel`` and checks what only the loaded plugins can tell
(the task's control limits and declared errors, the algorithm's size rules, a jittable
backend for ``planner.shard_rollouts``), so that nothing fails after output is written.
Everything downstream takes the record: :func:`riskdr_core.experiment.build.build_episode`,
``riskdr run``'s check, the validation of every grid cell of a study, a study's compile
groups. User input is validated by the pydantic models alone; here are only the checks
that need the plugins.

A :class:`PluginCache` shared by several calls (the cells of a grid, the cells of a compile
group) loads each distinct plugin (name and config) once and runs each check once.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from riskdr_core import registry
from riskdr_core.episode.core import EpisodeSpec
from riskdr_core.errors import ConfigError
from riskdr_core.experiment.config import PLUGIN_GROUPS, PluginRef, RunConfig
from riskdr_core.experiment.plugin_checks import check_draws, check_risk, check_update
from riskdr_core.observers import Observer
from riskdr_core.protocols import Backend, DomainSampler, RiskOperator, SPCAlgorithm, Task
from riskdr_core.spc.mismatch import mismatch_sampler
from riskdr_core.spc.planner import PlannerSpec, control_limits


@dataclass(frozen=True, eq=False)
class ResolvedRun:
    """A run config with its plugins loaded, its static specs derived and its sizes checked.

    Attributes:
      config: the run config.
      task, sampler, spc, backend: the loaded plugins (``sampler`` is the task's default
        sampler when ``config.sampler`` is unset; ``sampler_ref`` names it; with
        ``config.mismatch`` its true models are changed, :mod:`riskdr_core.spc.mismatch`).
      risks: the planner's risk bank (default: ``(config.risk,)``).
      planner_spec, episode_spec: the static specs (from ``config.planner`` /
        ``config.episode``).
      planner_model: the task's native ``MjModel`` at the planner's timestep.
      observers: the observers of ``config.episode.observers``, in order.
    """

    config: RunConfig
    task: Task
    sampler: DomainSampler
    sampler_ref: PluginRef
    spc: SPCAlgorithm
    backend: Backend
    risks: tuple[RiskOperator, ...]
    planner_spec: PlannerSpec
    episode_spec: EpisodeSpec
    planner_model: Any
    observers: tuple[Observer, ...] = ()

    @property
    def nu(self) -> int:
        """Number of controls of the task's model."""
        return int(self.planner_model.nu)

    def exec_model(self) -> Any:
        """A new native ``MjModel`` of the task at the true model's timestep, with the
        plant's physics options (``episode.true_model``)."""
        return self.config.episode.true_model.apply(_model(self.task,
                                                           self.episode_spec.exec_dt))


def _ref_key(group: str, ref: PluginRef) -> tuple[str, str, str]:
    return group, ref.name, json.dumps(ref.config, sort_keys=True, default=str)


class PluginCache:
    """Loaded plugins by group and reference (name and config), each loaded once, and the
    checks :func:`resolve` ran (each run once per task model or algorithm and sizes).

    Plugins are immutable records of pure functions, so one object serves every config
    that names the same plugin with the same options.
    """

    def __init__(self) -> None:
        self._plugins: dict[tuple[str, str, str], Any] = {}
        self._checked: set[Any] = set()

    def load(self, group: str, ref: PluginRef, field: str | None = None) -> Any:
        """The plugin ``ref`` of ``group`` (:func:`riskdr_core.registry.load`, once).

        Raises:
          ConfigError: its config is invalid (``field``, the config field naming it, leads
            the message: ``risk.config: invalid config for ...``).
          PluginNotFoundError, PluginLoadError: as :func:`riskdr_core.registry.load`.
        """
        key = _ref_key(group, ref)
        if key not in self._plugins:
            try:
                self._plugins[key] = registry.load(group, ref.name, **ref.config)
            except ConfigError as exc:
                msg = str(exc)
                if field is not None and msg.startswith("invalid config for"):
                    raise ConfigError(f"{field}.config: {msg}") from None
                raise
        return self._plugins[key]

    def check(self, key: Any, check: Any, *args: Any) -> Any:
        """Run ``check(*args)`` unless a call with ``key`` passed before; its result."""
        if key in self._checked:
            return None
        out = check(*args)
        self._checked.add(key)  # only a check that passed is skipped next time
        return out


def _model(task: Task, timestep: float) -> Any:
    try:
        return task.make_model(timestep)
    except Exception as exc:  # a task whose XML fails to load
        raise ConfigError(f"task {task.name!r} failed to build its MuJoCo model: "
                          f"{type(exc).__name__}: {exc}") from None


def check_task_model(task: Task, timestep: float) -> Any:
    """Build the task's model and check its control limits (raises :class:`ConfigError`)
    and that ``errors`` returns the declared errors (shapes only; raises
    :class:`PluginLoadError`, :meth:`Task.check_errors`)."""
    model = _model(task, timestep)
    try:
        control_limits(model)
    except ValueError as exc:
        raise ConfigError(f"task {task.name!r}: {exc}") from None
    state = [jax.ShapeDtypeStruct((n,), jnp.float32) for n in (model.nq, model.nv)]
    task.check_errors(jax.eval_shape(task.errors, *state))
    return model


def check_spc(spc: SPCAlgorithm, samples: int, knots: int, nu: int) -> None:
    """Trace the algorithm's ``init`` on a ``(knots, nu)`` tape and its ``ask`` for
    ``samples`` tapes (shapes only, nothing is computed), so that a plugin's own size checks
    (an even ``K``, a minimum population) fail before any output is written."""
    shape = jax.ShapeDtypeStruct((knots, nu), jnp.float32)

    def first_ask(mean: Any) -> Any:
        state = spc.init(mean, spc.params)
        return spc.ask(jax.random.PRNGKey(0), state, spc.params, samples)

    jax.eval_shape(first_ask, shape)


def check_shard_rollouts(cfg: RunConfig, backend: Backend) -> None:
    """Refuse ``planner.shard_rollouts`` with a host backend (one line, names the backend)."""
    if cfg.planner.shard_rollouts and not backend.jittable:
        raise ConfigError(f"planner.shard_rollouts=true needs a jittable backend (mjx, "
                          f"warp); backend {cfg.backend.name!r} runs its rollouts on the "
                          "host, outside JAX: set planner.shard_rollouts=false or "
                          "backend.name=mjx")


def sampler_ref(cfg: RunConfig, task: Task) -> PluginRef:
    """The sampler a config uses (the task's default when unset)."""
    return cfg.sampler or PluginRef(name=task.default_sampler)


def resolve(cfg: RunConfig, *, risks: Sequence[RiskOperator | PluginRef] | None = None,
            cache: PluginCache | None = None) -> ResolvedRun:
    """Load ``cfg``'s plugins (each once), derive its static specs and check its sizes.

    Args:
      cfg: a validated run config.
      risks: the planner's risk bank, as operators or plugin refs (default: ``cfg.risk``).
      cache: plugins and checks shared with other calls (default: a new one).

    Raises:
      ConfigError, PluginNotFoundError, PluginLoadError: a plugin that cannot be loaded,
        an invalid plugin config (naming the field), a task model without control limits,
        sizes the algorithm refuses, sampler rules the task's model does not fit,
        ``planner.shard_rollouts`` with a host backend.
    """
    cache = cache if cache is not None else PluginCache()
    groups = PLUGIN_GROUPS
    task = cache.load(groups["task"], cfg.task, "task")
    sref = sampler_ref(cfg, task)
    sampler = cache.load(groups["sampler"], sref, "sampler")
    if risks:
        bank = tuple(cache.load(groups["risk"], r, "risk") if isinstance(r, PluginRef) else r
                     for r in risks)
    else:
        bank = (cache.load(groups["risk"], cfg.risk, "risk"),)
    spc = cache.load(groups["algorithm"], cfg.algorithm, "algorithm")
    backend = cache.load(groups["backend"], cfg.backend, "backend")
    check_shard_rollouts(cfg, backend)
    observers = tuple(cache.load("observers", ref, f"episode.observers[{i}]")
                      for i, ref in enumerate(cfg.episode.observers))
    pspec = PlannerSpec.from_config(cfg.planner)
    espec = EpisodeSpec.from_config(cfg.episode)
    task_key = (_ref_key("tasks", cfg.task), pspec.dt)
    model = cache.check(task_key, check_task_model, task, pspec.dt)
    if model is None:  # checked before: a new model of the same task
        model = _model(task, pspec.dt)
    R = espec.num_domains  # the plugins at the run's real sizes (a probe used tiny ones)
    changes = None
    if cfg.mismatch:  # each seed's true model, changed after it is drawn (spc.mismatch)
        sampler = mismatch_sampler(sampler, cfg.mismatch)
        changes = json.dumps(cfg.model_dump(mode="json")["mismatch"], sort_keys=True)
    # the draws as an episode makes them, the mismatch's included: a mismatch naming a
    # field, row or col the model lacks fails here in one line naming mismatch.<name>
    cache.check((_ref_key("samplers", sref), task_key, R, changes), check_draws, sampler,
                sref.name, model, R)
    cache.check((_ref_key("spc", cfg.algorithm), task_key, pspec.num_samples,
                 pspec.num_knots), check_spc, spc, pspec.num_samples, pspec.num_knots,
                int(model.nu))
    cache.check((_ref_key("spc", cfg.algorithm), pspec, int(model.nu)), check_update, spc,
                cfg.algorithm.name, pspec, int(model.nu))
    for ref, op in zip(risks or (cfg.risk,), bank, strict=True):
        name = ref.name if isinstance(ref, PluginRef) else op.name
        key = _ref_key("risk", ref) if isinstance(ref, PluginRef) else id(op)
        cache.check(("risk", key, pspec, R), check_risk, op, name, pspec, R)
    return ResolvedRun(config=cfg, task=task, sampler=sampler, sampler_ref=sref, spc=spc,
                       backend=backend, risks=bank, planner_spec=pspec, episode_spec=espec,
                       planner_model=model, observers=observers)
