"""Sharding one replan's ``K·R`` rollouts over the local devices (``planner.shard_rollouts``).

The planner samples its ``K`` tapes, rolls each out in ``R`` domains and updates the nominal
tape from the ``(K, R)`` costs. With :func:`shard_rollout` the rollout stage runs under
:func:`jax.shard_map` over a one-axis :class:`~jax.sharding.Mesh` (axis ``"tapes"``): each
of the ``D`` devices rolls out ``K / D`` tapes in all ``R`` domains (the domains' models
are replicated), and the costs are gathered back to every device
(:func:`jax.lax.with_sharding_constraint` to a replicated
:class:`~jax.sharding.NamedSharding`), so the sampling and the tape update (weights, new
mean) stay replicated and identical on every device. When ``K`` is not a multiple of ``D``
the tapes are padded by repeating the last one and the padded rows are dropped before the
update, so the planner sees exactly ``K`` tapes.

The wrapped rollout is still pure and jittable, and vmappable (the episode ``vmap``-s it
over seeds; ``vmap`` adds an unsharded axis). A backend's rollout is sharded as a whole, so
any jittable backend works whose ``run`` computes each tape independently of the others:
MJX (``vmap`` over tapes) and MuJoCo Warp (one FFI call per device, on that device's
worlds). Host backends (``mujoco``) step outside JAX and are refused.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from riskdr_core.spc.rollout import Rollout

TAPE_AXIS = "tapes"
"""The mesh axis the tapes are split over."""

CONTROLS_ARG = 3
"""Position of ``controls (K, H, nu)`` in ``Rollout.run(models, qpos, qvel, controls, ...)``
and in its ``physics``."""


def local_devices(devices: int | None = None) -> list[Any]:
    """The first ``devices`` local devices (all of them for None or a larger number)."""
    devs = jax.local_devices()
    return devs[:devices] if devices else devs


def tape_mesh(devices: int | None = None) -> Mesh:
    """A one-axis mesh (axis :data:`TAPE_AXIS`) over :func:`local_devices`."""
    return Mesh(np.array(local_devices(devices)), (TAPE_AXIS,))


def padded_size(num_tapes: int, num_devices: int) -> int:
    """``num_tapes`` rounded up to a multiple of ``num_devices``."""
    return -(-num_tapes // num_devices) * num_devices


def _pad(x: jax.Array, size: int) -> jax.Array:
    """``x`` with its leading axis padded to ``size`` by repeating its last row."""
    extra = size - x.shape[0]
    if extra == 0:
        return x
    return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)], axis=0)


def shard_tapes(fn: Callable[..., Any], mesh: Mesh,
                tape_args: Sequence[int] = (CONTROLS_ARG,)) -> Callable[..., Any]:
    """``fn`` with the leading (tape) axis of the arguments ``tape_args`` split over
    ``mesh``'s :data:`TAPE_AXIS`; every other argument is replicated.

    Every output of ``fn`` must have the tape axis first (e.g. running ``(K, R, H)`` and
    terminal ``(K, R)``). ``K`` is padded to a multiple of the mesh size (repeating the last
    tape) and the outputs are cut back to ``K`` rows and replicated over the mesh. Each
    tape's rows of the outputs may depend only on that tape's rows of the inputs.
    """
    tape_args = tuple(tape_args)
    n = mesh.size

    def sharded(*args: Any) -> Any:
        K = int(args[tape_args[0]].shape[0])
        size = padded_size(K, n)
        args = tuple(_pad(jnp.asarray(a), size) if i in tape_args else a
                     for i, a in enumerate(args))
        specs = tuple(PartitionSpec(TAPE_AXIS) if i in tape_args else PartitionSpec()
                      for i in range(len(args)))
        # check_vma=False: backends' bodies (MJX solver loops, Warp's FFI call) are not
        # written for varying-manual-axes checks; every output is declared tape-sharded
        out = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(TAPE_AXIS),
                            check_vma=False)(*args)
        replicated = NamedSharding(mesh, PartitionSpec())
        return jax.tree.map(
            lambda x: jax.lax.with_sharding_constraint(x, replicated)[:K], out)

    return sharded


def shard_rollout(rollout: Rollout, mesh: Mesh) -> Rollout:
    """A copy of the ``rollout`` record whose ``run`` (and ``physics``, if any) is sharded
    over the tapes with :func:`shard_tapes`, and whose ``mesh`` is ``mesh``; ``models``,
    ``qpos``, ``qvel`` and the task params are replicated. A one-device mesh returns
    ``rollout`` unchanged.

    Raises ValueError for a rollout that is not jittable (its physics runs on the host).
    """
    if not rollout.jittable:
        raise ValueError("its rollouts run on the host, outside JAX")
    if mesh.size == 1:
        return rollout
    physics = None if rollout.physics is None else shard_tapes(rollout.physics, mesh)
    return replace(rollout, run=shard_tapes(rollout.run, mesh), physics=physics, mesh=mesh)


def rollout_mesh(rollout: Rollout) -> Mesh | None:
    """The mesh a rollout's tapes are sharded over, or None (one device, not sharded)."""
    return rollout.mesh


def replicate(tree: Any, mesh: Mesh | None) -> Any:
    """``tree``'s arrays replicated over ``mesh`` (unchanged for None).

    A jitted call that contains the sharded rollout runs on all of ``mesh``'s devices, and
    JAX refuses arguments *committed* to one device (``jax.device_put`` to a device, or
    results of computations on such arrays, e.g. a batched ``mjx.Model``'s fields): place
    such arguments with this first. Fresh uncommitted arrays (``seed_keys``,
    ``default_params``) need nothing.
    """
    if mesh is None:
        return tree
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec()))


__all__ = ["CONTROLS_ARG", "TAPE_AXIS", "local_devices", "padded_size", "replicate",
           "rollout_mesh", "shard_rollout", "shard_tapes", "tape_mesh"]
