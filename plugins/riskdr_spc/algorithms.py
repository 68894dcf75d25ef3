"""SPC algorithms as pure ``init / ask / tell``: the weighted update of Eq. (3) for any g.

With nominal knots ``U`` of shape ``(n, nu)``, samples ``U_k`` of shape ``(K, n, nu)`` and
risk-aggregated scores ``J̄_k`` of shape ``(K,)`` (lower is better), ``tell`` computes

    w_k = g(J̄_k) / Σ_j g(J̄_j),        d = Σ_k w_k (U_k - U),

and passes the *gradient* ``-d`` through an optax ``GradientTransformation``::

    updates, opt_state = tx.update(-d, opt_state, U);   U <- optax.apply_updates(U, updates)

The default ``tx`` is ``optax.inject_hyperparams(optax.sgd)(learning_rate, momentum)``, whose
``learning_rate = 1, momentum = 0`` gives exactly the paper's update ``U <- U + d``.

* ``predictive_sampling``: g = one-hot argmin, so ``U <- argmin_k J̄_k`` (sample 0 is the
  nominal itself, so the cost of the nominal never increases on a fixed objective),
* ``mppi``: g = ``exp(-(J̄ - min J̄)/λ)``,
* ``cem``: g = indicator of the ``ceil(ρK)`` best; after the mean update
  ``std <- max(sqrt(Σ_k w_k (U_k - U_new)²), std_min)`` elementwise, and ``ask`` samples
  with ``state.std``,
* ``weighted``: any registered ``riskdr.weights`` plugin (third-party included).

Params layout (a dict of float32 arrays; every leaf may be changed without recompiling and
``vmap``-ed over)::

    {"sigma": σ,                       # sampling std (initial std for adaptive-std)
     "weight": {...},                  # params of the update weight g
     "tx": {"learning_rate": η,        # hyper-parameters written into the optax state
            "momentum": β},            #   (default tx; {} for a user tx without them)
     "std_min": σ_min}                 # adaptive-std algorithms (cem) only

If every score is non-finite, all weights are zero and ``tell`` returns the state unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import optax
from pydantic import Field

from riskdr_core import PluginConfig, SPCAlgorithm, SPCInfo, SPCState, UpdateWeight, plugin
from riskdr_core.protocols import Params, PRNGKey, _as_params
from riskdr_core.registry import load
from riskdr_spc.weights import make_best, make_elite, make_softmax, masked_scores

Array = jax.Array

__all__ = [
    "CEMConfig",
    "MPPIConfig",
    "PredictiveSamplingConfig",
    "WeightedConfig",
    "cem",
    "default_tx",
    "make_cem",
    "make_mppi",
    "make_predictive_sampling",
    "make_weighted",
    "mppi",
    "predictive_sampling",
    "weighted",
]


def default_tx() -> optax.GradientTransformation:
    """``optax.sgd`` with ``learning_rate`` and ``momentum`` injected as state data.

    Its hyper-parameters live in ``opt_state.hyperparams`` (overwritten from
    ``params["tx"]`` by ``init`` and ``tell``), so they are never baked into a compilation.
    ``momentum = 0`` reproduces the plain update exactly (``g + 0 · trace = g``).
    """
    return optax.inject_hyperparams(optax.sgd)(learning_rate=1.0, momentum=0.0)


def _sync_hyperparams(opt_state: Any, tx_params: Mapping[str, Any]) -> Any:
    """Write ``tx_params`` into an ``optax.inject_hyperparams`` state (no-op if empty)."""
    if not tx_params:
        return opt_state
    hyper = getattr(opt_state, "hyperparams", None)
    if not isinstance(hyper, Mapping):
        raise TypeError(
            "params['tx'] is not empty, but the optax state has no hyperparams; build tx "
            "with optax.inject_hyperparams(...) or pass tx_params={}")
    new = dict(hyper)
    for key, value in tx_params.items():
        if key not in new:
            raise KeyError(f"params['tx'][{key!r}] is not a hyper-parameter of tx; "
                           f"it has: {', '.join(sorted(new))}")
        new[key] = jnp.asarray(value, dtype=jnp.asarray(new[key]).dtype)
    return opt_state._replace(hyperparams=new)


def _rescale(w: Array) -> Array:
    """Scale non-negative weights by a power of two so that ``max(w)`` is in ``[0.5, 1)``.

    Exact (powers of two only) and safe for huge finite weights: a plain ``w / max(w)``
    can flush to 0 where XLA divides through a (subnormal) reciprocal.
    """
    _, e = jnp.frexp(jnp.max(w))
    half = e // 2
    return jnp.ldexp(jnp.ldexp(w, -half), half - e)


def make_weighted(
    weight: UpdateWeight,
    *,
    sigma: float | Array = 0.4,
    tx: optax.GradientTransformation | None = None,
    learning_rate: float = 1.0,
    momentum: float = 0.0,
    tx_params: Mapping[str, Any] | None = None,
    adapt_std: bool = False,
    std_min: float = 0.0,
    name: str = "weighted",
    summary: str = "",
) -> SPCAlgorithm:
    """The SPC update of Eq. (3) for any update weight g.

    Args:
      weight: the weight g; its ``params`` become ``params["weight"]``.
      sigma: sampling std σ (scalar or broadcastable to ``(n, nu)``); with ``adapt_std``
        the initial std.
      tx: optax transformation applied to the gradient ``-d``; ``None`` uses
        :func:`default_tx` with ``learning_rate`` and ``momentum`` in ``params["tx"]``.
      learning_rate, momentum: hyper-parameters of the default ``tx`` (ignored otherwise).
      tx_params: for a user ``tx`` built with ``optax.inject_hyperparams``, the
        hyper-parameters to expose as ``params["tx"]`` (default ``{}``).
      adapt_std: CEM-style std: after the mean update, ``std <- max(sqrt(weighted variance
        of the samples around the new mean), std_min)``; ``ask`` then samples with
        ``state.std`` instead of ``params["sigma"]``.
      std_min: the std floor (``params["std_min"]``, adaptive std only).
      name, summary: of the returned record.

    Returns:
      An :class:`~riskdr_core.SPCAlgorithm` with

      * ``init(mean (n, nu), params) -> SPCState`` (``std = σ`` broadcast to ``(n, nu)``),
      * ``ask(key, state, params, K) -> (K, n, nu)``: sample 0 is ``state.mean`` exactly,
        samples ``1..K-1`` are ``mean + std · ε``, ``ε ~ N(0, I)``,
      * ``tell(state, samples (K, n, nu), scores (K,), params) -> (SPCState, SPCInfo)``
        with ``SPCInfo.weights`` the normalized weights ``(K,)`` and ``best_index`` the
        argmin over finite scores (0 if none is finite).
    """
    if tx is None:
        tx = default_tx()
        tx_params = {"learning_rate": learning_rate, "momentum": momentum}
    tx_params = dict(tx_params or {})
    params: dict[str, Any] = {"sigma": sigma, "weight": weight.params, "tx": tx_params}
    if adapt_std:
        params["std_min"] = std_min
    params = _as_params(params)

    def init(mean: Array, params: Params) -> SPCState:
        mean = jnp.asarray(mean)
        dtype = mean.dtype if jnp.issubdtype(mean.dtype, jnp.floating) else jnp.result_type(float)
        mean = jnp.asarray(mean, dtype=dtype)  # an explicit dtype drops weak typing
        std = jnp.broadcast_to(jnp.asarray(params["sigma"], mean.dtype), mean.shape)
        opt_state = _sync_hyperparams(tx.init(mean), params["tx"])
        return SPCState(mean=mean, std=std, opt_state=opt_state, extra=())

    def ask(key: PRNGKey, state: SPCState, params: Params, num_samples: int) -> Array:
        mean = state.mean
        if adapt_std:
            std = state.std
        else:
            std = jnp.broadcast_to(jnp.asarray(params["sigma"], mean.dtype), mean.shape)
        eps = jax.random.normal(key, (num_samples - 1, *mean.shape), mean.dtype)
        return jnp.concatenate([mean[None], mean[None] + std[None] * eps], axis=0)

    def tell(state: SPCState, samples: Array, scores: Array, params: Params
             ) -> tuple[SPCState, SPCInfo]:
        mean = state.mean
        samples = jnp.asarray(samples, mean.dtype)
        key, finite = masked_scores(scores)
        w = weight.weights(key, params["weight"])
        w = jnp.where(finite & jnp.isfinite(w), jnp.maximum(w, 0.0), 0.0).astype(mean.dtype)
        w = _rescale(w)  # max(w) in [0.5, 1): the sum below cannot overflow
        total = jnp.sum(w)
        ok = total > 0
        w = jnp.where(ok, w / jnp.where(ok, total, 1.0), 0.0)
        used = (w > 0)[:, None, None]
        diff = jnp.where(used, samples - mean[None], 0.0)  # 0 · NaN would poison d
        # an elementwise sum, not a matmul: exact for one-hot weights on any backend
        # (no reduced-precision dot such as TF32)
        d = jnp.sum(w[:, None, None] * diff, axis=0)

        opt_state = _sync_hyperparams(state.opt_state, params["tx"])
        updates, opt_state = tx.update(-d, opt_state, mean)
        new_mean = optax.apply_updates(mean, updates)

        if adapt_std:
            dev = jnp.where(used, samples - new_mean[None], 0.0)
            var = jnp.sum(w[:, None, None] * jnp.square(dev), axis=0)
            std_min_ = jnp.asarray(params["std_min"], mean.dtype)
            new_std = jnp.maximum(jnp.sqrt(var), std_min_)
        else:
            new_std = jnp.broadcast_to(jnp.asarray(params["sigma"], mean.dtype), mean.shape)

        new = SPCState(mean=new_mean, std=new_std, opt_state=opt_state, extra=state.extra)
        new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, state)
        info = SPCInfo(weights=w, best_index=jnp.argmin(key).astype(jnp.int32))
        return new, info

    return SPCAlgorithm(name=name, init=init, ask=ask, tell=tell, params=params,
                        summary=summary or f"Eq. (3) with weight {weight.name!r}")


def make_predictive_sampling(sigma: float = 0.4, *, learning_rate: float = 1.0,
                             momentum: float = 0.0) -> SPCAlgorithm:
    """Predictive sampling: ``U <- argmin_k J̄_k`` (with the default ``η = 1, β = 0``).

    Params: ``{"sigma", "weight": {}, "tx": {"learning_rate", "momentum"}}``.
    """
    return make_weighted(make_best(), sigma=sigma, learning_rate=learning_rate,
                         momentum=momentum, name="predictive_sampling",
                         summary="predictive sampling: move to the lowest-cost sample")


def make_mppi(sigma: float = 0.4, temperature: float = 0.1, *, learning_rate: float = 1.0,
              momentum: float = 0.0) -> SPCAlgorithm:
    """MPPI: ``U <- U + Σ_k w_k (U_k - U)``, ``w ∝ exp(-(J̄ - min J̄)/λ)``.

    Params: ``{"sigma", "weight": {"temperature"}, "tx": {"learning_rate", "momentum"}}``.
    """
    return make_weighted(make_softmax(temperature), sigma=sigma, learning_rate=learning_rate,
                         momentum=momentum, name="mppi",
                         summary="MPPI: softmax-weighted average of the samples")


def make_cem(sigma: float = 0.4, elite_fraction: float = 0.1, std_min: float = 0.05, *,
             learning_rate: float = 1.0, momentum: float = 0.0) -> SPCAlgorithm:
    """CEM: mean of the ``ceil(ρK)`` elites; ``std <- max(elite std, std_min)``.

    ``sigma`` is the initial std (``init``); ``ask`` samples with ``state.std``.
    Params: ``{"sigma", "weight": {"elite_fraction"}, "tx": {"learning_rate", "momentum"},
    "std_min"}``.
    """
    return make_weighted(make_elite(elite_fraction), sigma=sigma, learning_rate=learning_rate,
                         momentum=momentum, adapt_std=True, std_min=std_min, name="cem",
                         summary="CEM: elite mean with an adapted, floored diagonal std")


# ------------------------------------------------------------------------------ plugins
class _TxConfig(PluginConfig):
    sigma: float = Field(0.4, ge=0.0, description="sampling std σ of the control knots")
    learning_rate: float = Field(1.0, gt=0.0, description="step size η (1 = Eq. (3))")
    momentum: float = Field(0.0, ge=0.0, lt=1.0, description="sgd momentum β (0 = Eq. (3))")


class PredictiveSamplingConfig(_TxConfig):
    """Config of ``predictive_sampling``."""


class MPPIConfig(_TxConfig):
    """Config of ``mppi``."""

    temperature: float = Field(0.1, gt=0.0, description="softmax temperature λ > 0")


class CEMConfig(_TxConfig):
    """Config of ``cem`` (``sigma`` is the initial std)."""

    elite_fraction: float = Field(0.1, gt=0.0, le=1.0, description="elite fraction ρ")
    std_min: float = Field(0.05, ge=0.0, description="floor of the adapted std")


class WeightedConfig(_TxConfig):
    """Config of ``weighted``: Eq. (3) with any registered ``riskdr.weights`` plugin."""

    weight: str = Field("softmax", description="name of a riskdr.weights plugin")
    weight_config: dict[str, Any] = Field(default_factory=dict,
                                          description="config of that weight plugin")
    adapt_std: bool = Field(False, description="adapt the std like CEM")
    std_min: float = Field(0.0, ge=0.0, description="std floor (adapt_std only)")


@plugin(PredictiveSamplingConfig, summary="predictive sampling: move to the best sample")
def predictive_sampling(config: PredictiveSamplingConfig) -> SPCAlgorithm:
    """Predictive sampling: move to the lowest-cost sample."""
    return make_predictive_sampling(config.sigma, learning_rate=config.learning_rate,
                                    momentum=config.momentum)


@plugin(MPPIConfig, summary="MPPI: softmax-weighted average of the samples")
def mppi(config: MPPIConfig) -> SPCAlgorithm:
    """MPPI: softmax-weighted average of the samples."""
    return make_mppi(config.sigma, config.temperature, learning_rate=config.learning_rate,
                     momentum=config.momentum)


@plugin(CEMConfig, summary="CEM: elite mean, adapted diagonal std with a floor")
def cem(config: CEMConfig) -> SPCAlgorithm:
    """CEM: elite mean, adapted diagonal std with a floor."""
    return make_cem(config.sigma, config.elite_fraction, config.std_min,
                    learning_rate=config.learning_rate, momentum=config.momentum)


@plugin(WeightedConfig, summary="Eq. (3) with any registered update weight")
def weighted(config: WeightedConfig) -> SPCAlgorithm:
    """Eq. (3) with any registered update weight."""
    g = load("weights", config.weight, **config.weight_config)
    return make_weighted(g, sigma=config.sigma, learning_rate=config.learning_rate,
                         momentum=config.momentum, adapt_std=config.adapt_std,
                         std_min=config.std_min, name=f"weighted[{config.weight}]")
