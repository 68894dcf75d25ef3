"""The ``mjx`` backend: rollouts in MuJoCo MJX (JAX), jittable, on CPU or GPU.

``vmap`` over domains (outer) × tapes (inner) and ``lax.scan`` over the horizon. Only the
randomized fields of the model carry a domain axis.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from riskdr_core import Backend, PluginConfig, Rollout, batch_model, import_mjx, plugin


def _put_model(mj_model: Any) -> Any:
    mjx = import_mjx()

    return mjx.put_model(mj_model, impl="jax")


def make_mjx_rollout(task: Any, mj_model: Any, fields: tuple[str, ...]) -> Rollout:
    """A :class:`~riskdr_core.rollout.Rollout` on MJX for ``mj_model`` (the planner's model).

    ``run(models, qpos, qvel, controls (K, H, nu), task_params)`` returns running costs
    ``(K, R, H)`` and terminal costs ``(K, R)``; ``models`` is the batched model made by
    ``prepare(theta)`` with ``R`` domains, where ``theta`` randomizes exactly ``fields``.
    """
    mjx = import_mjx()
    model = _put_model(mj_model)
    data0 = mjx.make_data(model)

    def prepare(theta: dict[str, jax.Array]) -> Any:
        batched, _ = batch_model(model, theta)
        return batched

    axes = jax.tree.map(lambda _: None, model).replace(**{k: 0 for k in fields})

    def single(m: Any, qpos: jax.Array, qvel: jax.Array, controls: jax.Array,
               task_params: Any) -> tuple[jax.Array, jax.Array]:
        d = data0.replace(qpos=qpos, qvel=qvel)

        def body(d: Any, u: jax.Array) -> tuple[Any, jax.Array]:
            c = task.running_cost(d.qpos, d.qvel, u, task_params)
            d = mjx.step(m, d.replace(ctrl=u))
            return d, c

        d, running = jax.lax.scan(body, d, controls)
        return running, task.terminal_cost(d.qpos, d.qvel, task_params)

    def run(models: Any, qpos: jax.Array, qvel: jax.Array, controls: jax.Array,
            task_params: Any) -> tuple[jax.Array, jax.Array]:
        over_tapes = jax.vmap(single, in_axes=(None, None, None, 0, None))
        over_domains = jax.vmap(over_tapes, in_axes=(axes, None, None, None, None))
        running, terminal = over_domains(models, qpos, qvel, controls, task_params)
        return jnp.swapaxes(running, 0, 1), jnp.swapaxes(terminal, 0, 1)

    return Rollout(model=model, prepare=prepare, in_axes=axes, run=run, jittable=True)


class MJXConfig(PluginConfig):
    """The MJX backend has no options yet."""


@plugin(MJXConfig, summary="MuJoCo MJX (JAX): jittable rollouts on CPU or GPU")
def mjx(config: MJXConfig) -> Backend:
    """MuJoCo MJX rollouts: ``vmap`` over domains × tapes, ``lax.scan`` over time."""
    return Backend(name="mjx", make_rollout=make_mjx_rollout, jittable=True,
                   summary="MuJoCo MJX (JAX), jittable")


__all__ = ["make_mjx_rollout", "mjx"]
