"""A mean-CVaR mixture risk operator, packaged as a third-party riskdr plugin.

    J̄ = (1 − β) · mean_r J_r + β · CVaR_α(J)   (upper tail: the α·R worst domains)

``β`` and ``α`` are traced params, so sweeping them never recompiles. A tape with a NaN
domain cost (a rollout that blew up) scores ``+inf``.
"""

import jax.numpy as jnp
from pydantic import Field

from riskdr_core import PluginConfig, RiskOperator, plugin


class MeanCVaRConfig(PluginConfig):
    alpha: float = Field(0.25, gt=0.0, le=1.0, description="CVaR tail fraction α")
    beta: float = Field(0.5, ge=0.0, le=1.0, description="weight β of CVaR in the mixture")


def _cvar_upper(costs, alpha):
    """Mean of the α·R largest costs per row, boundary sample weighted: (K, R) -> (K,)."""
    r = costs.shape[1]
    worst_first = -jnp.sort(-costs, axis=1)
    w = jnp.clip(alpha * r - jnp.arange(r), 0.0, 1.0)
    return worst_first @ w / (alpha * r)


def _aggregate(costs, params):
    mean = costs.mean(axis=1)
    score = (1.0 - params["beta"]) * mean + params["beta"] * _cvar_upper(costs, params["alpha"])
    return jnp.where(jnp.isnan(costs).any(axis=1), jnp.inf, score)  # NaN cost: ranks last


@plugin(MeanCVaRConfig, summary="(1-β)·mean + β·CVaR_α over domains")
def mean_cvar(config: MeanCVaRConfig) -> RiskOperator:
    """Build the operator; its params are ``{"alpha", "beta"}``."""
    params = {"alpha": jnp.asarray(config.alpha, jnp.float32),
              "beta": jnp.asarray(config.beta, jnp.float32)}
    return RiskOperator(name="mean_cvar", aggregate=_aggregate, params=params,
                        summary="(1-β)·mean + β·CVaR_α")
