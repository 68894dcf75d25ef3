"""Helpers shared by the built-in risk operators (private)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

Array = jax.Array


def as_costs(costs: Any) -> Array:
    """The cost array, promoted to the default float dtype if it is integer or bool."""
    c = jnp.asarray(costs)
    if not jnp.issubdtype(c.dtype, jnp.inexact):
        c = c.astype(jnp.result_type(float))
    return c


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
