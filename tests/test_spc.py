"""Tests of the built-in update weights (riskdr.weights) and SPC algorithms (riskdr.spc).

The conformance suites run over every *registered* plugin of both groups, so a new
built-in (or an installed third-party plugin) is checked without touching this file.
"""

from __future__ import annotations

import collections
import functools
import math
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from riskdr_spc import (
    make_best,
    make_elite,
    make_softmax,
    make_weighted,
)
from riskdr_spc.weights import num_elites

import riskdr_core as rd

SPC_NAMES = sorted({info.name for info in rd.available("spc")})
WEIGHT_NAMES = sorted({info.name for info in rd.available("weights")})
N, NU, K = 3, 2, 16
TARGET = jnp.array([[1.5, -1.0], [0.5, 1.2], [-1.3, 0.8]], jnp.float32)


def quadratic(U):
    """J(U) = ||U - U*||² over the last two axes: (..., n, nu) -> (...)."""
    return jnp.sum(jnp.square(U - TARGET), axis=(-2, -1))


def _scale_params(params, factor):
    return jax.tree.map(lambda x: x * factor, params)


def _batch_params(params, factors=(1.0, 0.5, 0.25)):
    return jax.tree.map(lambda x: jnp.stack([x * f for f in factors]), params)


class Jitted:
    """An algorithm with jitted ``init / ask / tell`` and a jitted 30-step optimization.

    ``traces[name]`` counts how often each jitted function was traced (a Python side
    effect that only runs while tracing), so tests can assert that nothing retraces.
    """

    def __init__(self, algo):
        self.algo, self.name, self.params = algo, algo.name, algo.params
        self.traces = collections.Counter()

        def counted(name, fn):
            def traced(*args):
                self.traces[name] += 1
                return fn(*args)
            return traced

        def run(params, key, iters=30, num_samples=64):
            state = algo.init(jnp.zeros((N, NU)), params)

            def body(state, k):
                samples = algo.ask(k, state, params, num_samples)
                state, _ = algo.tell(state, samples, quadratic(samples), params)
                return state, (quadratic(state.mean), state.std)

            return jax.lax.scan(body, state, jax.random.split(key, iters))

        self.init = jax.jit(counted("init", algo.init))
        self.ask = jax.jit(counted("ask", algo.ask), static_argnums=3)
        self.tell = jax.jit(counted("tell", algo.tell))
        self.run = jax.jit(counted("run", run), static_argnums=(2, 3))

    def optimize(self, params=None, seed=0):
        return self.run(self.params if params is None else params, jax.random.key(seed))


def _not_installed(exc: Exception) -> bool:
    """A plugin whose optional dependency is missing (e.g. evosax): skipped, not failed."""
    return isinstance(exc, rd.PluginLoadError) and "not installed" in str(exc)


@functools.cache
def compiled(name):
    """The default-config plugin ``name`` of group spc, jitted once for the whole module."""
    try:
        return Jitted(rd.load("spc", name))
    except rd.PluginLoadError as exc:
        if _not_installed(exc):
            pytest.skip(f"spc plugin {name!r}: {exc}")
        raise


@functools.cache
def weight_fn(name):
    """``jax.jit`` of the weights function of plugin ``name`` (params traced)."""
    return jax.jit(rd.load("weights", name).weights)


@pytest.fixture(scope="module", params=SPC_NAMES)
def algo(request):
    return compiled(request.param)


@pytest.fixture(scope="module", params=WEIGHT_NAMES)
def weight(request):
    return rd.load("weights", request.param)


# ------------------------------------------------------------------ registry & configs
def test_registered_builtins_are_healthy():
    assert {"predictive_sampling", "mppi", "cem", "weighted"} <= set(SPC_NAMES)
    assert {"best", "softmax", "elite"} <= set(WEIGHT_NAMES)
    for info in rd.inspect_plugins("spc") + rd.inspect_plugins("weights"):
        if info.distribution == "riskdr" and "not installed" not in info.error:
            assert info.status == "ok", info.error
            assert info.summary


@pytest.mark.parametrize(("group", "name", "config", "field"), [
    ("spc", "mppi", {"temperature": 0}, "temperature"),
    ("spc", "mppi", {"sigma": -1}, "sigma"),
    ("spc", "predictive_sampling", {"sigma": -1.0}, "sigma"),
    ("spc", "cem", {"elite_fraction": 1.5}, "elite_fraction"),
    ("spc", "cem", {"elite_fraction": 0.0}, "elite_fraction"),
    ("spc", "cem", {"std_min": -0.1}, "std_min"),
    ("spc", "cem", {"sigma": float("inf")}, "sigma"),
    ("spc", "predictive_sampling", {"momentum": 1.0}, "momentum"),
    ("spc", "predictive_sampling", {"learning_rate": 0.0}, "learning_rate"),
    ("spc", "predictive_sampling", {"bogus": 1}, "bogus"),
    ("spc", "weighted", {"weight": "softmax", "weight_config": {"temperature": 0}},
     "temperature"),
    ("spc", "weighted", {"weight": "elite", "weight_config": {"nope": 1}}, "nope"),
    ("weights", "softmax", {"temperature": 0.0}, "temperature"),
    ("weights", "softmax", {"temperature": -2.0}, "temperature"),
    ("weights", "elite", {"elite_fraction": 1.5}, "elite_fraction"),
    ("weights", "best", {"temperature": 1.0}, "temperature"),
])
def test_bad_config_names_the_field(group, name, config, field):
    with pytest.raises(rd.ConfigError, match=field):
        rd.load(group, name, **config)


def test_weighted_unknown_weight():
    with pytest.raises(rd.PluginNotFoundError, match="nope"):
        rd.load("spc", "weighted", weight="nope")


# ------------------------------------------------------------- SPC conformance suite
def test_spc_shapes_and_nominal_sample(algo):
    mean = jnp.linspace(-1.0, 1.0, N * NU, dtype=jnp.float32).reshape(N, NU)
    state = algo.init(mean, algo.params)
    assert state.mean.shape == state.std.shape == (N, NU)
    samples = algo.ask(jax.random.key(0), state, algo.params, K)
    assert samples.shape == (K, N, NU) and samples.dtype == mean.dtype
    np.testing.assert_array_equal(samples[0], mean)
    assert not np.allclose(samples[1:], mean)
    new, info = algo.tell(state, samples, quadratic(samples), algo.params)
    assert jax.tree.structure(new) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(state), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert info.weights.shape == (K,) and info.best_index.shape == ()
    assert np.all(info.weights >= 0)
    np.testing.assert_allclose(np.sum(info.weights), 1.0, rtol=1e-5)
    assert int(info.best_index) == int(np.argmin(quadratic(samples)))
    assert np.all(np.isfinite(new.mean)) and np.all(new.std >= 0)
    # the raw (un-jitted) functions agree with the jitted ones
    raw_samples = algo.algo.ask(jax.random.key(0), state, algo.params, K)
    np.testing.assert_allclose(raw_samples, samples, rtol=1e-6, atol=1e-6)


def test_spc_jit_does_not_retrace_on_param_change(algo):
    def step(params, key):
        state = algo.init(jnp.zeros((N, NU), jnp.float32), params)
        samples = algo.ask(key, state, params, K)
        new, _ = algo.tell(state, samples, quadratic(samples), params)
        _, (costs, _) = algo.optimize(params)
        return new, costs

    out1 = step(algo.params, jax.random.key(1))  # warm-up: each function traced (once)
    before = dict(algo.traces)
    assert set(before) >= {"init", "ask", "tell", "run"}
    changed = dict(_scale_params(algo.params, 0.9))
    changed["sigma"] = algo.params["sigma"] * 2.0
    out2 = step(changed, jax.random.key(1))
    step(_scale_params(algo.params, 0.5), jax.random.key(2))
    assert dict(algo.traces) == before
    assert not np.allclose(out1[0].mean, out2[0].mean)
    assert not np.allclose(out1[1], out2[1])


def test_spc_vmap_over_params(algo):
    raw = algo.algo
    batch = _batch_params(algo.params)
    mean = jnp.zeros((N, NU))

    @jax.jit
    def batched(batch):
        states = jax.vmap(raw.init, in_axes=(None, 0))(mean, batch)
        samples = jax.vmap(lambda s, p: raw.ask(jax.random.key(0), s, p, K))(states, batch)
        scores = jax.vmap(quadratic)(samples)
        new, info = jax.vmap(raw.tell)(states, samples, scores, batch)
        return states, samples, new, info

    states, samples, new, info = batched(batch)
    assert states.mean.shape == (3, N, NU) and samples.shape == (3, K, N, NU)
    assert new.mean.shape == (3, N, NU) and info.weights.shape == (3, K)
    for i in range(3):  # each member equals the unbatched computation
        p_i = jax.tree.map(lambda x, i=i: x[i], batch)
        ref, _ = algo.tell(algo.init(mean, p_i), samples[i], quadratic(samples[i]), p_i)
        np.testing.assert_allclose(new.mean[i], ref.mean, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(new.std[i], ref.std, rtol=1e-5, atol=1e-6)


def test_spc_nonfinite_scores_never_chosen(algo):
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    samples = algo.ask(jax.random.key(3), state, algo.params, K)
    scores = np.asarray(quadratic(samples)).copy()
    order = np.argsort(scores)
    bad = order[:5]  # the five best samples become invalid
    scores[bad] = [np.nan, np.inf, -np.inf, np.nan, -np.inf]
    samples = samples.at[bad[0]].set(jnp.nan)  # an invalid sample must not poison the mean
    new, info = algo.tell(state, samples, jnp.asarray(scores), algo.params)
    assert np.isfinite(scores[int(info.best_index)])
    assert int(info.best_index) == int(order[5])
    np.testing.assert_array_equal(np.asarray(info.weights)[bad], 0.0)
    np.testing.assert_allclose(np.sum(info.weights), 1.0, rtol=1e-5)
    assert np.all(np.isfinite(new.mean)) and np.all(np.isfinite(new.std))


@pytest.mark.parametrize("fill", [np.nan, np.inf, -np.inf, "mixed"])
def test_spc_all_nonfinite_keeps_state(algo, fill):
    state = algo.init(jnp.full((N, NU), 0.3), algo.params)
    samples = algo.ask(jax.random.key(4), state, algo.params, K)
    if fill == "mixed":
        scores = jnp.array([np.nan, np.inf, -np.inf, np.nan] * (K // 4), jnp.float32)
    else:
        scores = jnp.full((K,), fill, jnp.float32)
    new, info = algo.tell(state, samples, scores, algo.params)
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(info.weights, 0.0)
    assert 0 <= int(info.best_index) < K


def test_spc_optimizes_a_quadratic(algo):
    _, (costs, _) = algo.optimize()
    initial = float(quadratic(jnp.zeros((N, NU))))
    assert np.all(np.isfinite(costs))
    assert float(costs[-1]) < initial / 20, (initial, np.asarray(costs))


# -------------------------------------------------------------- algorithm specifics
def _one_step(algo, params=None, seed=5):
    params = algo.params if params is None else params
    state = algo.init(jnp.zeros((N, NU)), params)
    samples = algo.ask(jax.random.key(seed), state, params, K)
    scores = quadratic(samples)
    new, info = algo.tell(state, samples, scores, params)
    return state, samples, scores, new, info


def test_predictive_sampling_moves_to_best_sample():
    ps = compiled("predictive_sampling")
    _, samples, scores, new, info = _one_step(ps)
    best = int(np.argmin(scores))
    assert int(info.best_index) == best
    np.testing.assert_allclose(new.mean, samples[best], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(info.weights, np.eye(K)[best])
    # the nominal is always a candidate: the cost never increases
    _, (costs, _) = ps.optimize()
    assert np.all(np.diff(np.asarray(costs)) <= 0)


def _reference_direction(samples, scores, mean, temperature):
    w = np.asarray(weight_fn("softmax")(scores, {"temperature": temperature}), np.float64)
    return np.tensordot(w / w.sum(), np.asarray(samples, np.float64) - np.asarray(mean), 1)


def test_default_tx_momentum_zero_is_the_plain_update():
    default = compiled("weighted")  # softmax, learning_rate=1, momentum=0 (injected sgd)
    lam = float(default.params["weight"]["temperature"])
    plain = make_weighted(make_softmax(lam), tx=optax.scale(-1.0))  # U <- U + d, no state
    plain_tell = jax.jit(plain.tell)
    mean = jnp.full((N, NU), 0.2)
    s_def, s_pl = default.init(mean, default.params), plain.init(mean, plain.params)
    for i in range(3):
        samples = default.ask(jax.random.key(i), s_def, default.params, K)
        scores = quadratic(samples)
        expected = np.asarray(s_def.mean) + _reference_direction(samples, scores,
                                                                 s_def.mean, lam)
        s_def, _ = default.tell(s_def, samples, scores, default.params)
        s_pl, _ = plain_tell(s_pl, samples, scores, plain.params)
        np.testing.assert_array_equal(s_def.mean, s_pl.mean)
        np.testing.assert_allclose(s_def.mean, expected, rtol=1e-5, atol=1e-6)


def test_learning_rate_and_momentum_are_params():
    algo = compiled("weighted")
    lam = float(algo.params["weight"]["temperature"])
    params = dict(algo.params, tx={"learning_rate": jnp.float32(0.5),
                                   "momentum": jnp.float32(0.5)})
    state = algo.init(jnp.zeros((N, NU)), params)
    U, m = np.zeros((N, NU)), np.zeros((N, NU))
    for i in range(3):
        samples = algo.ask(jax.random.key(10 + i), state, params, K)
        scores = quadratic(samples)
        d = _reference_direction(samples, scores, state.mean, lam)
        m = d + 0.5 * m
        U = U + 0.5 * m
        state, _ = algo.tell(state, samples, scores, params)
        if i == 0:
            cache = algo.tell._cache_size()
        np.testing.assert_allclose(state.mean, U, rtol=1e-5, atol=1e-6)
    # the same compiled function with the default params performs the plain step
    state0 = algo.init(jnp.zeros((N, NU)), algo.params)
    samples = algo.ask(jax.random.key(0), state0, algo.params, K)
    new, _ = algo.tell(state0, samples, quadratic(samples), algo.params)
    np.testing.assert_allclose(
        new.mean, _reference_direction(samples, quadratic(samples), state0.mean, lam),
        rtol=1e-5, atol=1e-6)
    assert algo.tell._cache_size() == cache


def test_config_learning_rate_and_momentum_reach_the_update():
    params = rd.load("spc", "predictive_sampling", learning_rate=0.5, momentum=0.3).params
    assert float(params["tx"]["learning_rate"]) == 0.5
    np.testing.assert_allclose(float(params["tx"]["momentum"]), 0.3)
    _, samples, scores, new, _ = _one_step(compiled("predictive_sampling"), params)
    np.testing.assert_allclose(new.mean, 0.5 * samples[int(np.argmin(scores))], rtol=1e-6)


def test_user_tx_with_injected_hyperparams():
    tx = optax.inject_hyperparams(optax.adam)(learning_rate=0.1)
    algo = Jitted(make_weighted(make_best(), sigma=0.3, tx=tx,
                                tx_params={"learning_rate": 0.1}))
    assert set(algo.params["tx"]) == {"learning_rate"}
    _, (costs, _) = algo.optimize()
    assert float(costs[-1]) < float(quadratic(jnp.zeros((N, NU)))) / 5
    with pytest.raises(KeyError, match="nope"):
        bad = make_weighted(make_best(), tx=tx, tx_params={"nope": 1.0})
        bad.init(jnp.zeros((N, NU)), bad.params)
    with pytest.raises(TypeError, match="inject_hyperparams"):
        bad = make_weighted(make_best(), tx=optax.sgd(1.0), tx_params={"learning_rate": 1.0})
        bad.init(jnp.zeros((N, NU)), bad.params)


def test_mppi_temperature_limits():
    algo = compiled("mppi")
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    samples = algo.ask(jax.random.key(7), state, algo.params, K)
    scores = quadratic(samples)
    hot = dict(algo.params, weight={"temperature": jnp.float32(1e6)})
    cold = dict(algo.params, weight={"temperature": jnp.float32(1e-6)})
    new_hot, info_hot = algo.tell(state, samples, scores, hot)
    new_cold, _ = algo.tell(state, samples, scores, cold)
    np.testing.assert_allclose(new_hot.mean, samples.mean(0), atol=1e-4)
    np.testing.assert_allclose(info_hot.weights, 1.0 / K, rtol=1e-4)
    np.testing.assert_allclose(new_cold.mean, samples[int(np.argmin(scores))], atol=1e-6)


def test_cem_std_floor_and_shrinkage():
    std_min, rho = 0.1, 0.2
    params = rd.load("spc", "cem", sigma=0.5, elite_fraction=rho, std_min=std_min).params
    assert float(params["std_min"]) == pytest.approx(std_min)
    algo = compiled("cem")  # same structure, other values: no recompilation
    np.testing.assert_allclose(algo.init(jnp.zeros((N, NU)), params).std, 0.5)
    _, (_, stds) = algo.optimize(params)
    stds = np.asarray(stds)
    assert np.all(stds >= np.float32(std_min))
    assert np.all(stds[-1] < 0.5)
    np.testing.assert_allclose(stds[-1], std_min)  # collapsed to the floor at the optimum
    # one step, against the formula: elite mean, elite std around the new mean, floored
    _, samples, scores, new, info = _one_step(algo, params)
    n_el = math.ceil(rho * K)
    elite = np.asarray(samples)[np.argsort(np.asarray(scores))[:n_el]]
    np.testing.assert_allclose(new.mean, elite.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(new.std, np.maximum(elite.std(0), std_min), rtol=1e-4)
    assert int(np.sum(info.weights > 0)) == n_el


def test_cem_asks_with_its_adapted_std():
    algo = compiled("cem")
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    state = state._replace(std=jnp.zeros((N, NU)).at[0, 0].set(2.0))
    samples = np.asarray(algo.ask(jax.random.key(0), state, algo.params, K))
    np.testing.assert_array_equal(samples[:, 1:, :], 0.0)
    np.testing.assert_array_equal(samples[:, 0, 1], 0.0)
    assert np.all(samples[1:, 0, 0] != 0) and 1.0 < float(np.std(samples[1:, 0, 0])) < 3.0


def test_non_adaptive_ask_uses_sigma_param():
    algo = compiled("predictive_sampling")
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    zero = dict(algo.params, sigma=jnp.float32(0.0))
    np.testing.assert_array_equal(algo.ask(jax.random.key(0), state, zero, K), 0.0)
    big = algo.ask(jax.random.key(0), state, dict(algo.params, sigma=jnp.float32(2.0)), K)
    assert 1.4 < float(np.std(big[1:])) < 2.6


def test_weighted_pairs_any_weight():
    ps = compiled("predictive_sampling")
    wb = rd.load("spc", "weighted", weight="best")
    assert wb.name == "weighted[best]"
    a = _one_step(ps)[3]
    b = _one_step(Jitted(wb))[3]
    np.testing.assert_array_equal(a.mean, b.mean)
    we = rd.load("spc", "weighted", weight="elite", weight_config={"elite_fraction": 0.25},
                 sigma=0.3)
    assert float(we.params["weight"]["elite_fraction"]) == 0.25
    _, samples, scores, new, _ = _one_step(we)
    elite = np.asarray(samples)[np.argsort(np.asarray(scores))[:4]]
    np.testing.assert_allclose(new.mean, elite.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(new.std, 0.3)  # not adaptive unless asked
    wa = rd.load("spc", "weighted", weight="elite", adapt_std=True, std_min=0.01)
    assert float(wa.params["std_min"]) == pytest.approx(0.01)


# -------------------------------------------------------------- weights conformance
def _random_scores(seed, k=K):
    return jax.random.normal(jax.random.key(seed), (k,)) * 3.0


def test_weight_shapes_and_signs(weight):
    s = _random_scores(0)
    w = weight(s)
    assert w.shape == (K,) and w.dtype == s.dtype
    assert np.all(np.isfinite(w)) and np.all(w >= 0) and np.sum(w) > 0
    assert float(w[int(np.argmin(s))]) == float(np.max(w)) > 0
    np.testing.assert_array_equal(weight.weights(s, weight.params), w)


def test_weight_jit_no_retrace_and_vmap(weight):
    traces = []

    @jax.jit
    def f(s, p):
        traces.append(1)
        return weight.weights(s, p)

    s = _random_scores(1)
    f(s, weight.params)
    f(s, _scale_params(weight.params, 0.5))
    f(s * 2, _scale_params(weight.params, 0.25))
    assert len(traces) == 1
    batch_s = jnp.stack([s, -s, s + 1.0])
    if jax.tree.leaves(weight.params):
        out = jax.vmap(weight.weights)(batch_s, _batch_params(weight.params))
        for i, fac in enumerate((1.0, 0.5, 0.25)):
            np.testing.assert_allclose(
                out[i], weight.weights(batch_s[i], _scale_params(weight.params, fac)),
                rtol=1e-6)
    else:
        out = jax.vmap(weight.weights, in_axes=(0, None))(batch_s, weight.params)
    assert out.shape == (3, K)


def test_weight_nonfinite_scores(weight):
    s = np.asarray(_random_scores(2)).copy()
    bad = np.argsort(s)[:3]
    s[bad] = [np.nan, -np.inf, np.inf]
    w = np.asarray(jax.jit(weight.weights)(jnp.asarray(s), weight.params))
    np.testing.assert_array_equal(w[bad], 0.0)
    assert np.all(np.isfinite(w)) and np.sum(w) > 0
    for fill in (np.nan, np.inf, -np.inf):
        np.testing.assert_array_equal(weight(jnp.full((K,), fill)), 0.0)


SIZES = st.sampled_from((1, 2, 5, 12))  # few shapes: each one compiles once
# XLA on CPU flushes subnormals to zero (so -1e-42 ties with 0 there, not in numpy)
ANY_FLOAT = st.floats(width=32, allow_nan=True, allow_infinity=True, allow_subnormal=False)


@settings(max_examples=60, deadline=None)
@given(scores=hnp.arrays(np.float32, SIZES, elements=ANY_FLOAT),
       name=st.sampled_from(WEIGHT_NAMES))
def test_weight_laws_on_arbitrary_scores(scores, name):
    params = rd.load("weights", name).params
    w = np.asarray(weight_fn(name)(jnp.asarray(scores), params))
    finite = np.isfinite(scores)
    assert w.shape == scores.shape
    assert np.all(np.isfinite(w)) and np.all(w >= 0)
    assert np.all(w[~finite] == 0)
    if finite.any():
        idx = int(np.argmin(np.where(finite, scores, np.inf)))
        assert w[idx] > 0 and w[idx] == w.max()
    else:
        assert np.all(w == 0)


@settings(max_examples=60, deadline=None)
@given(scores=hnp.arrays(np.float32, SIZES, elements=ANY_FLOAT))
def test_best_is_one_hot_at_first_argmin(scores):
    w = np.asarray(weight_fn("best")(jnp.asarray(scores), {}))
    finite = np.isfinite(scores)
    expected = np.zeros_like(scores)
    if finite.any():
        expected[int(np.argmin(np.where(finite, scores, np.inf)))] = 1.0
    np.testing.assert_array_equal(w, expected)


@settings(max_examples=60, deadline=None)
@given(scores=hnp.arrays(np.float32, SIZES, elements=st.floats(-100, 100, width=32)),
       shift=st.floats(-100, 100, width=32),
       temperature=st.floats(0.5, 10.0))
def test_softmax_shift_invariance(scores, shift, temperature):
    g, p = weight_fn("softmax"), {"temperature": jnp.float32(temperature)}
    w = np.asarray(g(jnp.asarray(scores), p))
    w_shift = np.asarray(g(jnp.asarray(scores) + np.float32(shift), p))
    np.testing.assert_allclose(w, w_shift, rtol=2e-3, atol=1e-6)
    assert np.max(w) == 1.0


@settings(max_examples=60, deadline=None)
@given(k=st.sampled_from((1, 3, 7, 10, 33, 64)), permille=st.integers(1, 1000),
       n_bad=st.integers(0, 3),
       seed=st.integers(0, 2**16))
def test_elite_count(k, permille, n_bad, seed):
    rho = permille / 1000
    expected = max(1, math.ceil(Fraction(permille, 1000) * k))
    rng = np.random.default_rng(seed)
    scores = rng.normal(size=k).astype(np.float32)
    n_bad = min(n_bad, k)
    scores[:n_bad] = np.nan
    w = np.asarray(weight_fn("elite")(jnp.asarray(scores), {"elite_fraction": rho}))
    assert set(np.unique(w)) <= {0.0, 1.0}
    assert int(w.sum()) == min(expected, k - n_bad)
    if k > n_bad:  # the elites are the lowest finite scores
        order = np.argsort(np.where(np.isfinite(scores), scores, np.inf), kind="stable")
        assert np.all(w[order[:int(w.sum())]] == 1.0)


@pytest.mark.parametrize(("rho", "k", "n"), [
    (0.1, 70, 7), (0.1, 10, 1), (0.25, 64, 16), (1.0, 5, 5), (0.01, 5, 1), (0.3, 10, 3),
    (0.101, 70, 8), (0.5, 3, 2),
])
def test_num_elites_is_ceil_rho_k(rho, k, n):
    assert int(num_elites(k, jnp.float32(rho))) == n
    assert int(make_elite(rho).weights(jnp.arange(k, dtype=jnp.float32)[::-1],
                                       {"elite_fraction": rho}).sum()) == n


def test_elite_fraction_is_traced():
    traces = []

    @jax.jit
    def f(s, p):
        traces.append(1)
        return make_elite().weights(s, p)

    s = jnp.arange(20.0)
    counts = [int(f(s, {"elite_fraction": jnp.float32(r)}).sum()) for r in (0.05, 0.5, 1.0)]
    assert counts == [1, 10, 20] and len(traces) == 1


def test_generic_update_sanitizes_a_third_party_weight():
    def wild(scores, params):
        del params  # NaN, negative and huge weights: only the huge ones count
        return jnp.where(jnp.arange(scores.shape[0]) < 2, jnp.array([jnp.nan, -1.0])[
            jnp.minimum(jnp.arange(scores.shape[0]), 1)], 3e38)

    algo = make_weighted(rd.UpdateWeight("wild", wild), sigma=0.5)
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    samples = algo.ask(jax.random.key(0), state, algo.params, K)
    new, info = algo.tell(state, samples, quadratic(samples), algo.params)
    np.testing.assert_allclose(info.weights, np.r_[0.0, 0.0, np.full(K - 2, 1 / (K - 2))],
                               rtol=1e-6)
    np.testing.assert_allclose(new.mean, samples[2:].mean(0), rtol=1e-5, atol=1e-6)


def test_cem_replan_reset_warm_start():
    """Between replans the variance moves ``replan_reset`` of the way back to σ²."""
    algo = compiled("cem")
    assert algo.algo.warm_start is not None
    traces = collections.Counter()

    def counted(state, params):
        traces["warm"] += 1
        return algo.algo.warm_start(state, params)

    warm = jax.jit(counted)
    base = algo.init(jnp.zeros((N, NU)), algo.params)
    state = base._replace(std=jnp.full((N, NU), 0.06, jnp.float32).at[0, 0].set(1.0))
    sigma, std_min = float(algo.params["sigma"]), float(algo.params["std_min"])
    for rho in (0.0, 0.3, 1.0):
        params = dict(algo.params, replan_reset=jnp.float32(rho), std_min=jnp.float32(0.0))
        out = warm(state, params)
        want = np.sqrt((1 - rho) * np.square(np.asarray(state.std)) + rho * sigma**2)
        np.testing.assert_allclose(out.std, want, rtol=1e-6)
        np.testing.assert_array_equal(out.mean, state.mean)
    # the floor still applies; no retrace for new values (one trace in all)
    floored = warm(state._replace(std=jnp.zeros((N, NU))),
                   dict(algo.params, replan_reset=jnp.float32(0.0),
                        std_min=jnp.float32(std_min)))
    np.testing.assert_allclose(floored.std, std_min)
    assert traces["warm"] == 1
    # the default restarts from σ; non-adaptive algorithms have no warm start
    np.testing.assert_allclose(warm(state, algo.params).std, sigma)
    assert rd.load("spc", "predictive_sampling").warm_start is None


def test_cem_without_replan_reset_collapses_in_closed_loop():
    """On a flat objective (no signal, as before contact in Push-T) the carried-over elite
    std shrinks geometrically to the floor; ``replan_reset = 1`` keeps exploring at σ."""
    algo = compiled("cem")
    flat = lambda U: jnp.zeros(U.shape[0])  # noqa: E731

    @jax.jit
    def replans(params, key):
        state = algo.algo.init(jnp.zeros((N, NU)), params)

        def body(state, k):
            samples = algo.algo.ask(k, state, params, 64)
            spread = jnp.std(samples[1:] - state.mean, axis=0)  # the std asked with
            scores = flat(samples) + jax.random.uniform(k, (64,))  # noise only
            state, _ = algo.algo.tell(state, samples, scores, params)
            return algo.algo.warm_start(state, params), spread

        return jax.lax.scan(body, state, jax.random.split(key, 40))[1]

    carried = np.asarray(replans(dict(algo.params, replan_reset=jnp.float32(0.0)),
                                 jax.random.key(0)))
    reset = np.asarray(replans(algo.params, jax.random.key(0)))
    std_min = float(algo.params["std_min"])
    assert carried[0].mean() > 0.5 * float(algo.params["sigma"])
    assert carried[-1].max() < 2 * std_min
    assert reset[-1].mean() > 0.5 * float(algo.params["sigma"])


def test_planner_shift_applies_the_warm_start():
    from riskdr_core.spc.planner import Planner, PlannerParams, PlannerSpec

    algo = rd.load("spc", "cem")
    state = algo.init(jnp.zeros((N, NU)), algo.params)._replace(std=jnp.full((N, NU), 0.05))

    class _P:  # the few Planner fields that shift reads
        spec = PlannerSpec(num_samples=K, horizon=0.3, num_knots=N, dt=0.01)
        spc = algo

    params = PlannerParams(risk=(), risk_index=jnp.int32(0), spc=algo.params, task={})
    shifted = Planner.shift(_P(), state, 0.02, params)
    np.testing.assert_allclose(shifted.std, float(algo.params["sigma"]))
    with pytest.warns(RuntimeWarning, match="skips the algorithm's warm_start"):
        kept = Planner.shift(_P(), state, 0.02)  # no params: the mean shift only
    np.testing.assert_array_equal(kept.std, state.std)
