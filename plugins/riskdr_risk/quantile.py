r"""Value at risk and conditional value at risk of the empirical domain distribution.

Convention. For one tape, sort its ``R`` per-domain total costs worst-first for the
*upper* tail (risk-averse: the highest costs) or best-first for the *lower* tail
(risk-seeking: the lowest costs), giving ``c_(1), ..., c_(R)``. With tail fraction
``α ∈ (0, 1]``:

* ``CVaR_α = (1/(αR)) Σ_i w_i c_(i)`` with ``w_i = clip(αR − (i − 1), 0, 1)``: the mean of
  the first ``αR`` sorted costs, the boundary one weighted by the fractional part of
  ``αR``. This is the exact CVaR of the empirical distribution (no interpolation); it is
  continuous and monotone in ``α``. ``α = 1`` gives the mean and ``α ≤ 1/R`` the max
  (upper tail) or the min (lower tail).
* ``VaR_α = c_(k)`` with ``k = ⌈αR⌉`` (1-based rank in that order), clipped to
  ``[1, R]``. ``⌈·⌉`` is taken with a small tolerance so that float round-off (e.g.
  ``0.3 · 10 = 3.0000000000000004``) cannot push the rank up by one. ``α ≤ 1/R`` gives the
  max (upper) / min (lower) and ``α = 1`` the min (upper) / max (lower).

Both tails share one compiled function: the tail is the traced float ``sign`` in ``params``
(``+1`` upper, ``-1`` lower) and ``lower(c) = −upper(−c)``. ``alpha`` is traced too, so
changing either never recompiles and both can be ``vmap``-ed over. Upper-tail
``VaR_α ≤ CVaR_α``; lower-tail ``VaR_α ≥ CVaR_α``. Both are equivariant to shifts
``c + b`` and positive scales ``s c``.

A tape with a NaN domain cost scores ``+inf`` (a sort would otherwise put the NaN anywhere).
``+inf`` costs are ordinary worst costs.
"""

from __future__ import annotations

from typing import Any, Literal

import jax.numpy as jnp
from pydantic import Field

from riskdr_core import PluginConfig, RiskOperator, plugin
from riskdr_risk._common import Array, as_costs, float_param, nan_to_inf, param

_RANK_TOL = 1e-4  # absolute tolerance of ⌈αR⌉, on top of a relative float-eps one


class TailConfig(PluginConfig):
    """Config of ``var`` and ``cvar``."""

    alpha: float = Field(0.25, gt=0.0, le=1.0,
                         description="tail fraction α in (0, 1]: 1 = mean (CVaR), "
                                     "≤ 1/R = worst (upper) / best (lower) domain",
                         json_schema_extra={"cli": "--alpha"})
    tail: Literal["upper", "lower"] = Field(
        "upper", description="upper = worst costs (risk-averse), "
                             "lower = best costs (risk-seeking)",
        json_schema_extra={"cli": "--tail"})


def _signed_sorted(costs: Array, params: Any) -> tuple[Array, Array, Array]:
    """``(c, s, x)``: the costs, the sign ``±1`` and ``s·c`` sorted descending on axis -1."""
    c = as_costs(costs)
    s = jnp.where(param(params, "sign", c) < 0, -1.0, 1.0).astype(c.dtype)
    x = jnp.flip(jnp.sort(s * c, axis=-1), axis=-1)
    return c, s, x


def tail_weights(alpha: Any, num_domains: int, dtype: Any = None) -> Array:
    """CVaR weights ``w_i = clip(αR − (i − 1), 0, 1)``, ``i = 1..R`` (shape ``(R,)``).

    ``αR`` is clipped to ``[tiny, R]``, so ``α ≤ 0`` (only reachable through raw params)
    weights the first sample alone and ``α > 1`` gives the mean. The weights sum to
    ``clip(αR, tiny, R)``.
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    R = num_domains
    t = jnp.clip(jnp.asarray(alpha, dtype) * R, jnp.finfo(dtype).tiny, R)
    return jnp.clip(t - jnp.arange(R, dtype=dtype), 0.0, 1.0)


def var_rank(alpha: Any, num_domains: int, dtype: Any = None) -> Array:
    """The 1-based rank ``k = clip(⌈αR⌉, 1, R)`` of VaR, as an int32 array (traceable).

    The ceiling ignores an excess of ``αR`` over an integer below
    ``1e-4 + 16 ε |αR|`` (ε the float epsilon), i.e. float round-off.
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    t = jnp.asarray(alpha, dtype) * num_domains
    tol = _RANK_TOL + 16 * jnp.finfo(dtype).eps * jnp.abs(t)
    return jnp.clip(jnp.ceil(t - tol), 1, num_domains).astype(jnp.int32)


def cvar_aggregate(costs: Array, params: Any) -> Array:
    """``CVaR_α`` over the last axis; ``params = {"alpha": α, "sign": ±1}``.

    ``sign · (1/(αR)) Σ_i w_i x_(i)`` with ``x = sign · c`` sorted descending and
    ``w_i = clip(αR − (i − 1), 0, 1)``.
    """
    c, s, x = _signed_sorted(costs, params)
    w = tail_weights(param(params, "alpha", c), c.shape[-1], c.dtype)
    used = w > 0
    x_used = jnp.where(used, x, 0.0)  # 0 · inf must not become NaN (values nor gradients)
    out = s * jnp.sum((w / jnp.sum(w)) * x_used, axis=-1)  # normalized first: no overflow
    # a weighted mean lies in [min, max]; clip the round-off of w·x / Σw (an ulp or so)
    return nan_to_inf(c, jnp.clip(out, jnp.min(c, axis=-1), jnp.max(c, axis=-1)))


def var_aggregate(costs: Array, params: Any) -> Array:
    """``VaR_α = c_(⌈αR⌉)`` over the last axis; ``params = {"alpha": α, "sign": ±1}``."""
    c, s, x = _signed_sorted(costs, params)
    k = var_rank(param(params, "alpha", c), c.shape[-1], c.dtype)
    out = s * jnp.take(x, k - 1, axis=-1)
    return nan_to_inf(c, out)


def _params(config: TailConfig) -> dict[str, Array]:
    return {"alpha": float_param(config.alpha),
            "sign": float_param(1.0 if config.tail == "upper" else -1.0)}


@plugin(TailConfig, summary="Conditional value at risk: mean of the α-tail of domains")
def cvar(config: TailConfig) -> RiskOperator:
    """Conditional value at risk: mean of the α-tail of domains."""
    return RiskOperator("cvar", cvar_aggregate, _params(config),
                        f"CVaR, mean of the {config.tail} {config.alpha:g} tail of domains")


@plugin(TailConfig, summary="Value at risk: the α-quantile of the domain costs")
def var(config: TailConfig) -> RiskOperator:
    """Value at risk: the α-quantile of the domain costs."""
    return RiskOperator("var", var_aggregate, _params(config),
                        f"VaR, {config.tail}-tail {config.alpha:g} quantile of domains")
