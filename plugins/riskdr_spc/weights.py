"""Update weights g of Eq. (3): ``best`` (predictive sampling), ``softmax`` (MPPI), ``elite`` (CEM).

Every weight maps risk-aggregated scores ``s`` of shape ``(K,)`` (lower is better) to
non-negative, finite weights of shape ``(K,)``. Non-finite scores (NaN, ±inf) are invalid
samples: they always get weight 0 and rank after every finite score. If every score is
non-finite, all weights are 0 (the SPC algorithm then keeps its previous mean).

Float hyper-parameters are read from the ``params`` pytree, never closed over, so changing
them does not recompile and they can be ``vmap``-ed over:

* ``best``: ``params = {}``,
* ``softmax``: ``params = {"temperature": λ}``,
* ``elite``: ``params = {"elite_fraction": ρ}``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from pydantic import Field

from riskdr_core import Params, PluginConfig, UpdateWeight, as_params, masked_scores, plugin, ranks

Array = jax.Array

__all__ = [
    "EliteConfig",
    "SoftmaxConfig",
    "best",
    "best_weights",
    "elite",
    "elite_weights",
    "make_best",
    "make_elite",
    "make_softmax",
    "num_elites",
    "softmax",
    "softmax_weights",
]


# ------------------------------------------------------------------------------ weights
def best_weights(scores: Array, params: Params = None) -> Array:
    """One-hot weight at ``argmin s`` over the finite scores (ties: lowest index).

    ``(K,) -> (K,)``; all zeros if no score is finite. ``params`` is unused.
    """
    del params
    key, finite = masked_scores(scores)
    idx = jnp.argmin(key)
    onehot = jnp.arange(key.shape[0]) == idx
    return jnp.where(onehot & finite, 1.0, 0.0).astype(key.dtype)


def softmax_weights(scores: Array, params: Params) -> Array:
    """MPPI weights ``g_k = exp(-(s_k - min_j s_j) / λ)`` with ``λ = params["temperature"]``.

    ``(K,) -> (K,)`` in ``[0, 1]``; the minimum over finite scores gets weight 1 and
    non-finite scores get 0. Invariant under shifting all scores by a constant.
    """
    key, finite = masked_scores(scores)
    lam = jnp.asarray(params["temperature"], key.dtype)
    lam = jnp.maximum(lam, jnp.finfo(key.dtype).tiny)
    any_finite = jnp.any(finite)
    s_min = jnp.where(any_finite, jnp.min(key), 0.0)
    gap = jnp.where(finite, key - s_min, 0.0)  # >= 0 (may overflow to +inf -> weight 0)
    w = jnp.exp(-gap / lam)
    return jnp.where(finite & jnp.isfinite(w), w, 0.0)


def num_elites(num_samples: int, elite_fraction: Array) -> Array:
    """``clip(ceil(ρ K), 1, K)`` as an int array, robust to float32 rounding of ``ρ K``.

    A relative tolerance of ``1e-5`` makes e.g. ``ρ = 0.1, K = 70`` give 7 (not 8) even
    though ``float32(0.1) * 70`` is slightly above 7.
    """
    rho_k = jnp.asarray(elite_fraction, jnp.result_type(float)) * num_samples
    n = jnp.ceil(rho_k * (1.0 - 1e-5))
    return jnp.clip(n, 1, num_samples).astype(jnp.int32)


def elite_weights(scores: Array, params: Params) -> Array:
    """CEM weights: 1 for the ``max(ceil(ρ K), 1)`` lowest finite scores, else 0.

    ``ρ = params["elite_fraction"]`` in ``(0, 1]`` may be traced. ``(K,) -> (K,)``.
    Ties are broken by index; non-finite scores are never elites.
    """
    key, finite = masked_scores(scores)
    n = num_elites(key.shape[0], params["elite_fraction"])
    return jnp.where((ranks(key) < n) & finite, 1.0, 0.0).astype(key.dtype)


# ----------------------------------------------------------------------- Python builders
def make_best() -> UpdateWeight:
    """The predictive-sampling weight: one-hot at the lowest score. ``params = {}``."""
    return UpdateWeight(name="best", weights=best_weights, params={},
                        summary="one-hot at the lowest score (predictive sampling)")


def make_softmax(temperature: float = 0.1) -> UpdateWeight:
    """The MPPI weight ``exp(-(s - min s)/λ)``. ``params = {"temperature": λ}``."""
    return UpdateWeight(name="softmax", weights=softmax_weights,
                        params=as_params({"temperature": temperature}),
                        summary="exp(-(s - min s)/λ) (MPPI)")


def make_elite(elite_fraction: float = 0.1) -> UpdateWeight:
    """The CEM weight: indicator of the ``ceil(ρK)`` best. ``params = {"elite_fraction": ρ}``."""
    return UpdateWeight(name="elite", weights=elite_weights,
                        params=as_params({"elite_fraction": elite_fraction}),
                        summary="1 for the ceil(ρK) lowest scores (CEM)")


# ------------------------------------------------------------------------------ plugins
class SoftmaxConfig(PluginConfig):
    """Config of the ``softmax`` weight."""

    temperature: float = Field(0.1, gt=0.0, description="temperature λ > 0 (cost units)")


class EliteConfig(PluginConfig):
    """Config of the ``elite`` weight."""

    elite_fraction: float = Field(0.1, gt=0.0, le=1.0,
                                  description="fraction ρ of samples that are elites")


@plugin(summary="one-hot at the lowest score (predictive sampling)")
def best(config: PluginConfig) -> UpdateWeight:
    """One-hot weight at the lowest score (predictive sampling)."""
    del config
    return make_best()


@plugin(SoftmaxConfig, summary="exp(-(s - min s)/λ) (MPPI)")
def softmax(config: SoftmaxConfig) -> UpdateWeight:
    """Softmax weight exp(-(s - min s)/λ) (MPPI)."""
    return make_softmax(config.temperature)


@plugin(EliteConfig, summary="indicator of the ceil(ρK) lowest scores (CEM)")
def elite(config: EliteConfig) -> UpdateWeight:
    """Indicator of the ceil(ρK) lowest scores (CEM)."""
    return make_elite(config.elite_fraction)
