"""Helpers shared by the built-in risk operators (private)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

Array = jax.Array


def as_costs(costs: Any) -> Array:
    """The cost array ``(K, R)``, promoted to the default float dtype if integer or bool.

    Raises:
      ValueError: for ``R = 0`` domains. ``R = 0`` in a config means the nominal model,
        which the planner passes as one domain ``(K, 1)``; an aggregate over no domain has
        no value, so every built-in operator refuses it the same way (at trace time).
    """
    c = jnp.asarray(costs)
    if c.ndim >= 1 and c.shape[-1] == 0:
        raise ValueError(f"risk operators need at least one domain, got costs of shape "
                         f"{c.shape}; R = 0 (the nominal model) is passed as one domain")
    if not jnp.issubdtype(c.dtype, jnp.inexact):
        c = c.astype(jnp.result_type(float))
    return c


def safe_mean(c: Array) -> Array:
    """The mean over the last axis that cannot overflow: ``Σ_r (c_r / R)``, in [min, max].

    ``jnp.mean`` sums first, so float32 costs near ``3e38`` overflow to ``inf``; dividing
    first keeps every partial sum below ``max |c|``. Round-off is clipped into
    ``[min_r c_r, max_r c_r]``.
    """
    R = c.shape[-1]
    m = jnp.sum(c / jnp.asarray(R, c.dtype), axis=-1)
    return jnp.clip(m, jnp.min(c, axis=-1), jnp.max(c, axis=-1))


def param(params: Any, key: str, like: Array) -> Array:
    """Read a float hyper-parameter from ``params`` in the dtype of the costs."""
    try:
        value = params[key]
    except (KeyError, TypeError):
        raise KeyError(f"risk operator params lack {key!r} (got {params!r})") from None
    return jnp.asarray(value, dtype=like.dtype)


def nan_to_inf(costs: Array, out: Array) -> Array:
    """Score ``+inf`` for every tape with a NaN domain cost (reduced over the last axis).

    A NaN total cost (exploding physics) must never turn into a good score, whatever the
    operator: an optimistic operator (``min``, lower tail) would otherwise ignore it, and a
    sort would put it anywhere. ``+inf`` ranks last under every planner.
    """
    bad = jnp.any(jnp.isnan(costs), axis=-1)
    return jnp.where(bad, jnp.asarray(jnp.inf, out.dtype), out)


def float_param(value: float) -> Array:
    """A float hyper-parameter as an array of the default float dtype (traced, not baked)."""
    return jnp.asarray(value, dtype=jnp.result_type(float))
