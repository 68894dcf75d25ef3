"""SPC building blocks: the weighted update of Eq. (3) and score helpers for update weights.

Plugins of the groups ``riskdr.weights`` and ``riskdr.spc`` build on these:

* :func:`masked_scores` and :func:`ranks` turn scores ``(K,)`` (lower is better; NaN and
  ±inf are invalid samples) into finite-masked keys and ranks;
* :func:`make_weighted` turns any :class:`~riskdr_core.UpdateWeight` g into an
  :class:`~riskdr_core.SPCAlgorithm` (Gaussian sampling around the mean, the g-weighted
  update through an optax transformation, :func:`default_tx` by default).

Float hyper-parameters live in the ``params`` pytree (see :func:`riskdr_core.as_params`),
so changing them does not recompile.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import optax

from riskdr_core.protocols import (
    Params,
    PRNGKey,
    SPCAlgorithm,
    SPCInfo,
    SPCState,
    UpdateWeight,
    as_params,
)

Array = jax.Array

__all__ = ["default_tx", "make_weighted", "masked_scores", "ranks"]


def masked_scores(scores: Array) -> tuple[Array, Array]:
    """Float scores ``(K,)`` with non-finite entries replaced by ``+inf``, and the finite mask.

    Returns:
      ``(key, finite)``: ``key`` ``(K,)`` float, ``finite`` ``(K,)`` bool.
    """
    scores = jnp.asarray(scores)
    if not jnp.issubdtype(scores.dtype, jnp.floating):
        scores = scores.astype(jnp.result_type(float))
    finite = jnp.isfinite(scores)
    return jnp.where(finite, scores, jnp.inf), finite


def ranks(scores: Array) -> Array:
    """Rank of each score ``(K,) -> (K,)`` int: 0 is the lowest; ties keep index order.

    Non-finite scores rank after every finite one.
    """
    key, _ = masked_scores(scores)
    order = jnp.argsort(key, stable=True)
    return jnp.argsort(order, stable=True)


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
    replan_reset: float = 0.0,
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
      replan_reset: ``ρ ∈ [0, 1]`` (``params["replan_reset"]``, adaptive std only): at each
        replan (``warm_start``) the sampling variance returns that fraction of the way to
        σ², ``std <- max(sqrt((1 - ρ) std² + ρ σ²), std_min)``; 0 carries the adapted std
        over, 1 restarts every replan from σ.
      name, summary: of the returned record.

    Returns:
      An :class:`~riskdr_core.SPCAlgorithm` with

      * ``init(mean (n, nu), params) -> SPCState`` (``std = σ`` broadcast to ``(n, nu)``),
      * ``ask(key, state, params, K) -> (K, n, nu)``: sample 0 is ``state.mean`` exactly,
        samples ``1..K-1`` are ``mean + std · ε``, ``ε ~ N(0, I)``,
      * ``tell(state, samples (K, n, nu), scores (K,), params) -> (SPCState, SPCInfo)``
        with ``SPCInfo.weights`` the normalized weights ``(K,)`` and ``best_index`` the
        argmin over finite scores (0 if none is finite),
      * with ``adapt_std``, ``warm_start(state, params) -> SPCState`` (the ``replan_reset``
        rule above; the mean and optax state are kept).
    """
    if tx is None:
        tx = default_tx()
        tx_params = {"learning_rate": learning_rate, "momentum": momentum}
    tx_params = dict(tx_params or {})
    params: dict[str, Any] = {"sigma": sigma, "weight": weight.params, "tx": tx_params}
    if adapt_std:
        params["std_min"] = std_min
        params["replan_reset"] = replan_reset
    params = as_params(params)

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

    def warm_start(state: SPCState, params: Params) -> SPCState:
        dtype = state.std.dtype
        rho = jnp.asarray(params["replan_reset"], dtype)
        sigma = jnp.asarray(params["sigma"], dtype)
        var = (1 - rho) * jnp.square(state.std) + rho * jnp.square(sigma)
        std = jnp.maximum(jnp.sqrt(var), jnp.asarray(params["std_min"], dtype))
        return state._replace(std=jnp.broadcast_to(std, state.std.shape))

    return SPCAlgorithm(name=name, init=init, ask=ask, tell=tell, params=params,
                        summary=summary or f"Eq. (3) with weight {weight.name!r}",
                        warm_start=warm_start if adapt_std else None)
