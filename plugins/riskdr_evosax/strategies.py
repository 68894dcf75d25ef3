"""evosax strategies behind riskdr's SPC protocol (``init / ask / tell`` with traced params).

The search space is the flattened nominal tape: ``n · nu`` numbers for knots ``(n, nu)``.
Each algorithm keeps evosax's own state in ``SPCState.extra``; ``SPCState.mean`` is the
strategy's mean and the single source of truth for it: ``ask`` and ``tell`` write it into
the evosax state before calling evosax, so the planner's warm start (which time-shifts
``SPCState.mean`` only) moves the strategy's mean too.

The covariance (CMA-ES's ``C``, the diagonal of Sep-CMA-ES and SNES), the step size and the
evolution paths stay attached to the knot indices, unshifted, like CEM's adapted std. Between
replans the planner calls ``warm_start``, which moves them ``replan_reset`` (a traced param
in ``[0, 1]``) of the way back to the initial search distribution: CMA's covariance
``std² C`` to ``σ² I`` with the evolution paths scaled by ``1 - replan_reset``, SNES's
variance to ``σ²``. With ``1`` (the default) every replan restarts the adaptation from σ
around the warm-started mean; carried over (``0``), one generation per replan on a
nearly flat objective (Push-T before contact) shrinks the step size and ``C`` to a
standstill within a second of simulated time.
Transporting ``C`` through the shift matrix ``S`` (``C <- A C Aᵀ``, ``A = S ⊗ I``) would
shrink the variance of every interpolated knot at every replan (the rows of ``S`` have norm
< 1 between knots) and make ``C`` singular where the held tail repeats the last knot, which
collapses exploration over a closed loop; the strategy's own adaptation, which runs at
every replan, tracks the moving problem instead. With zero-order hold and a replan period
shorter than the knot spacing (the paper's settings), ``S`` is the identity anyway.

Population size is the planner's ``K`` (the static ``num_samples`` of ``ask``; ``tell``
reads it from the samples' shape). Sample 0 of ``ask`` is the mean itself (so the nominal is
always a candidate); the other ``K - 1`` are evosax's samples. Scores are the fitness (lower
is better); a non-finite score marks a failed evaluation: its sample is replaced by the mean
before evosax sees it (so it moves nothing) and evosax ranks it last. If every score is
non-finite the state is returned unchanged.

``SPCInfo.weights`` are the positive parts of the strategy's mean-update weights over the
samples (evosax's shaped fitness, negated for OpenAI-ES), normalized to sum to 1, and 0 for
non-finite scores.

evosax builds its (population-size and dimension dependent) default params at trace time;
riskdr's params replace the fields listed per algorithm below, so changing them never
recompiles. The SPC protocol's ``ask`` returns samples only; the one state change evosax's
``ask`` makes (CMA-ES's eigendecomposition of ``C``) is deterministic, and ``tell`` redoes
it before the update.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib.metadata import version
from typing import Any, Literal

import jax
import jax.numpy as jnp
import optax
from pydantic import Field

from riskdr_core import ConfigError, PluginConfig, SPCAlgorithm, SPCInfo, SPCState, plugin
from riskdr_evosax import INSTALL_HINT

try:
    from evosax.algorithms import CMA_ES, SNES, Open_ES, Sep_CMA_ES
except ImportError as exc:  # the registry reports it as "not installed (optional)"
    raise ImportError(f"riskdr's evosax strategies need evosax, which is not installed "
                      f"({exc}); install it with: {INSTALL_HINT}", name="evosax") from exc

Array = jax.Array
Params = Any  # a pytree of float32 arrays (riskdr_core's Params)

EVOSAX_VERSION = version("evosax")

__all__ = [
    "EVOSAX_VERSION",
    "CMAESConfig",
    "OpenESConfig",
    "SNESConfig",
    "SepCMAESConfig",
    "cma_es",
    "make_strategy",
    "open_es",
    "sep_cma_es",
    "snes",
]

#: default ``replan_reset`` of CMA-ES / Sep-CMA-ES and SNES (docs/algorithms.md)
CMA_REPLAN_RESET = 1.0
SNES_REPLAN_RESET = 1.0

_INIT_POPULATION = 4  # evosax's state shapes do not depend on the population size


def _as_params(params: Params) -> Params:
    """Python floats of a params pytree as float32 arrays (so they trace, not bake)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(float)), params)


def _strong(tree: Any) -> Any:
    """Drop weak typing from every leaf (a ``lax.scan`` carry must keep its types)."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


def _sync_hyperparams(opt_state: Any, tx_params: Mapping[str, Any]) -> Any:
    """Write ``tx_params`` into an ``optax.inject_hyperparams`` state."""
    if not tx_params:
        return opt_state
    hyper = dict(opt_state.hyperparams)
    for key, value in tx_params.items():
        hyper[key] = jnp.asarray(value, dtype=jnp.asarray(hyper[key]).dtype)
    return opt_state._replace(hyperparams=hyper)


@dataclass(frozen=True)
class _Spec:
    """How one evosax strategy maps onto riskdr's params (static, hashable)."""

    name: str
    build: Callable[[int, int], Any]  # (population_size, num_dims) -> evosax strategy
    # (evosax default params, riskdr params) -> evosax params
    es_params: Callable[[Any, Params], Any]
    # (evosax state, riskdr params) -> evosax state, applied before every ask and tell
    sync: Callable[[Any, Params], Any]
    std: Callable[[Any], Array]  # evosax state -> per-dimension sampling std (d,)
    sign: float  # +1: shaped fitness are the mean's weights; -1: their negation
    min_population: int = 2
    even_population: bool = False
    # (evosax state, riskdr params) -> evosax state between two replans (None: keep it)
    warm: Callable[[Any, Params], Any] | None = None


@functools.lru_cache(maxsize=64)
def _strategy(spec: _Spec, population_size: int, num_dims: int) -> Any:
    """One evosax strategy per (spec, K, d), so evosax's jitted methods reuse their traces."""
    if population_size < spec.min_population:
        raise ConfigError(f"spc plugin {spec.name!r} needs at least {spec.min_population} "
                          f"samples (planner.samples), got {population_size}")
    if spec.even_population and population_size % 2:
        raise ConfigError(f"spc plugin {spec.name!r} needs an even number of samples "
                          f"(planner.samples), got {population_size}")
    # evosax computes arrays in its constructor: keep them concrete even when the first
    # call comes from inside a trace (the object outlives it in this cache)
    with jax.ensure_compile_time_eval():
        return spec.build(population_size, num_dims)


def make_strategy(spec: _Spec, params: Mapping[str, Any], summary: str) -> SPCAlgorithm:
    """An :class:`~riskdr_core.SPCAlgorithm` running the evosax strategy ``spec``.

    * ``init(mean (n, nu), params) -> SPCState`` (``extra`` = evosax's state),
    * ``ask(key, state, params, K) -> (K, n, nu)``, sample 0 = ``state.mean``,
    * ``tell(state, samples (K, n, nu), scores (K,), params) -> (SPCState, SPCInfo)``,
    * ``warm_start(state, params) -> SPCState`` if ``spec.warm`` is set (between replans).
    """
    params = _as_params(dict(params))

    def evosax_state(es: Any, state: SPCState, p: Params) -> tuple[Any, Any]:
        ep = spec.es_params(es.default_params, p)
        est = state.extra.replace(mean=state.mean.reshape(-1))
        return spec.sync(est, p), ep

    def spc_state(mean: Array, est: Any) -> SPCState:
        std = spec.std(est).reshape(mean.shape).astype(mean.dtype)
        return SPCState(mean=mean, std=std, opt_state=(), extra=_strong(est))

    def init(mean: Array, p: Params) -> SPCState:
        mean = jnp.asarray(mean)
        dtype = mean.dtype if jnp.issubdtype(mean.dtype, jnp.floating) else jnp.float32
        mean = jnp.asarray(mean, dtype=dtype)
        es = _strategy(spec, _INIT_POPULATION, mean.size)
        ep = spec.es_params(es.default_params, p)
        est = es.init(jax.random.key(0), mean.reshape(-1), ep)
        return spc_state(mean, spec.sync(est, p))

    def ask(key: Array, state: SPCState, p: Params, num_samples: int) -> Array:
        mean = state.mean
        es = _strategy(spec, int(num_samples), mean.size)
        est, ep = evosax_state(es, state, p)
        population, _ = es.ask(key, est, ep)
        population = population.astype(mean.dtype).reshape(num_samples, *mean.shape)
        return population.at[0].set(mean)

    def tell(state: SPCState, samples: Array, scores: Array, p: Params
             ) -> tuple[SPCState, SPCInfo]:
        mean = state.mean
        num = samples.shape[0]
        es = _strategy(spec, num, mean.size)
        est, ep = evosax_state(es, state, p)
        _, est = es.ask(jax.random.key(0), est, ep)  # its deterministic state update only
        scores = jnp.asarray(scores)
        finite = jnp.isfinite(scores)
        flat = jnp.asarray(samples, mean.dtype).reshape(num, -1)
        flat = jnp.where(finite[:, None], flat, mean.reshape(1, -1))
        fitness = jnp.where(finite, scores, jnp.nan).astype(mean.dtype)
        new_est, _ = es.tell(jax.random.key(0), flat, fitness, est, ep)
        new_est = spec.sync(new_est, p)
        new = spc_state(new_est.mean.reshape(mean.shape).astype(mean.dtype), new_est)

        shaped = es.fitness_shaping_fn(flat, fitness, est, ep)
        w = jnp.where(finite, jnp.maximum(spec.sign * shaped, 0.0), 0.0).astype(mean.dtype)
        total = jnp.sum(w)
        ok = jnp.any(finite) & (total > 0)
        w = jnp.where(ok, w / jnp.where(ok, total, 1.0), 0.0)
        new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, state)
        best = jnp.argmin(jnp.where(finite, scores, jnp.inf)).astype(jnp.int32)
        return new, SPCInfo(weights=w, best_index=best)

    def warm_start(state: SPCState, p: Params) -> SPCState:
        est = state.extra.replace(mean=state.mean.reshape(-1))
        return spc_state(state.mean, spec.sync(spec.warm(est, p), p))

    return SPCAlgorithm(name=spec.name, init=init, ask=ask, tell=tell, params=params,
                        summary=summary,
                        warm_start=None if spec.warm is None else warm_start)


# ------------------------------------------------------------------ CMA-ES, Sep-CMA-ES
def _toward_sigma(est: Any, p: Params) -> tuple[Any, Any, Any]:
    """``ρ``, the blended step size ``sqrt((1 - ρ) std² + ρ σ²)`` and ``(1 - ρ) std²``."""
    dtype = jnp.asarray(est.std).dtype
    rho = jnp.asarray(p["replan_reset"], dtype)
    sigma = jnp.asarray(p["sigma"], dtype)
    kept = (1 - rho) * jnp.square(est.std)
    return rho, jnp.sqrt(kept + rho * jnp.square(sigma)), kept


def _cma_warm(est: Any, p: Params) -> Any:
    """Between replans: the search covariance ``std² C`` moves ``ρ`` of the way to ``σ² I``
    and the evolution paths decay by ``1 - ρ`` (``ρ = 1``: a restart, generation count 0
    included; ``0``: carry over).

    Works for the full ``C (d, d)`` and Sep-CMA-ES's diagonal ``C (d,)``.
    """
    rho, std, kept = _toward_sigma(est, p)
    sigma2 = jnp.square(jnp.asarray(p["sigma"], std.dtype))
    eye = jnp.eye(est.C.shape[0], dtype=est.C.dtype) if est.C.ndim == 2 else 1.0
    cov = kept * est.C + rho * sigma2 * eye
    std_c = jnp.clip(std, p["std_min"], p["std_max"]).astype(std.dtype)
    # a full restart also restarts the generation count, which scales the step-size path's
    # expected norm in the h_σ test (a fresh zero path after many generations would pass it)
    gen = jnp.where(rho >= 1, jnp.zeros_like(est.generation_counter), est.generation_counter)
    return est.replace(std=std_c, C=(cov / jnp.square(std_c)).astype(est.C.dtype),
                       p_std=(1 - rho) * est.p_std, p_c=(1 - rho) * est.p_c,
                       generation_counter=gen)


def _cma_params(default: Any, p: Params) -> Any:
    return default.replace(std_init=p["sigma"], std_min=p["std_min"], std_max=p["std_max"],
                           c_mean=p["c_mean"])


def _keep(est: Any, p: Params) -> Any:
    return est


def _cma_build(cls: type, active: bool | None) -> Callable[[int, int], Any]:
    def build(population_size: int, num_dims: int) -> Any:
        es = cls(population_size=population_size, solution=jnp.zeros(num_dims))
        if active is not None:  # read by its default params (the recombination weights)
            es.use_negative_weights = active
        return es
    return build


class _CMAConfig(PluginConfig):
    sigma: float = Field(0.4, gt=0.0, description="initial step size σ (std of the knots)",
                         json_schema_extra={"cli": "--sigma"})
    std_min: float = Field(0.05, ge=0.0, description="floor of the adapted step size σ")
    std_max: float = Field(10.0, gt=0.0, description="ceiling of the adapted step size σ")
    c_mean: float = Field(1.0, gt=0.0, description="learning rate of the mean (1 = CMA-ES)")
    replan_reset: float = Field(CMA_REPLAN_RESET, ge=0.0, le=1.0, description=(
        "at each replan, fraction of the way the covariance std²·C returns to sigma²·I "
        "(the evolution paths decay by 1 - replan_reset; 0 = carry over, 1 = restart)"))


class CMAESConfig(_CMAConfig):
    """Config of ``cma_es``."""

    active: bool = Field(True, description=(
        "active CMA: negative weights for the worst samples in the covariance update "
        "(static)"))


class SepCMAESConfig(_CMAConfig):
    """Config of ``sep_cma_es``."""


def _cma_dict(config: _CMAConfig) -> dict[str, float]:
    return {"sigma": config.sigma, "std_min": config.std_min, "std_max": config.std_max,
            "c_mean": config.c_mean, "replan_reset": config.replan_reset}


@plugin(CMAESConfig, summary=f"CMA-ES, full covariance over all knots (evosax "
                             f"{EVOSAX_VERSION})")
def cma_es(config: CMAESConfig) -> SPCAlgorithm:
    """CMA-ES with a full (n·nu)² covariance, through evosax."""
    spec = _Spec("cma_es", _cma_build(CMA_ES, config.active),
                 _cma_params, _keep,
                 std=lambda est: est.std * jnp.sqrt(jnp.diagonal(est.C)), sign=1.0,
                 warm=_cma_warm)
    return make_strategy(spec, _cma_dict(config),
                         f"CMA-ES (evosax {EVOSAX_VERSION}), full covariance")


@plugin(SepCMAESConfig, summary=f"Sep-CMA-ES, diagonal covariance (evosax {EVOSAX_VERSION})")
def sep_cma_es(config: SepCMAESConfig) -> SPCAlgorithm:
    """Separable CMA-ES (diagonal covariance), through evosax."""
    spec = _Spec("sep_cma_es", _cma_build(Sep_CMA_ES, None),
                 _cma_params, _keep, std=lambda est: est.std * jnp.sqrt(est.C), sign=1.0,
                 warm=_cma_warm)
    return make_strategy(spec, _cma_dict(config),
                         f"Sep-CMA-ES (evosax {EVOSAX_VERSION}), diagonal covariance")


# ------------------------------------------------------------------ OpenAI-ES, SNES
def _optimizer(name: str) -> optax.GradientTransformation:
    """The mean's optax optimizer with ``learning_rate`` injected as state data."""
    make = {"sgd": optax.sgd, "adam": optax.adam}[name]
    return optax.inject_hyperparams(make)(learning_rate=1.0)


class OpenESConfig(PluginConfig):
    """Config of ``open_es``."""

    sigma: float = Field(0.4, gt=0.0, description="sampling std σ (constant)",
                         json_schema_extra={"cli": "--sigma"})
    learning_rate: float = Field(0.1, gt=0.0, description="learning rate of the optimizer")
    optimizer: Literal["adam", "sgd"] = Field("adam", description=(
        "optax optimizer of the mean on the centered-rank gradient estimate (static)"))
    antithetic: bool = Field(True, description=(
        "mirrored samples ±ε (static); either way K must be even"))


@plugin(OpenESConfig, summary=f"OpenAI-ES, rank-based gradient on the mean (evosax "
                              f"{EVOSAX_VERSION})")
def open_es(config: OpenESConfig) -> SPCAlgorithm:
    """OpenAI-ES: optax step on a centered-rank gradient estimate, through evosax."""
    antithetic = config.antithetic

    def build(population_size: int, num_dims: int) -> Any:
        return Open_ES(population_size=population_size, solution=jnp.zeros(num_dims),
                       use_antithetic_sampling=antithetic,
                       optimizer=_optimizer(config.optimizer))

    def sync(est: Any, p: Params) -> Any:
        std = jnp.asarray(p["sigma"], est.mean.dtype)
        return est.replace(std=std, opt_state=_sync_hyperparams(est.opt_state, p["tx"]))

    spec = _Spec("open_es", build, lambda default, p: default, sync,
                 std=lambda est: jnp.broadcast_to(est.std, est.mean.shape), sign=-1.0,
                 even_population=True)  # evosax's Open_ES asserts it
    return make_strategy(spec, {"sigma": config.sigma,
                                "tx": {"learning_rate": config.learning_rate}},
                         f"OpenAI-ES (evosax {EVOSAX_VERSION})")


class SNESConfig(PluginConfig):
    """Config of ``snes``."""

    sigma: float = Field(0.4, gt=0.0, description="initial per-dimension std",
                         json_schema_extra={"cli": "--sigma"})
    learning_rate: float = Field(1.0, gt=0.0, description="learning rate of the mean")
    std_learning_rate: float = Field(1.0, gt=0.0, description=(
        "multiplier of SNES's std learning rate (3 + ln d) / (5 √d), d = n · nu"))
    replan_reset: float = Field(SNES_REPLAN_RESET, ge=0.0, le=1.0, description=(
        "at each replan, fraction of the way the variance returns to sigma² (0 = carry "
        "the adapted std over, 1 = restart from sigma)"))


@plugin(SNESConfig, summary=f"SNES, natural gradient on mean and diagonal std (evosax "
                            f"{EVOSAX_VERSION})")
def snes(config: SNESConfig) -> SPCAlgorithm:
    """Separable natural evolution strategy, through evosax."""

    def build(population_size: int, num_dims: int) -> Any:
        return SNES(population_size=population_size, solution=jnp.zeros(num_dims),
                    optimizer=_optimizer("sgd"))

    def es_params(default: Any, p: Params) -> Any:
        return default.replace(std_init=p["sigma"],
                               lr_std_init=default.lr_std_init * p["std_learning_rate"])

    def sync(est: Any, p: Params) -> Any:
        d = est.mean.size
        lr_std = (3 + jnp.log(d)) / (5 * jnp.sqrt(d)) * p["std_learning_rate"]
        return est.replace(lr_std=jnp.asarray(lr_std, jnp.asarray(est.lr_std).dtype),
                           opt_state=_sync_hyperparams(est.opt_state, p["tx"]))

    def warm(est: Any, p: Params) -> Any:
        return est.replace(std=_toward_sigma(est, p)[1])

    spec = _Spec("snes", build, es_params, sync, std=lambda est: est.std, sign=1.0,
                 warm=warm)
    return make_strategy(spec, {"sigma": config.sigma,
                                "std_learning_rate": config.std_learning_rate,
                                "replan_reset": config.replan_reset,
                                "tx": {"learning_rate": config.learning_rate}},
                         f"SNES (evosax {EVOSAX_VERSION})")
