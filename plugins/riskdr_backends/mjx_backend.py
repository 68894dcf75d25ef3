"""The ``mjx`` backend: rollouts in MuJoCo MJX (JAX), jittable, on CPU or GPU.

``vmap`` over domains (outer) × tapes (inner) and ``lax.scan`` over the horizon. Only the
randomized fields of the model carry a domain axis; every other field is taken from the
nominal model closed over by ``run``, so XLA sees it as a constant however ``run`` is
called (inside an episode, or jitted with the batched model as an argument).
"""

from __future__ import annotations

import copy
import functools
from typing import Any

import jax
import numpy as np
from pydantic import Field

from riskdr_core import (
    Backend,
    PluginConfig,
    Rollout,
    batch_model,
    cpu_world_batch,
    import_mjx,
    over_worlds,
    plugin,
)


def planner_mj_model(mj_model: Any, fields: tuple[str, ...], skip_zero_damping: bool
                     ) -> Any:
    """The ``MjModel`` the rollouts step: ``mj_model`` itself, or, with
    ``skip_zero_damping`` where no DOF has damping and ``dof_damping`` is not randomized, a
    copy with MuJoCo's ``eulerdamp`` flag disabled.

    MuJoCo C's Euler integrator skips its implicit-damping solve when every ``dof_damping``
    is zero and uses the constraint solver's ``qacc``; MJX always re-solves
    ``(M + h·D) qacc = qfrc_smooth + qfrc_constraint``, which differs from the solver's
    ``qacc`` wherever the solver has not converged (e.g. 1 Newton iteration).
    """
    damped = bool(np.any(np.asarray(mj_model.dof_damping) != 0))
    if not skip_zero_damping or damped or "dof_damping" in fields:
        return mj_model
    import mujoco

    out = copy.copy(mj_model)
    out.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    return out


def make_mjx_rollout(task: Any, mj_model: Any, fields: tuple[str, ...], *,
                     skip_zero_damping: bool = False) -> Rollout:
    """A :class:`~riskdr_core.spc.rollout.Rollout` on MJX for ``mj_model`` (the planner's model).

    ``run(models, qpos, qvel, controls (K, H, nu), task_params)`` returns running costs
    ``(K, R, H)`` and terminal costs ``(K, R)``; ``models`` is the batched model made by
    ``prepare(theta)`` with ``R`` domains, where ``theta`` randomizes exactly ``fields``
    (``run`` reads only those fields of ``models``). ``skip_zero_damping``: see
    :func:`planner_mj_model`.
    """
    mjx = import_mjx()
    model = mjx.put_model(planner_mj_model(mj_model, fields, skip_zero_damping), impl="jax")
    data0 = mjx.make_data(model)
    fields = tuple(fields)

    def prepare(theta: dict[str, jax.Array]) -> Any:
        batched, _ = batch_model(model, theta)
        return batched

    def single(theta_r: dict[str, jax.Array], qpos: jax.Array, qvel: jax.Array,
               controls: jax.Array, task_params: Any) -> tuple[jax.Array, jax.Array]:
        m = model.replace(**theta_r)  # the nominal model's constants, one domain's fields
        d = data0.replace(qpos=qpos, qvel=qvel)

        def body(d: Any, u: jax.Array) -> tuple[Any, jax.Array]:
            c = task.running_cost(d.qpos, d.qvel, u, task_params)
            d = mjx.step(m, d.replace(ctrl=u))
            return d, c

        d, running = jax.lax.scan(body, d, controls)
        return running, task.terminal_cost(d.qpos, d.qvel, task_params)

    max_worlds = cpu_world_batch(model.nv)

    def run(models: Any, qpos: jax.Array, qvel: jax.Array, controls: jax.Array,
            task_params: Any) -> tuple[jax.Array, jax.Array]:
        theta = {k: getattr(models, k) for k in fields}
        # on a CPU, jaxlib's LAPACK can deadlock on larger batches (riskdr_core.spc.rollout.
        # LAPACK_MIN_WORK): at most max_worlds worlds at a time
        return over_worlds(lambda th, u: single(th, qpos, qvel, u, task_params), theta,
                           controls, max_worlds if jax.default_backend() == "cpu" else None)

    def final_qpos(theta_r: dict[str, jax.Array], qpos: jax.Array, qvel: jax.Array,
                   controls: jax.Array) -> jax.Array:
        m = model.replace(**theta_r)

        def body(d: Any, u: jax.Array) -> tuple[Any, None]:
            return mjx.step(m, d.replace(ctrl=u)), None

        d, _ = jax.lax.scan(body, data0.replace(qpos=qpos, qvel=qvel), controls)
        return d.qpos

    def physics(models: Any, qpos: jax.Array, qvel: jax.Array, controls: jax.Array
                ) -> jax.Array:
        """``run``'s physics without the costs: the final ``qpos`` ``(K, R, nq)``."""
        theta = {k: getattr(models, k) for k in fields}
        return over_worlds(lambda th, u: final_qpos(th, qpos, qvel, u), theta, controls,
                           max_worlds if jax.default_backend() == "cpu" else None)

    return Rollout(model=model, prepare=prepare, run=run, jittable=True, physics=physics)


class MJXConfig(PluginConfig):
    """Options of the MJX backend."""

    skip_zero_damping: bool = Field(
        False, description="skip MJX's implicit-damping solve in the Euler integrator where "
        "no DOF has damping (as MuJoCo C does): faster, and the rollouts match MuJoCo C "
        "when the constraint solver has not converged; off: MJX's own Euler step")


@plugin(MJXConfig, summary="MuJoCo MJX (JAX): jittable rollouts on CPU or GPU")
def mjx(config: MJXConfig) -> Backend:
    """MuJoCo MJX rollouts: ``vmap`` over domains × tapes, ``lax.scan`` over time."""
    make = functools.partial(make_mjx_rollout, skip_zero_damping=config.skip_zero_damping)
    return Backend(name="mjx", make_rollout=make, jittable=True,
                   summary="MuJoCo MJX (JAX), jittable")


__all__ = ["MJXConfig", "make_mjx_rollout", "mjx", "planner_mj_model"]
