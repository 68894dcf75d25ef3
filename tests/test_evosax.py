"""Tests of the evosax strategies (riskdr_evosax): CMA-ES on a quadratic, traced params,
closed-loop Push-T episodes, and the listing / error without evosax installed.

The SPC conformance suite of ``tests/test_spc.py`` runs over every registered SPC plugin,
these strategies included.
"""

from __future__ import annotations

import collections
import importlib.util
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import riskdr_core as rd

HAVE_EVOSAX = importlib.util.find_spec("evosax") is not None
needs_evosax = pytest.mark.skipif(not HAVE_EVOSAX, reason='evosax is not installed '
                                  '(pip install "riskdr[evosax]")')
STRATEGIES = ("cma_es", "sep_cma_es", "open_es", "snes")
N, NU, K = 4, 2, 16
# an ill-conditioned, rotated quadratic: J(U) = (U - U*)ᵀ A (U - U*) over the flat knots
_rng = np.random.default_rng(0)
_Q, _ = np.linalg.qr(_rng.normal(size=(N * NU, N * NU)))
A = jnp.asarray(_Q @ np.diag(np.geomspace(1.0, 30.0, N * NU)) @ _Q.T, jnp.float32)
TARGET = jnp.asarray(_rng.uniform(-0.8, 0.8, size=(N, NU)), jnp.float32)


def quadratic(U):
    """``(..., n, nu) -> (...)``."""
    d = (U - TARGET).reshape(*U.shape[:-2], N * NU)
    return jnp.einsum("...i,ij,...j->...", d, A, d)


@pytest.fixture(scope="module")
def cma():
    """CMA-ES with a jitted 60-generation run that counts its traces."""
    algo = rd.load("spc", "cma_es")
    traces = collections.Counter()

    @jax.jit
    def run(params, key):
        traces["run"] += 1
        state = algo.init(jnp.zeros((N, NU)), params)

        def body(state, k):
            samples = algo.ask(k, state, params, K)
            state, _ = algo.tell(state, samples, quadratic(samples), params)
            return state, (quadratic(state.mean), state.extra.std)

        return jax.lax.scan(body, state, jax.random.split(key, 60))

    run.ask = jax.jit(algo.ask, static_argnums=3)
    run.tell = jax.jit(algo.tell)
    return algo, run, traces


@needs_evosax
def test_strategies_are_listed_with_the_evosax_version():
    from importlib.metadata import version

    infos = {i.name: i for i in rd.inspect_plugins("spc")}
    for name in STRATEGIES:
        assert infos[name].status == "ok", infos[name].error
        assert f"evosax {version('evosax')}" in infos[name].summary


@needs_evosax
def test_cma_es_converges_on_an_ill_conditioned_quadratic(cma):
    algo, run, _ = cma
    state, (costs, steps) = run(algo.params, jax.random.key(0))
    initial = float(quadratic(jnp.zeros((N, NU))))
    costs = np.asarray(costs)
    assert np.all(np.isfinite(costs))
    assert costs[-1] < initial * 1e-3, (initial, costs[::10])
    # the covariance adapted: no longer the identity, and the step size moved off σ₀
    C = np.asarray(state.extra.C)
    assert not np.allclose(C, np.eye(N * NU), atol=0.05)
    assert not np.allclose(np.asarray(steps), float(algo.params["sigma"]))


@needs_evosax
def test_cma_es_params_are_traced(cma):
    algo, run, traces = cma
    base = run(algo.params, jax.random.key(1))
    before = traces["run"]
    outs = []
    for change in ({"sigma": 0.2}, {"std_min": 0.3}, {"c_mean": 0.5}, {"std_max": 0.25}):
        params = dict(algo.params, **{k: jnp.float32(v) for k, v in change.items()})
        outs.append(run(params, jax.random.key(1)))
    assert traces["run"] == before  # no retrace for any param change
    for out in outs:
        assert not np.allclose(out[1][0], base[1][0])
    # std_min and std_max clip the adapted step size
    assert float(np.min(outs[1][1][1])) >= 0.3 - 1e-6
    assert float(np.max(outs[3][1][1])) <= 0.25 + 1e-6


@needs_evosax
def test_state_persists_and_the_mean_is_the_spc_mean(cma):
    """The planner's warm start edits ``SPCState.mean`` only; the strategy follows it."""
    algo, run, _ = cma
    ask, tell = run.ask, run.tell
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    samples = ask(jax.random.key(2), state, algo.params, K)
    state, _ = tell(state, samples, quadratic(samples), algo.params)
    assert int(state.extra.generation_counter) == 1
    shifted = state._replace(mean=state.mean + 1.0)
    samples = ask(jax.random.key(3), shifted, algo.params, K)
    np.testing.assert_array_equal(samples[0], shifted.mean)
    spread = np.asarray(samples[1:]) - np.asarray(shifted.mean)
    assert abs(float(spread.mean())) < 0.5  # sampled around the shifted mean
    new, _ = tell(shifted, samples, quadratic(samples), algo.params)
    assert int(new.extra.generation_counter) == 2


@needs_evosax
def test_open_es_odd_population_is_a_config_error():
    algo = rd.load("spc", "open_es")
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    with pytest.raises(rd.ConfigError, match="even number of samples"):
        algo.ask(jax.random.key(0), state, algo.params, 7)


def _hide_evosax(monkeypatch):
    monkeypatch.setitem(sys.modules, "evosax", None)  # as if not installed
    monkeypatch.setitem(sys.modules, "evosax.algorithms", None)
    monkeypatch.delitem(sys.modules, "riskdr_evosax.strategies", raising=False)
    import riskdr_evosax

    monkeypatch.delattr(riskdr_evosax, "strategies", raising=False)


def test_without_evosax_the_strategies_say_how_to_install(monkeypatch, cli_main, tmp_path):
    _hide_evosax(monkeypatch)
    with pytest.raises(rd.PluginLoadError, match=r"not installed.*riskdr\[evosax\]"):
        rd.load("spc", "cma_es")
    code, _, err = cli_main(["run", "--algorithm", "cma_es", "--seconds", "0.02",
                             "--no-video", "--out", str(tmp_path / "run")])
    assert code == 2 and "riskdr[evosax]" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    infos = {i.name: i for i in rd.inspect_plugins("spc")}
    for name in STRATEGIES:
        assert infos[name].status == "broken" and "not installed" in infos[name].error
    assert infos["cem"].status == "ok"
    code, out, _ = cli_main(["list-plugins", "--check", "--group", "spc"])
    assert code == 0 and out.count('"riskdr[evosax]"') == len(STRATEGIES)  # not markup


@needs_evosax
@pytest.mark.parametrize("backend", [
    "mujoco", pytest.param("mjx", marks=pytest.mark.slow)])
def test_pusht_episode_with_cma_es(backend, cli_main, tmp_path):
    out = tmp_path / backend
    code, _, err = cli_main(["run", "--algorithm", "cma_es", "--backend", backend,
                             "--samples", "8", "--domains", "2", "--seconds", "0.1",
                             "--no-video", "--out", str(out)])
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["replans"] == 5 and metrics["nonfinite_rollouts"] == 0
    assert np.isfinite(metrics["time_avg_cost"])
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["algorithm"]["name"] == "cma_es"


@needs_evosax
@pytest.mark.parametrize("name", ["cma_es", "sep_cma_es", "snes"])
def test_replan_reset_warm_start(name):
    """Between replans the search distribution moves ``replan_reset`` of the way back to
    σ² I (CMA: covariance std² C and decayed evolution paths; SNES: the per-dim variance)."""
    algo = rd.load("spc", name)
    assert algo.warm_start is not None
    ask, tell, warm = jax.jit(algo.ask, static_argnums=3), jax.jit(algo.tell), \
        jax.jit(algo.warm_start)
    state = algo.init(jnp.zeros((N, NU)), algo.params)
    for i in range(15):  # adapt on the quadratic: std/C move off their initial values
        samples = ask(jax.random.key(i), state, algo.params, K)
        state, _ = tell(state, samples, quadratic(samples), algo.params)
    sigma = float(algo.params["sigma"])
    cov = np.square(np.asarray(state.std)).reshape(-1)  # diagonal of the sampling covariance
    assert not np.allclose(cov, sigma**2, rtol=0.05)
    for rho in (0.0, 0.4, 1.0):
        params = dict(algo.params, replan_reset=jnp.float32(rho))
        out = warm(state, params)
        np.testing.assert_array_equal(out.mean, state.mean)
        want = (1 - rho) * cov + rho * sigma**2
        np.testing.assert_allclose(np.square(np.asarray(out.std)).reshape(-1), want,
                                   rtol=1e-4)
        if name != "snes":
            np.testing.assert_allclose(out.extra.p_c, (1 - rho) * state.extra.p_c, rtol=1e-5)
            np.testing.assert_allclose(out.extra.p_std, (1 - rho) * state.extra.p_std,
                                       rtol=1e-5)
            assert int(out.extra.generation_counter) == (0 if rho == 1.0 else 15)
    assert warm._cache_size() == 1  # replan_reset is traced
    restart = warm(state, algo.params)  # the default restarts from σ I
    np.testing.assert_allclose(np.asarray(restart.std), sigma, rtol=1e-5)
    if name == "cma_es":
        np.testing.assert_allclose(restart.extra.C, np.eye(N * NU), atol=1e-6)
    assert rd.load("spc", "open_es").warm_start is None


def test_the_strategies_entry_points_name_the_evosax_extra():
    """So that without evosax they are listed "not installed (optional)", not broken."""
    from importlib import metadata

    eps = {ep.name: ep for ep in metadata.entry_points(group="riskdr.spc")
           if ep.value.startswith("riskdr_evosax.")}
    assert set(eps) == set(STRATEGIES)
    for ep in eps.values():
        assert ep.extras == ["evosax"], ep
