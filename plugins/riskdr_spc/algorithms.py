"""SPC algorithms as pure ``init / ask / tell``: configurations of the weighted update of Eq. (3).

The update itself is :func:`riskdr_core.make_weighted` (re-exported here with
:func:`riskdr_core.default_tx`); this module names its configurations.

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
  with ``state.std``; between replans (``warm_start``) the variance moves ``replan_reset``
  of the way back to σ²,
* ``weighted``: any registered ``riskdr.weights`` plugin (third-party included).

Params layout (a dict of float32 arrays; every leaf may be changed without recompiling and
``vmap``-ed over)::

    {"sigma": σ,                       # sampling std (initial std for adaptive-std)
     "weight": {...},                  # params of the update weight g
     "tx": {"learning_rate": η,        # hyper-parameters written into the optax state
            "momentum": β},            #   (default tx; {} for a user tx without them)
     "std_min": σ_min,                 # adaptive-std algorithms (cem) only
     "replan_reset": ρ_r}              #   (likewise)

If every score is non-finite, all weights are zero and ``tell`` returns the state unchanged.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from riskdr_core import PluginConfig, SPCAlgorithm, default_tx, load, make_weighted, plugin
from riskdr_spc.weights import make_best, make_elite, make_softmax

#: CEM's closed-loop defaults (measured on Push-T; docs/algorithms.md): restart the std from
#: σ at every replan, and take the mean of the best 2 % of the samples (3 of K = 128)
CEM_REPLAN_RESET = 1.0
CEM_ELITE_FRACTION = 0.02

__all__ = [
    "CEM_ELITE_FRACTION",
    "CEM_REPLAN_RESET",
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


def make_cem(sigma: float = 0.4, elite_fraction: float = CEM_ELITE_FRACTION,
             std_min: float = 0.05,
             replan_reset: float = CEM_REPLAN_RESET, *, learning_rate: float = 1.0,
             momentum: float = 0.0) -> SPCAlgorithm:
    """CEM: mean of the ``ceil(ρK)`` elites; ``std <- max(elite std, std_min)``.

    ``sigma`` is the initial std (``init``); ``ask`` samples with ``state.std``; between
    replans ``warm_start`` moves the variance ``replan_reset`` of the way back to σ².
    Params: ``{"sigma", "weight": {"elite_fraction"}, "tx": {"learning_rate", "momentum"},
    "std_min", "replan_reset"}``.
    """
    return make_weighted(make_elite(elite_fraction), sigma=sigma, learning_rate=learning_rate,
                         momentum=momentum, adapt_std=True, std_min=std_min,
                         replan_reset=replan_reset, name="cem",
                         summary="CEM: elite mean with an adapted, floored diagonal std")


# ------------------------------------------------------------------------------ plugins
class _TxConfig(PluginConfig):
    sigma: float = Field(0.4, ge=0.0, description="sampling std σ of the control knots",
                         json_schema_extra={"cli": "--sigma"})
    learning_rate: float = Field(1.0, gt=0.0, description="step size η (1 = Eq. (3))")
    momentum: float = Field(0.0, ge=0.0, lt=1.0, description="sgd momentum β (0 = Eq. (3))")


class PredictiveSamplingConfig(_TxConfig):
    """Config of ``predictive_sampling``."""


class MPPIConfig(_TxConfig):
    """Config of ``mppi``."""

    temperature: float = Field(0.1, gt=0.0, description="softmax temperature λ > 0")


class CEMConfig(_TxConfig):
    """Config of ``cem`` (``sigma`` is the initial std)."""

    elite_fraction: float = Field(CEM_ELITE_FRACTION, gt=0.0, le=1.0,
                                  description="elite fraction ρ")
    std_min: float = Field(0.05, ge=0.0, description="floor of the adapted std")
    replan_reset: float = Field(CEM_REPLAN_RESET, ge=0.0, le=1.0, description=(
        "fraction of the way the variance returns to sigma² at each replan (0 = carry the "
        "adapted std over, 1 = restart from sigma)"))


class WeightedConfig(_TxConfig):
    """Config of ``weighted``: Eq. (3) with any registered ``riskdr.weights`` plugin."""

    weight: str = Field("softmax", description="name of a riskdr.weights plugin")
    weight_config: dict[str, Any] = Field(default_factory=dict,
                                          description="config of that weight plugin")
    adapt_std: bool = Field(False, description="adapt the std like CEM")
    std_min: float = Field(0.0, ge=0.0, description="std floor (adapt_std only)")
    replan_reset: float = Field(0.0, ge=0.0, le=1.0, description=(
        "fraction of the way the variance returns to sigma² at each replan (adapt_std "
        "only)"))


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
                    config.replan_reset, learning_rate=config.learning_rate,
                    momentum=config.momentum)


@plugin(WeightedConfig, summary="Eq. (3) with any registered update weight")
def weighted(config: WeightedConfig) -> SPCAlgorithm:
    """Eq. (3) with any registered update weight."""
    g = load("weights", config.weight, **config.weight_config)
    return make_weighted(g, sigma=config.sigma, learning_rate=config.learning_rate,
                         momentum=config.momentum, adapt_std=config.adapt_std,
                         std_min=config.std_min, replan_reset=config.replan_reset,
                         name=f"weighted[{config.weight}]")
