"""From a :class:`~riskdr_core.experiment.config.RunConfig` to a ready planner / episode.

Only the plugins a config names are imported. Plugins are built once per distinct config;
float hyper-parameters end up in :class:`~riskdr_core.spc.planner.PlannerParams`, so configs that
differ only in floats (and in the risk operator, via the planner's risk bank) share one
compiled episode: see :func:`static_key`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp

from riskdr_core import registry
from riskdr_core.episode.core import Episode, make_episode, theta_fields
from riskdr_core.errors import ConfigError, PluginLoadError
from riskdr_core.experiment.config import PluginRef, RunConfig
from riskdr_core.experiment.resolve import (
    PluginCache,
    ResolvedRun,
    check_shard_rollouts,
    resolve,
)
from riskdr_core.protocols import RiskOperator
from riskdr_core.spc.planner import (
    Planner,
    PlannerParams,
    make_planner,
)
from riskdr_core.spc.rollout import Rollout

Components = ResolvedRun
"""The loaded plugins of one config: a :class:`~riskdr_core.experiment.resolve.ResolvedRun`
(its name before 0.3)."""


def load_risk(ref: PluginRef) -> RiskOperator:
    """The risk operator ``ref`` (:func:`riskdr_core.registry.load`)."""
    return registry.load("risk", ref.name, **ref.config)


def load_components(cfg: RunConfig, cache: PluginCache | None = None) -> ResolvedRun:
    """Deprecated (riskdr 0.3): :func:`~riskdr_core.experiment.resolve.resolve`."""
    import warnings

    warnings.warn("riskdr_core.experiment.build.load_components is deprecated: use "
                  "riskdr_core.experiment.resolve.resolve (riskdr 0.3)", DeprecationWarning,
                  stacklevel=2)
    return resolve(cfg, cache=cache)


def build_planner(cfg: RunConfig, risks: Sequence[RiskOperator], comps: Components,
                  devices: int | None = None) -> tuple[Planner, Any]:
    """The planner and its native planner ``MjModel``.

    With ``planner.shard_rollouts`` the rollouts of each replan are split over the first
    ``devices`` local devices (None: all; :func:`riskdr_core.spc.sharding.shard_rollout`).
    """
    check_shard_rollouts(cfg, comps.backend)
    spec = comps.planner_spec
    mj_model = comps.planner_model
    # Samplers read nominal values with jnp.asarray(getattr(model, field)), which works on a
    # native MjModel too, so the randomized fields are found the same way for every backend.
    fields = theta_fields(comps.sampler, mj_model)
    rollout = comps.backend.make_rollout(comps.task, mj_model, fields)
    if not isinstance(rollout, Rollout) or rollout.jittable != comps.backend.jittable:
        raise PluginLoadError(f"backend {cfg.backend.name!r}: make_rollout must return a "
                              "riskdr_core.Rollout whose jittable matches the Backend's "
                              f"(jittable={comps.backend.jittable}), got "
                              f"{type(rollout).__name__}")
    if cfg.planner.shard_rollouts:
        from riskdr_core.spc.sharding import shard_rollout, tape_mesh

        rollout = shard_rollout(rollout, tape_mesh(devices))
    try:
        planner = make_planner(spec, comps.task, rollout, tuple(risks), comps.spc, mj_model)
    except ValueError as exc:
        raise ConfigError(f"task {comps.task.name!r}: {exc}") from None
    return planner, mj_model


def build_episode(cfg: RunConfig | ResolvedRun, risks: Sequence[RiskOperator] | None = None,
                  comps: ResolvedRun | None = None, devices: int | None = None) -> Episode:
    """The :class:`~riskdr_core.episode.core.Episode` of ``cfg``, for any backend.

    The backend picks the path: a jittable one (``mjx``, ``warp``) gives a
    :class:`~riskdr_core.episode.core.JaxEpisode` (``compiled_run()`` is ``jax.jit(run)``), a host
    one (``mujoco``) a :class:`~riskdr_core.episode.host.HostEpisode`. ``cfg`` is a run config
    or its :class:`~riskdr_core.experiment.resolve.ResolvedRun`; ``comps`` reuses an already
    resolved one (its plugins are not loaded again). The risk bank defaults to the resolved
    one's (``(cfg.risk,)``); ``devices``: how many local devices ``planner.shard_rollouts``
    splits the rollouts over (None: all).
    """
    if isinstance(cfg, ResolvedRun):
        comps, cfg = comps or cfg, cfg.config
    run = comps if comps is not None else resolve(cfg, risks=risks)
    risks = tuple(risks) if risks else run.risks
    planner, mj_model = build_planner(cfg, risks, run, devices)
    espec = run.episode_spec
    exec_mj = run.exec_model()
    if cfg.episode.mode == "realtime":
        from riskdr_core.episode.realtime import Timing, make_realtime_episode

        lat = cfg.episode.latency
        timing = Timing(None if lat == "measured" else float(lat), cfg.episode.latency_jitter)
        model = planner.rollout.model if planner.rollout.jittable else mj_model
        return make_realtime_episode(planner, run.sampler, espec, model, exec_mj, timing,
                                     run.observers)
    if not planner.rollout.jittable:
        from riskdr_core.episode.host import make_host_episode

        return make_host_episode(planner, run.sampler, espec, mj_model, exec_mj)
    from mujoco import mjx

    try:
        exec_model = mjx.put_model(exec_mj, impl="jax")
    except NotImplementedError as exc:  # a plant option MJX lacks (episode.true_model)
        raise ConfigError(f"episode.true_model: backend {cfg.backend.name!r} cannot run this "
                          f"true model ({exc}); change the option, use "
                          "episode.mode=\"realtime\" (a native MuJoCo plant) or the "
                          "mujoco backend") from None
    return make_episode(planner, run.sampler, espec, planner.rollout.model, exec_model)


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
