"""Randomized domains: turning sampled parameters θ into batched models.

A :class:`~riskdr_core.protocols.DomainSampler` returns ``theta``: a dict from model field
names to arrays with a leading domain axis ``(R, *field.shape)``. Only those fields get a
batch axis (brax / mujoco_playground style):

>>> batched, in_axes = batch_model(model, theta)
>>> jax.vmap(f, in_axes=(in_axes, ...))(batched, ...)

The same ``theta`` can be applied to models of another timestep (the execution model) or to
native ``mujoco.MjModel`` copies (:func:`apply_to_mjmodel`), so every backend sees the same
domains.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Theta = Mapping[str, jax.Array]


def nominal_theta(model: Any, fields: Any) -> dict[str, jax.Array]:
    """The nominal values of ``fields`` as a one-domain ``theta``: shapes ``(1, *shape)``."""
    return {f: jnp.asarray(getattr(model, f))[None] for f in fields}


def num_domains(theta: Theta) -> int:
    """The size of the leading domain axis of ``theta``."""
    sizes = {int(v.shape[0]) for v in theta.values()}
    if len(sizes) != 1:
        raise ValueError(f"theta fields disagree on the number of domains: {sizes}")
    return sizes.pop()


def _placed(model: Any, value: Any) -> jax.Array:
    """``value`` as an array placed like the model's arrays (a tracer is left alone).

    Outside ``jit``, mixing committed model arrays with uncommitted replacements changes the
    compilation cache key and recompiles a jitted consumer, so replacements are committed to
    the model's device.
    """
    if isinstance(value, jax.core.Tracer):
        return value
    for leaf in jax.tree.leaves(model):
        if isinstance(leaf, jax.Array) and not isinstance(leaf, jax.core.Tracer):
            return jax.device_put(jnp.asarray(value), leaf.sharding)
    return jnp.asarray(value)


def batch_model(model: Any, theta: Theta) -> tuple[Any, Any]:
    """Replace the fields of an ``mjx.Model`` by batched ``theta``; returns ``(model, in_axes)``.

    ``in_axes`` is a model-shaped pytree with ``0`` on the randomized fields and ``None``
    elsewhere, for ``jax.vmap``.
    """
    for name, value in theta.items():
        base = getattr(model, name, None)
        if base is None:
            raise KeyError(f"model has no field {name!r}")
        if tuple(value.shape[1:]) != tuple(np.shape(base)):
            raise ValueError(f"theta[{name!r}] has shape {value.shape}, expected "
                             f"(R, {', '.join(map(str, np.shape(base)))})")
    batched = model.replace(**{k: _placed(model, v) for k, v in theta.items()})
    in_axes = jax.tree.map(lambda _: None, model)
    in_axes = in_axes.replace(**{k: 0 for k in theta})
    return batched, in_axes


def select(theta: Theta, index: int | jax.Array) -> dict[str, jax.Array]:
    """One domain of ``theta`` (no domain axis)."""
    return {k: v[index] for k, v in theta.items()}


# Fields whose change alters MuJoCo C's "simple body" diagonal inertia ``dof_M0``.
INERTIA_FIELDS = ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_armature")


def _is_mjmodel(model: Any) -> bool:
    import mujoco

    return isinstance(model, mujoco.MjModel)


def apply_theta(model: Any, theta_one: Mapping[str, Any]) -> Any:
    """Apply one domain's parameters (no domain axis) to a model, as MJX sees them.

    * an ``mjx.Model`` (or any pytree model with ``replace``): returns a new model with the
      fields replaced (jittable);
    * a native ``mujoco.MjModel``: sets the fields **in place** and returns it, with one
      fix: MuJoCo C takes the mass-matrix diagonal of "simple" bodies (e.g. a body on two
      slides) from the constant ``dof_M0`` computed at compile time, so a changed
      ``body_mass`` would be ignored for them, while MJX always uses ``body_mass``. After a
      change of :data:`INERTIA_FIELDS` ``dof_M0`` is recomputed (``mj_setConst`` on a
      scratch copy; nothing else of it is kept, so derived constants such as
      ``body_invweight0`` stay nominal exactly as in MJX). Copy the model first
      (``copy.copy``) to keep the nominal one.
    """
    if not _is_mjmodel(model):
        return model.replace(**{k: _placed(model, v) for k, v in theta_one.items()})
    import copy

    import mujoco

    apply_to_mjmodel(model, theta_one)
    if any(k in INERTIA_FIELDS for k in theta_one):
        scratch = copy.copy(model)
        mujoco.mj_setConst(scratch, mujoco.MjData(scratch))
        model.dof_M0[:] = scratch.dof_M0
    return model


def apply_to_mjmodel(mj_model: Any, theta_one: Mapping[str, Any]) -> Any:
    """Set one domain's parameters on a native ``mujoco.MjModel`` in place; returns it.

    The raw assignment, without :func:`apply_theta`'s ``dof_M0`` refresh.
    """
    for k, v in theta_one.items():
        getattr(mj_model, k)[...] = np.asarray(v, dtype=np.float64)
    return mj_model
