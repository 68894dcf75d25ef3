"""Rank-weighted SPC: the update of Eq. (3) with log-rank weights (CMA-ES recombination).

For risk-aggregated scores ``s`` of shape ``(K,)`` with ranks ``r_k`` (0 = lowest score) and
``μ = max(ρK, 1)``::

    g_k = max(0, log(μ + 1/2) − log(r_k + 1))

so the best ``≈ μ`` samples get decreasing positive weights and the rest get 0. The weights
depend on the *order* of the scores only: any strictly increasing transform of the costs
(another cost scale, an entropic risk with another γ) gives the same update.

* ``log_rank`` (``riskdr.weights``): the weight g alone; pairs with the built-in ``weighted``
  algorithm (``algorithm = {name = "weighted", config = {weight = "log_rank"}}``).
* ``rank_weighted`` (``riskdr.spc``): ``make_weighted(log_rank, sigma=σ)``.

``ρ`` and ``σ`` live in the params pytree (``params["weight"]["elite_fraction"]``,
``params["sigma"]``): changing them never recompiles.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from pydantic import Field

from riskdr_core import (
    PluginConfig,
    SPCAlgorithm,
    UpdateWeight,
    make_weighted,
    masked_scores,
    plugin,
    ranks,
)

__all__ = ["LogRankConfig", "RankWeightedConfig", "log_rank", "log_rank_weights",
           "make_log_rank", "rank_weighted"]


def log_rank_weights(scores: jax.Array, params: dict) -> jax.Array:
    """``(K,) -> (K,)`` non-negative weights; non-finite scores get 0."""
    key, finite = masked_scores(scores)
    mu = jnp.maximum(params["elite_fraction"] * key.shape[0], 1.0)
    r = ranks(key).astype(key.dtype)
    w = jnp.log(mu + 0.5) - jnp.log(r + 1.0)
    return jnp.where(finite & (w > 0), w, 0.0)


def make_log_rank(elite_fraction: float = 0.25) -> UpdateWeight:
    """The log-rank weight; ``params = {"elite_fraction": ρ}``."""
    return UpdateWeight(name="log_rank", weights=log_rank_weights,
                        params={"elite_fraction": jnp.float32(elite_fraction)},
                        summary="log-rank weights of the ρK best samples")


class LogRankConfig(PluginConfig):
    """Config of the ``log_rank`` weight."""

    elite_fraction: float = Field(0.25, gt=0.0, le=1.0,
                                  description="ρ: about ρK samples get a positive weight")


class RankWeightedConfig(LogRankConfig):
    """Config of the ``rank_weighted`` algorithm."""

    sigma: float = Field(0.4, ge=0.0, description="sampling std σ of the control knots")
    learning_rate: float = Field(1.0, gt=0.0, description="step size η (1 = Eq. (3))")


@plugin(LogRankConfig, summary="log-rank weights of the ρK best samples (CMA-ES style)")
def log_rank(config: LogRankConfig) -> UpdateWeight:
    """Log-rank weights of the ρK best samples."""
    return make_log_rank(config.elite_fraction)


@plugin(RankWeightedConfig, summary="Eq. (3) with log-rank weights (order-invariant)")
def rank_weighted(config: RankWeightedConfig) -> SPCAlgorithm:
    """Eq. (3) with log-rank weights."""
    return make_weighted(make_log_rank(config.elite_fraction), sigma=config.sigma,
                         learning_rate=config.learning_rate, name="rank_weighted",
                         summary="rank-weighted averaging of the ρK best samples")
