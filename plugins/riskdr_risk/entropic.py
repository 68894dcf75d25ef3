r"""Entropic risk (exponential utility) of the empirical domain distribution.

``ρ_γ(c) = (1/γ) log( (1/R) Σ_r exp(γ c_r) )`` over the ``R`` per-domain total costs.

* ``γ > 0`` is risk-averse (``→ max`` as ``γ → +∞``), ``γ < 0`` risk-seeking
  (``→ min`` as ``γ → −∞``), ``γ → 0`` gives the mean; ``ρ`` is non-decreasing in ``γ``
  and always lies in ``[min, max]``. Near 0, ``ρ_γ ≈ mean + (γ/2) var``.
* Shift equivariant, ``ρ_γ(c + b) = ρ_γ(c) + b``, but **not** scale equivariant:
  ``ρ_γ(s c) = s ρ_{γ s}(c)``. ``γ`` has units of 1 / cost, so retune it when the cost
  scale changes.

Numerics. With ``m`` the costs' extreme in the direction of ``γ`` (max for ``γ > 0``,
min for ``γ < 0``) and ``u_r = γ (c_r − m) ≤ 0``, ``ρ = m + L / γ`` with
``L = log((1/R) Σ_r exp(u_r))``: a log-mean-exp that cannot overflow. ``L`` is computed
as ``log1p(mean(expm1(u)))`` while that mean is above −1/2 (exact for small ``|γ|``, where
``logsumexp(u) − log R`` would cancel catastrophically) and as ``logsumexp(u) − log R``
otherwise. When ``|γ| (max − min) < 1e-4`` (including ``γ == 0`` exactly) the second-order
expansion ``mean + (γ/2) var`` is used instead (error below ``1e-8`` times the spread),
with a safe denominator in the unused branch, so values and gradients stay finite. The
mean is summed as ``Σ_r c_r / R`` and the result is clipped to ``[min, max]``, so float32
costs up to the largest float never overflow.

A tape with a NaN domain cost scores ``+inf``.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from pydantic import Field

from riskdr_core import PluginConfig, RiskOperator, plugin
from riskdr_risk._common import Array, as_costs, float_param, nan_to_inf, param, safe_mean

_SMALL = 1e-4  # |γ| · spread below which the second-order expansion is used


class EntropicConfig(PluginConfig):
    """Config of ``entropic``."""

    gamma: float = Field(1.0, description="risk sensitivity γ in 1/cost units: > 0 "
                                          "risk-averse, < 0 risk-seeking, 0 = mean")


def entropic_aggregate(costs: Array, params: Any) -> Array:
    """``(1/γ) log((1/R) Σ_r exp(γ c_r))`` over the last axis; ``params = {"gamma": γ}``."""
    c = as_costs(costs)
    gamma = param(params, "gamma", c)
    R = c.shape[-1]
    mean = safe_mean(c)
    cmax, cmin = jnp.max(c, axis=-1), jnp.min(c, axis=-1)
    spread = cmax - cmin

    # second-order expansion near γ = 0 (exact mean at γ == 0; d/dγ = var / 2 there)
    var = jnp.var(c, axis=-1)
    small_value = mean + 0.5 * gamma * jnp.where(jnp.isfinite(var), var, 0.0)

    small = (gamma == 0) | (jnp.abs(gamma) * spread < _SMALL)
    g = jnp.where(small, jnp.ones_like(spread), gamma)  # safe denominator
    ref = jnp.where(g > 0, cmax, cmin)
    ref = jnp.where(jnp.isfinite(ref), ref, 0.0)
    u = g[..., None] * (c - ref[..., None])  # ≤ 0 for finite costs
    m = jnp.mean(jnp.expm1(u), axis=-1)
    lme = jnp.where(m > -0.5,
                    jnp.log1p(jnp.maximum(m, -0.5)),
                    jax.nn.logsumexp(u, axis=-1) - math.log(R))
    large_value = ref + lme / g

    value = jnp.where(small, small_value, large_value)
    # float round-off (or overflow of the spread at costs near the float limit) can leave
    # the exact bounds by an ulp or more; ρ lies in [min, max] by definition
    return nan_to_inf(c, jnp.clip(value, cmin, cmax))


@plugin(EntropicConfig, summary="Entropic risk (exponential utility) over domains")
def entropic(config: EntropicConfig) -> RiskOperator:
    """Entropic risk (exponential utility) over domains."""
    return RiskOperator("entropic", entropic_aggregate, {"gamma": float_param(config.gamma)},
                        f"entropic risk, γ = {config.gamma:g}")
