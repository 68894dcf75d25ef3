"""Expectation and worst/best case over the randomized domains.

All operators map per-domain total costs ``c`` of shape ``(K, R)`` to ``(K,)``, reducing
over the domain axis (the last one). A tape with a NaN domain cost scores ``+inf``.
Costs with ``R = 0`` domains raise ``ValueError`` (the planner passes the nominal model as
one domain).

* ``mean``: ``(1/R) Σ_r c_r``, the risk-neutral expectation (plain domain randomization),
  summed as ``Σ_r c_r / R`` so that float32 costs near the largest float cannot overflow.
* ``max``: ``max_r c_r``, the pessimistic / risk-averse worst case (robust control).
* ``min``: ``min_r c_r``, the optimistic / risk-seeking best case.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from riskdr_core import EmptyConfig, RiskOperator, plugin
from riskdr_risk._common import Array, as_costs, nan_to_inf, safe_mean


def mean_aggregate(costs: Array, params: Any = None) -> Array:
    """``(1/R) Σ_r c_r`` over the last axis; NaN anywhere gives ``+inf``."""
    del params
    c = as_costs(costs)
    return nan_to_inf(c, safe_mean(c))


def max_aggregate(costs: Array, params: Any = None) -> Array:
    """``max_r c_r`` over the last axis (worst case); NaN anywhere gives ``+inf``."""
    del params
    c = as_costs(costs)
    return nan_to_inf(c, jnp.max(c, axis=-1))


def min_aggregate(costs: Array, params: Any = None) -> Array:
    """``min_r c_r`` over the last axis (best case); NaN anywhere gives ``+inf``."""
    del params
    c = as_costs(costs)
    return nan_to_inf(c, jnp.min(c, axis=-1))


@plugin(EmptyConfig, summary="Mean over domains (risk-neutral)")
def mean(config: EmptyConfig) -> RiskOperator:
    """Mean over domains (risk-neutral)."""
    del config
    return RiskOperator("mean", mean_aggregate, {}, "mean over domains (risk-neutral)")


@plugin(EmptyConfig, summary="Worst case over domains (risk-averse)")
def max_(config: EmptyConfig) -> RiskOperator:
    """Worst case over domains (risk-averse)."""
    del config
    return RiskOperator("max", max_aggregate, {}, "worst case over domains (risk-averse)")


@plugin(EmptyConfig, summary="Best case over domains (risk-seeking)")
def min_(config: EmptyConfig) -> RiskOperator:
    """Best case over domains (risk-seeking)."""
    del config
    return RiskOperator("min", min_aggregate, {}, "best case over domains (risk-seeking)")
