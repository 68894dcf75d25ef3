"""The rollout engine's contract, shared by every backend (``riskdr.backends``).

Semantics (identical across backends, tested in ``tests/test_backends.py``): from the state
``x_0 = (qpos, qvel)`` with zero actuator activation, for each tape ``k`` and domain ``r``,
step the domain's model ``H`` times with controls ``u_0 .. u_{H-1}``; the running cost of
step ``t`` is ``task.running_cost(x_t, u_t)`` (state *before* the step) and the terminal cost
is ``task.terminal_cost(x_H)``. The total cost of a tape in a domain is
``J = Σ_t running_t + terminal``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import InitVar, dataclass
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np


def costs_from_states(task: Any, qpos: jax.Array, qvel: jax.Array, controls: jax.Array,
                      task_params: Any) -> tuple[jax.Array, jax.Array]:
    """The contract's costs from recorded states, for backends that step outside JAX.

    ``qpos (B, H + 1, nq)`` and ``qvel (B, H + 1, nv)`` hold ``x_0 .. x_H`` of ``B``
    rollouts, ``controls (B, H, nu)`` their controls. Returns ``running (B, H)`` (step ``t``
    on ``x_t, u_t``) and ``terminal (B,)`` (on ``x_H``). Jittable.
    """
    B, H, nu = controls.shape
    nq, nv = qpos.shape[-1], qvel.shape[-1]
    running = jax.vmap(task.running_cost, in_axes=(0, 0, 0, None))(
        qpos[:, :H].reshape(B * H, nq), qvel[:, :H].reshape(B * H, nv),
        controls.reshape(B * H, nu), task_params).reshape(B, H)
    terminal = jax.vmap(task.terminal_cost, in_axes=(0, 0, None))(
        qpos[:, H], qvel[:, H], task_params)
    return running, terminal


def full_state(mj_model: Any, qpos: Any, qvel: Any) -> np.ndarray:
    """The ``mjSTATE_FULLPHYSICS`` vector of ``(qpos, qvel)`` at time 0 (``(nstate,)``).

    The contract's ``x_0`` for a native ``MjModel``: everything else (actuator activation,
    mocap, user data, plugin state) takes the model's defaults, as in a fresh ``mjx.Data``.
    """
    import mujoco

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    data = mujoco.MjData(mj_model)
    data.qpos[:] = np.asarray(qpos, np.float64)
    data.qvel[:] = np.asarray(qvel, np.float64)
    out = np.empty(mujoco.mj_stateSize(mj_model, spec))
    mujoco.mj_getState(mj_model, data, out, spec)
    return out


LAPACK_MIN_WORK = 200_000
"""jaxlib's CPU LAPACK kernels (e.g. the batched Cholesky factorization) split a batch over
XLA's intra-op thread pool once it holds more than this many FLOPs, and the calling pool
thread then waits for the pieces. Two such calls that XLA runs at once (MJX's step
factorizes ``M`` for the smooth dynamics, the implicit integrator and the Newton solver)
can each wait for the other's threads: on a 2-core CPU, a batch of 179 ``cube_rotate``
worlds (nv = 15) deadlocked with every thread idle (jax 0.10.1); 178 never did."""


def cpu_world_batch(nv: int) -> int:
    """The most worlds of ``nv`` dofs one CPU call should step together: their ``nv x nv``
    factorizations (``nv^3 / 3`` FLOPs each) stay under :data:`LAPACK_MIN_WORK`, which
    jaxlib runs on the calling thread (178 worlds at nv = 15, 2,778 at nv = 6)."""
    return max(1, -(-LAPACK_MIN_WORK // max(1, int(nv) ** 3 // 3)))


def over_worlds(f: Callable[[dict[str, jax.Array], jax.Array], Any],
                theta: dict[str, jax.Array], controls: jax.Array,
                max_worlds: int | None = None) -> Any:
    """``f(theta_r, u)`` for every domain ``r`` and tape ``k``: leaves ``(K, R, ...)``.

    Args:
      f: one world: a domain's fields and one tape ``(H, nu)`` to a pytree.
      theta: the randomized fields, leaves ``(R, ...)``.
      controls: the tapes ``(K, H, nu)``.
      max_worlds: where given and ``K·R`` is above it, the ``K·R`` worlds (world
        ``r·K + k``) run at most ``max_worlds`` at a time, in sequence (``lax.map``), with
        the same results: :func:`cpu_world_batch` on a CPU. Else one nested ``vmap``.
    """
    tapes = controls.shape[0]
    domains = next(iter(theta.values())).shape[0] if theta else 1
    if not theta or max_worlds is None or tapes * domains <= max_worlds:
        out = jax.vmap(jax.vmap(f, in_axes=(None, 0)), in_axes=(0, None))(theta, controls)
    else:
        flat = {k: jnp.repeat(v, tapes, axis=0) for k, v in theta.items()}
        out = jax.lax.map(lambda a: f(*a), (flat, jnp.tile(controls, (domains, 1, 1))),
                          batch_size=max_worlds)
        out = jax.tree.map(lambda x: x.reshape(domains, tapes, *x.shape[1:]), out)
    return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), out)


# --------------------------------------------------------------------- the contract's parts
class PrepareFn(Protocol):
    """``prepare(theta) -> models``: the backend's representation of ``R`` domains, from the
    randomized fields ``theta`` (leaves ``(R, ...)``)."""

    def __call__(self, theta: Mapping[str, jax.Array]) -> Any: ...


class RunFn(Protocol):
    """``run(models, qpos (nq,), qvel (nv,), controls (K, H, nu), task_params) ->
    (running (K, R, H), terminal (K, R))``: one seed's ``K`` tapes in its ``R`` domains."""

    def __call__(self, models: Any, qpos: Any, qvel: Any, controls: Any, task_params: Any
                 ) -> tuple[jax.Array, jax.Array]: ...


class RunManyFn(Protocol):
    """``run_many(groups, qpos (S, nq), qvel (S, nv), controls (S, K, H, nu), task_params)
    -> (running (S, K, R, H), terminal (S, K, R))``: ``S`` seeds in one call, ``groups[s]``
    the ``models`` of seed ``s`` (host backends: one thread-pool call for every seed)."""

    def __call__(self, groups: Sequence[Any], qpos: Any, qvel: Any, controls: Any,
                 task_params: Any) -> tuple[jax.Array, jax.Array]: ...


class PhysicsFn(Protocol):
    """The bare physics of one ``run`` without costs, ``riskdr bench``'s floor: for a
    jittable rollout ``physics(models, qpos, qvel, controls) -> states``; for a host one
    ``physics(groups, init (S, nstate), controls (S, K, H, nu)) -> states``."""

    def __call__(self, *args: Any) -> Any: ...


class DescribeFn(Protocol):
    """``describe() -> dict``: what the backend chose for this model (JSON-able)."""

    def __call__(self) -> dict[str, Any]: ...


@runtime_checkable
class HostStepper(Protocol):
    """What a host backend steps with (native physics outside JAX, e.g. ``mujoco``'s
    thread pool): :meth:`Rollout.host` builds the rollout's record from one."""

    def __call__(self, models: Any, qpos: Any, qvel: Any, controls: Any, task_params: Any
                 ) -> tuple[jax.Array, jax.Array]: ...

    def run_many(self, groups: Sequence[Any], qpos: Any, qvel: Any, controls: Any,
                 task_params: Any) -> tuple[jax.Array, jax.Array]: ...

    def physics(self, groups: Sequence[Any], init: Any, controls: Any) -> Any: ...

    def close(self) -> None: ...

    @property
    def nthread(self) -> int: ...


@dataclass(frozen=True, eq=False, kw_only=True)
class Rollout:
    """A backend's rollout for one planner model and one set of randomized fields.

    Everything the core reads of a rollout is a field here; what a backend may leave out
    has a default. Every field is passed by keyword.

    Attributes:
      model: the backend's nominal model (an ``mjx.Model`` for MJX and Warp, whose episode
        executes in MJX; an ``MjModel`` for host backends).
      prepare: :class:`PrepareFn`, ``theta -> models``.
      run: :class:`RunFn`, the costs of one seed's tapes in its domains.
      jittable: whether ``run`` can be traced by JAX (else it runs on the host).
      run_many: :class:`RunManyFn`, several seeds in one call; None: :meth:`run_seeds`
        loops over the seeds with ``run``.
      physics: :class:`PhysicsFn`, the bare physics (the benchmark's floor); None: the
        benchmark builds MJX's own floor for a jittable backend, or has none.
      describe: :class:`DescribeFn`; None: :meth:`choices` is ``{}``.
      close: releases the backend's resources (threads, buffers); None: nothing to release.
      threads: host threads the rollout runs on (None: not a host rollout, or unknown).
      handle: an optional backend object that tools may inspect (e.g. Warp's engine, for
        its profile); the core never calls it.
      mesh: the ``jax.sharding.Mesh`` the tapes are split over
        (:func:`riskdr_core.spc.sharding.shard_rollout` sets it), None for one device.
    """

    model: Any
    prepare: PrepareFn
    run: RunFn
    jittable: bool = True
    run_many: RunManyFn | None = None
    physics: PhysicsFn | None = None
    describe: DescribeFn | None = None
    close: Callable[[], None] | None = None
    threads: int | None = None
    handle: Any = None
    mesh: Any = None
    in_axes: InitVar[Any] = None

    def __post_init__(self, in_axes: Any) -> None:
        if in_axes is not None:
            warnings.warn("Rollout(in_axes=...) is ignored since riskdr 0.3 (nothing read "
                          "it); leave it out", DeprecationWarning, stacklevel=3)

    @classmethod
    def host(cls, model: Any, prepare: PrepareFn, stepper: HostStepper, **fields: Any
             ) -> Rollout:
        """The rollout of a host backend whose physics is ``stepper``: ``run`` is the
        stepper, and ``run_many``, ``physics``, ``close`` and ``threads`` are its own.

        Raises:
          PluginLoadError: ``stepper`` lacks a member of :class:`HostStepper`.
        """
        if not isinstance(stepper, HostStepper):
            from riskdr_core.errors import PluginLoadError

            need = ("__call__", "run_many", "physics", "close", "nthread")
            missing = [m for m in need if m not in dir(stepper)]
            raise PluginLoadError(f"host stepper {type(stepper).__name__} lacks "
                                  f"{', '.join(missing)} (riskdr_core.HostStepper)")
        return cls(model=model, prepare=prepare, run=stepper, jittable=False,
                   run_many=stepper.run_many, physics=stepper.physics, close=stepper.close,
                   threads=stepper.nthread, **fields)

    def run_seeds(self, groups: Sequence[Any], qpos: Any, qvel: Any, controls: Any,
                  task_params: Any) -> tuple[jax.Array, jax.Array]:
        """``run`` for ``S`` seeds (shapes of :class:`RunManyFn`): ``run_many`` where the
        backend has it, else one ``run`` per seed, stacked."""
        if self.run_many is not None:
            return self.run_many(groups, qpos, qvel, controls, task_params)
        outs = [self.run(groups[s], qpos[s], qvel[s], controls[s], task_params)
                for s in range(len(groups))]
        return jnp.stack([o[0] for o in outs]), jnp.stack([o[1] for o in outs])

    def choices(self) -> dict[str, Any]:
        """What the backend chose for this model (``describe()``), ``{}`` if it says not."""
        return {} if self.describe is None else dict(self.describe())

    def release(self) -> None:
        """Release the backend's resources (``close``), if it holds any."""
        if self.close is not None:
            self.close()
