"""The ``warp`` backend: MuJoCo Warp rollouts, jittable, one CUDA graph per rollout.

The physics of all ``K × R`` rollouts of a planner iteration (times every seed and cell that
``vmap`` adds) is one JAX FFI call into MuJoCo Warp (:mod:`riskdr_backends.warp_engine`);
on a GPU the ``H`` steps of that call replay one captured CUDA graph, which removes the
per-step launch latency that bounds MJX-JAX on GPUs. Running and terminal costs are then
computed in JAX from the recorded states, as the MJX backend computes them.

Everything else is the MJX backend's: the episode executes on the true model with MJX, and
samplers read nominal field values from the ``mjx.Model`` this rollout exposes. It runs on
CPU too (Warp's CPU kernels, no graph), which is how CI tests it; it needs ``warp-lang`` and
``mujoco-warp`` (``pip install "riskdr[warp]"``).

World layout of one call: world ``k·R + r`` rolls out tape ``k`` in domain ``r``; each world
carries its own copy of the randomized fields, so batching over seeds is a reshape.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from pydantic import Field

from riskdr_core.errors import ConfigError
from riskdr_core.plugin import PluginConfig, plugin
from riskdr_core.protocols import Backend
from riskdr_core.rollout import Rollout

INSTALL_HINT = 'pip install "riskdr[warp]"  (warp-lang and mujoco-warp)'


def _engine_module() -> Any:
    try:
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # warp's start-up banner
            from riskdr_backends import warp_engine
    except ImportError as exc:
        raise ConfigError(f"backend 'warp' needs MuJoCo Warp, which is not installed "
                          f"({exc}); install it with: {INSTALL_HINT}") from None
    return warp_engine


class WarpConfig(PluginConfig):
    """Options of the MuJoCo Warp backend."""

    nconmax: int = Field(8, ge=1, le=4096, description=(
        "contacts allocated per world (naconmax = worlds x nconmax); MuJoCo Warp drops "
        "contacts beyond it, so raise it for tasks with more simultaneous contacts"))
    njmax: int = Field(48, ge=1, le=65536, description=(
        "constraint rows allocated per world (a pyramidal condim-3 contact takes 4)"))
    graph: bool = Field(True, description=(
        "capture each rollout's steps in one CUDA graph (CUDA only; ignored on CPU)"))
    max_cached: int = Field(4, ge=1, le=64, description=(
        "rollout sizes (worlds x horizon) whose buffers and graphs are kept"))


def make_warp_rollout(task: Any, mj_model: Any, fields: tuple[str, ...],
                      config: WarpConfig | None = None) -> Rollout:
    """A :class:`~riskdr_core.rollout.Rollout` on MuJoCo Warp for ``mj_model``.

    ``prepare(theta)`` packs the ``R`` domains into ``(R, P)`` float32; ``run(models, qpos,
    qvel, controls (K, H, nu), task_params)`` returns running costs ``(K, R, H)`` and
    terminal costs ``(K, R)``. ``run.physics(models, qpos, qvel, controls)`` is the bare
    physics of the same call (states ``(K, R, H + 1, nq)``, ``(K, R, H + 1, nv)``), the
    benchmark's floor.
    """
    from mujoco import mjx

    config = config or WarpConfig()
    engine = _engine_module().WarpEngine(mj_model, fields, nconmax=config.nconmax,
                                         njmax=config.njmax, graph=config.graph,
                                         max_cached=config.max_cached)
    model = mjx.put_model(mj_model, impl="jax")  # nominal fields for samplers, like MJX
    nq, nv = mj_model.nq, mj_model.nv

    def prepare(theta: dict[str, jax.Array]) -> jax.Array:
        return engine.pack(theta)

    def physics(models: jax.Array, qpos: jax.Array, qvel: jax.Array, controls: jax.Array
                ) -> tuple[jax.Array, jax.Array]:
        K, H, nu = controls.shape
        R, P = models.shape
        W = K * R
        theta = jnp.broadcast_to(models[None], (K, R, P)).reshape(W, P)
        q0 = jnp.broadcast_to(jnp.asarray(qpos, jnp.float32), (W, nq))
        v0 = jnp.broadcast_to(jnp.asarray(qvel, jnp.float32), (W, nv))
        u = jnp.broadcast_to(controls[:, None], (K, R, H, nu)).reshape(W, H, nu)
        qs, vs = engine(theta, q0, v0, u)
        return qs.reshape(K, R, H + 1, nq), vs.reshape(K, R, H + 1, nv)

    def run(models: jax.Array, qpos: jax.Array, qvel: jax.Array, controls: jax.Array,
            task_params: Any) -> tuple[jax.Array, jax.Array]:
        qs, vs = physics(models, qpos, qvel, controls)
        H = controls.shape[1]
        cost = jax.vmap(task.running_cost, in_axes=(0, 0, 0, None))  # over time
        cost = jax.vmap(jax.vmap(cost, in_axes=(0, 0, None, None)),  # domains (same tape)
                        in_axes=(0, 0, 0, None))  # tapes
        running = cost(qs[:, :, :H], vs[:, :, :H], controls, task_params)
        term = jax.vmap(jax.vmap(task.terminal_cost, in_axes=(0, 0, None)),
                        in_axes=(0, 0, None))
        return running, term(qs[:, :, H], vs[:, :, H], task_params)

    run.physics = physics  # type: ignore[attr-defined]
    run.engine = engine  # type: ignore[attr-defined]
    return Rollout(model=model, prepare=prepare, in_axes=None, run=run, jittable=True)


@plugin(WarpConfig, summary="MuJoCo Warp: jittable rollouts, one CUDA graph per rollout "
        "(GPU; CPU works, slowly)")
def warp(config: WarpConfig) -> Backend:
    """MuJoCo Warp rollouts: one FFI call per planner iteration, a CUDA graph of H steps."""
    _engine_module()  # a clear error now if MuJoCo Warp is missing

    def make_rollout(task: Any, mj_model: Any, fields: tuple[str, ...]) -> Rollout:
        return make_warp_rollout(task, mj_model, fields, config)

    return Backend(name="warp", make_rollout=make_rollout, jittable=True,
                   summary="MuJoCo Warp, jittable, CUDA graphs")


__all__ = ["INSTALL_HINT", "WarpConfig", "make_warp_rollout", "warp"]
