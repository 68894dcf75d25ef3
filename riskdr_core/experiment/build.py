"""From a :class:`~riskdr_core.experiment.config.RunConfig` to a ready planner / episode.

Only the plugins a config names are imported. Plugins are built once per distinct config;
float hyper-parameters end up in :class:`~riskdr_core.spc.planner.PlannerParams`, so configs that
differ only in floats (and in the risk operator, via the planner's risk bank) share one
compiled episode: see :func:`static_key`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from riskdr_core import registry
from riskdr_core.episode.core import Episode, EpisodeSpec, make_episode, theta_fields
from riskdr_core.errors import ConfigError
from riskdr_core.experiment.config import PluginRef, RunConfig
from riskdr_core.protocols import Backend, DomainSampler, RiskOperator, SPCAlgorithm, Task
from riskdr_core.spc.planner import (
    Planner,
    PlannerParams,
    PlannerSpec,
    control_limits,
    make_planner,
)


@dataclass(frozen=True, eq=False)
class Components:
    """The loaded plugins of one config."""

    task: Task
    sampler: DomainSampler
    spc: SPCAlgorithm
    backend: Backend
    sampler_ref: PluginRef


def _load(group: str, ref: PluginRef) -> Any:
    return registry.load(group, ref.name, **ref.config)


def sampler_ref(cfg: RunConfig, task: Task) -> PluginRef:
    """The sampler a config uses (the task's default when unset)."""
    return cfg.sampler or PluginRef(name=task.default_sampler)


def load_risk(ref: PluginRef) -> RiskOperator:
    return _load("risk", ref)


def load_components(cfg: RunConfig) -> Components:
    task = _load("tasks", cfg.task)
    sref = sampler_ref(cfg, task)
    return Components(task=task, sampler=_load("samplers", sref), spc=_load("spc", cfg.algorithm),
                      backend=_load("backends", cfg.backend), sampler_ref=sref)


def planner_spec(cfg: RunConfig) -> PlannerSpec:
    p = cfg.planner
    spec = PlannerSpec(num_samples=p.samples, horizon=p.horizon, dt=p.dt, num_knots=p.knots,
                       interpolation=p.interpolation, iterations=p.iterations,
                       risk_mode=p.risk_mode)
    try:
        spec.validate()
    except ValueError as exc:
        raise ConfigError(f"invalid planner config: {exc}") from None
    return spec


def episode_spec(cfg: RunConfig) -> EpisodeSpec:
    e = cfg.episode
    spec = EpisodeSpec(seconds=e.seconds, exec_dt=e.exec_dt, replan_period=e.replan_period,
                       num_domains=e.domains)
    try:
        spec.validate()
    except ValueError as exc:
        raise ConfigError(f"invalid episode config: {exc}") from None
    return spec


def _model(task: Task, timestep: float) -> Any:
    try:
        return task.make_model(timestep)
    except Exception as exc:  # a task whose XML fails to load
        raise ConfigError(f"task {task.name!r} failed to build its MuJoCo model: "
                          f"{type(exc).__name__}: {exc}") from None


def check_task_model(task: Task, timestep: float) -> Any:
    """Build the task's model and check its control limits (raises :class:`ConfigError`)."""
    model = _model(task, timestep)
    try:
        control_limits(model)
    except ValueError as exc:
        raise ConfigError(f"task {task.name!r}: {exc}") from None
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


def build_planner(cfg: RunConfig, risks: Sequence[RiskOperator], comps: Components,
                  devices: int | None = None) -> tuple[Planner, Any]:
    """The planner and its native planner ``MjModel``.

    With ``planner.shard_rollouts`` the rollouts of each replan are split over the first
    ``devices`` local devices (None: all; :func:`riskdr_core.spc.sharding.shard_rollout`).
    """
    check_shard_rollouts(cfg, comps.backend)
    spec = planner_spec(cfg)
    mj_model = _model(comps.task, spec.dt)
    # Samplers read nominal values with jnp.asarray(getattr(model, field)), which works on a
    # native MjModel too, so the randomized fields are found the same way for every backend.
    fields = theta_fields(comps.sampler, mj_model)
    rollout = comps.backend.make_rollout(comps.task, mj_model, fields)
    if cfg.planner.shard_rollouts:
        from riskdr_core.spc.sharding import shard_rollout, tape_mesh

        rollout = shard_rollout(rollout, tape_mesh(devices))
    try:
        planner = make_planner(spec, comps.task, rollout, tuple(risks), comps.spc, mj_model)
    except ValueError as exc:
        raise ConfigError(f"task {comps.task.name!r}: {exc}") from None
    return planner, mj_model


def build_episode(cfg: RunConfig, risks: Sequence[RiskOperator] | None = None,
                  comps: Components | None = None, devices: int | None = None) -> Episode:
    """The :class:`~riskdr_core.episode.core.Episode` of ``cfg``, for any backend.

    The backend picks the path: a jittable one (``mjx``, ``warp``) gives a
    :class:`~riskdr_core.episode.core.JaxEpisode` (``compiled_run()`` is ``jax.jit(run)``), a host
    one (``mujoco``) a :class:`~riskdr_core.episode.host.HostEpisode`. The risk bank
    defaults to ``(cfg.risk,)``; ``comps`` reuses already loaded plugins; ``devices``: how
    many local devices ``planner.shard_rollouts`` splits the rollouts over (None: all).
    """
    comps = comps or load_components(cfg)
    risks = tuple(risks) if risks else (load_risk(cfg.risk),)
    planner, mj_model = build_planner(cfg, risks, comps, devices)
    espec = episode_spec(cfg)
    exec_mj = _model(comps.task, espec.exec_dt)
    if not planner.rollout.jittable:
        from riskdr_core.episode.host import make_host_episode

        return make_host_episode(planner, comps.sampler, espec, mj_model, exec_mj)
    from mujoco import mjx

    exec_model = mjx.put_model(exec_mj, impl="jax")
    return make_episode(planner, comps.sampler, espec, planner.rollout.model, exec_model)


def cell_params(planner: Planner, risk: RiskOperator, risk_index: int) -> PlannerParams:
    """Params for one cell: the planner's defaults with ``risk``'s params at ``risk_index``."""
    base = planner.default_params(risk_index)
    cast = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), risk.params)
    risk_params = list(base.risk)
    risk_params[risk_index] = cast
    return base._replace(risk=tuple(risk_params))


def _static_config(ref: PluginRef | None) -> Any:
    """A plugin ref without its float options (those are traced params)."""
    if ref is None:
        return None
    return {"name": ref.name,
            "config": {k: v for k, v in sorted(ref.config.items())
                       if not isinstance(v, float)}}


def static_key(cfg: RunConfig) -> str:
    """Configs with equal keys can share one compiled episode (risk via the risk bank).

    Float options of the algorithm and task plugins are traced params by the plugin
    convention (write ``sigma = 1.0``, not ``1``, to share a compile); the risk operator is
    excluded (it is switched by index), and so is the seed.
    """
    d = cfg.model_dump()
    d.pop("seed")
    d.pop("risk")
    d["algorithm"] = _static_config(cfg.algorithm)
    d["task"] = _static_config(cfg.task)
    return json.dumps(d, sort_keys=True, default=str)


def risk_static_key(ref: PluginRef) -> str:
    """Risk configs with equal keys share one entry of the planner's risk bank."""
    return json.dumps(_static_config(ref), sort_keys=True, default=str)
