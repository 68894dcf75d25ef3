"""Angle wrapping for task costs and errors (pure ``jax.numpy``, any shape)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

Array = jax.Array


def wrap_angle(angle: ArrayLike) -> Array:
    """Angles wrapped into ``(-pi, pi]``, elementwise: same shape as ``angle``.

    ``wrap_angle(a + 2 pi k)`` equals ``wrap_angle(a)`` (up to rounding) for every integer
    ``k``; ``pi`` and ``-pi`` both map to ``pi``. Costs use it for an angle error, e.g.
    ``jnp.square(wrap_angle(target - yaw))``, and errors for its size,
    ``jnp.abs(wrap_angle(yaw - target))``. Jittable, vmappable, differentiable.
    """
    angle = jnp.asarray(angle)
    return jnp.pi - jnp.mod(jnp.pi - angle, 2.0 * jnp.pi)
