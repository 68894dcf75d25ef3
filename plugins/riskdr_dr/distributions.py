"""Draws of one rule's distribution (jittable; the rule's numbers are static config)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from riskdr_dr.rules import Rule


def draw(rule: Rule, key: jax.Array, shape: tuple[int, ...], dtype: jnp.dtype) -> jax.Array:
    """Samples of ``rule.dist`` with ``shape`` and ``dtype``.

    * ``uniform``: ``U(low, high)`` (``low == high`` gives exactly ``low``);
    * ``loguniform``: ``exp U(log low, log high)``, clipped to ``[low, high]`` against
      rounding, so every draw lies in ``[low, high]``;
    * ``normal``: ``mean + std * N(0, 1)``, clipped to ``clip`` when given.
    """
    if rule.dist == "uniform":
        return jax.random.uniform(key, shape, dtype=dtype, minval=rule.low, maxval=rule.high)
    if rule.dist == "loguniform":
        u = jax.random.uniform(key, shape, dtype=dtype, minval=math.log(rule.low),
                               maxval=math.log(rule.high))
        return jnp.clip(jnp.exp(u), jnp.asarray(rule.low, dtype), jnp.asarray(rule.high, dtype))
    x = rule.mean + rule.std * jax.random.normal(key, shape, dtype=dtype)
    if rule.clip is not None:
        x = jnp.clip(x, rule.clip[0], rule.clip[1])
    return x.astype(dtype)
