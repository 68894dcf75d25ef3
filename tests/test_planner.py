"""The planner step and closed-loop episode on real MJX Push-T physics (small sizes)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import riskdr_core
from riskdr_core.episode.core import seed_keys
from riskdr_core.experiment import build
from riskdr_core.experiment.config import validate_run
from riskdr_core.spc.planner import aggregate, iteration_keys, replan_keys

K, R = 8, 3
SMALL = {
    "backend": {"name": "mjx"},
    "planner": {"samples": K, "horizon": 0.1, "knots": 3},
    "episode": {"domains": R, "seconds": 0.06},
}


@pytest.fixture(scope="module")
def episode():
    cfg = validate_run(SMALL)
    risks = (riskdr_core.load("risk", "mean"), riskdr_core.load("risk", "max"),
             riskdr_core.load("risk", "min"))
    return build.build_episode(cfg, risks=risks)


@pytest.fixture(scope="module")
def jitted_step(episode):
    traces = []

    def step(state, params, models, qpos, qvel, key):
        traces.append(1)
        planner = episode.planner
        keys = iteration_keys(key, planner.spec.iterations)
        return planner.step(state, params, planner.evaluator(models, qpos, qvel, params), keys)

    fn = jax.jit(step)
    fn.traces = traces
    return fn


@pytest.fixture(scope="module")
def setup(episode):
    return episode.setup(jax.random.PRNGKey(1))


def _step(episode, jitted_step, setup, params, key=0):
    models = episode.planner.rollout.prepare(setup.theta_domains)
    state = episode.planner.init(params)
    return jitted_step(state, params, models, setup.qpos0, setup.qvel0, jax.random.PRNGKey(key))


def test_step_shapes_and_choice(episode, jitted_step, setup):
    params = episode.planner.default_params(risk_index=0)
    state, info = _step(episode, jitted_step, setup, params)
    n, nu = episode.planner.spec.num_knots, episode.planner.nu
    assert state.mean.shape == (n, nu)
    assert info.costs.shape == (K, R) and info.scores.shape == (K,)
    assert info.weights.shape == (K,)
    assert np.isfinite(np.asarray(info.costs)).all()
    # predictive sampling with the mean operator: the best score is the lowest mean cost
    np.testing.assert_allclose(info.scores, np.asarray(info.costs).mean(1), rtol=1e-5)
    assert int(info.best_index) == int(np.argmin(info.scores))
    assert int(info.nonfinite) == 0 and not bool(info.all_nonfinite)


def test_risk_bank_switch_shares_one_compile(episode, jitted_step, setup):
    before = len(jitted_step.traces)
    scores = []
    for index, reduce in enumerate((np.mean, np.max, np.min)):
        params = episode.planner.default_params(risk_index=index)
        _, info = _step(episode, jitted_step, setup, params)
        np.testing.assert_allclose(info.scores, reduce(np.asarray(info.costs), axis=1),
                                   rtol=1e-5)
        scores.append(np.asarray(info.scores))
    assert len(jitted_step.traces) - before <= 1  # one trace at most for all three operators
    assert not np.allclose(scores[1], scores[2])


def test_float_params_do_not_recompile(episode, jitted_step, setup):
    params = episode.planner.default_params()
    _step(episode, jitted_step, setup, params)
    before = len(jitted_step.traces)
    spc = dict(params.spc, sigma=jnp.asarray(0.05, jnp.float32))
    _step(episode, jitted_step, setup, params._replace(spc=spc))
    assert len(jitted_step.traces) == before


def test_sigma_zero_keeps_nominal(episode, jitted_step, setup):
    params = episode.planner.default_params()
    spc = dict(params.spc, sigma=jnp.asarray(0.0, jnp.float32))
    state, _ = _step(episode, jitted_step, setup, params._replace(spc=spc))
    np.testing.assert_allclose(state.mean, 0.0, atol=1e-6)


def test_per_step_mode_differs_from_total_for_max():
    running = jnp.array([[[0.0, 5.0], [5.0, 0.0]]])  # one tape, two domains, two steps
    terminal = jnp.zeros((1, 2))
    mx = (riskdr_core.load("risk", "max"),)
    total = aggregate(mx, jnp.int32(0), ({},), running, terminal, "total")
    per_step = aggregate(mx, jnp.int32(0), ({},), running, terminal, "per_step")
    assert float(total[0]) == 5.0 and float(per_step[0]) == 10.0
    mean = (riskdr_core.load("risk", "mean"),)
    np.testing.assert_allclose(aggregate(mean, 0, ({},), running, terminal, "total"),
                               aggregate(mean, 0, ({},), running, terminal, "per_step"))


def test_nonfinite_rollouts_rank_last_and_are_never_chosen(episode):
    planner = episode.planner
    params = planner.default_params()
    state = planner.init(params)
    samples, _ = planner.propose(state, params, jax.random.PRNGKey(0))
    running = jnp.ones((K, R, 2))
    running = running.at[3].set(jnp.nan).at[5, 1, 0].set(jnp.inf).at[6].set(-1.0)
    running = running.at[6, 0, 0].set(jnp.nan)  # lowest cost but one domain exploded
    _, info = planner.update(state, params, samples, running, jnp.zeros((K, R)))
    assert int(info.nonfinite) == 3
    assert int(info.best_index) not in (3, 5, 6)
    assert not bool(info.all_nonfinite)


def test_unstable_domains_keep_the_nominal(episode, jitted_step, setup):
    """A deliberately unstable model (absurd gain, no damping): every rollout explodes."""
    planner = episode.planner
    theta = dict(setup.theta_domains)
    theta["actuator_gainprm"] = theta["actuator_gainprm"].at[:, :, 0].set(1e30)
    theta["actuator_biasprm"] = theta["actuator_biasprm"].at[:, :, 2].set(0.0)
    params = planner.default_params()
    state0 = planner.init(params)
    state0 = state0._replace(mean=jnp.full_like(state0.mean, 0.9))
    state, info = jitted_step(state0, params, planner.rollout.prepare(theta), setup.qpos0,
                              setup.qvel0, jax.random.PRNGKey(0))
    assert bool(info.all_nonfinite) and int(info.nonfinite) == K
    np.testing.assert_allclose(state.mean, state0.mean)


def test_seed_tree(episode):
    a = episode.setup(jax.random.PRNGKey(1))
    b = episode.setup(jax.random.PRNGKey(1))
    c = episode.setup(jax.random.PRNGKey(2))
    for k in a.theta_true:
        np.testing.assert_array_equal(a.theta_true[k], b.theta_true[k])
        # the true model is drawn independently of the planner's domains: never one of them
        for r in range(R):
            assert not np.array_equal(a.theta_true[k], a.theta_domains[k][r])
    assert not np.array_equal(a.qpos0, c.qpos0)


@pytest.mark.slow
def test_scanned_episode_matches_replan_loop(episode):
    params = episode.planner.default_params(risk_index=2)
    keys = seed_keys([1, 2])
    result = episode.compiled_run()(keys, params)
    n = episode.spec.num_replans
    assert result.records.cost.shape == (2, n)
    # the same seeds replan by replan with the jitted period
    setup = episode.setup(keys[1])
    carry = episode.init_carry(setup, params)
    chunk = jax.jit(episode.chunk)
    costs = []
    for _ in range(n):
        carry, rec = chunk(carry, params, setup)
        costs.append(float(rec.cost))
    np.testing.assert_allclose(costs, np.asarray(result.records.cost[1]), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(episode.final_qpos(carry), result.final_qpos[1], atol=1e-5)
    # determinism: same config and seeds, bit-identical results
    again = episode.compiled_run()(keys, params)
    np.testing.assert_array_equal(np.asarray(again.records.cost), np.asarray(result.records.cost))


def test_nominal_planning_r0():
    cfg = validate_run({**SMALL, "episode": {"domains": 0, "seconds": 0.04}})
    ep = build.build_episode(cfg)
    setup = ep.setup(jax.random.PRNGKey(3))
    assert all(v.shape[0] == 1 for v in setup.theta_domains.values())
    model = ep.planner_model
    for k, v in setup.theta_domains.items():
        np.testing.assert_array_equal(v[0], np.asarray(getattr(model, k)))


def test_one_replan_loop_jitted_host_and_traced_paths_agree(episode, setup):
    """The jitted path (the backend's rollout traced inside jit), the host path (jitted
    stages around a host call) and the viewer's traced path (a recording rollout stage) run
    the one loop, Planner.step, with one key schedule: same samples, same tape."""
    from dataclasses import replace

    from riskdr_core.episode.core import Carry
    from riskdr_core.episode.host import host_plan_step
    from riskdr_core.tools.traces import Tracer

    planner = replace(episode.planner, spec=replace(episode.planner.spec, iterations=2))
    params = planner.default_params(risk_index=1)
    state0 = planner.init(params)
    models = planner.rollout.prepare(setup.theta_domains)
    carry_key = jax.random.PRNGKey(7)
    next_key, keys = replan_keys(carry_key, planner.spec.iterations)
    k_carry, k_step = jax.random.split(carry_key)  # the schedule, as 0.2 wrote it by hand
    np.testing.assert_array_equal(next_key, k_carry)
    np.testing.assert_array_equal(keys, jax.random.split(k_step, planner.spec.iterations))

    def jitted(state, params, models, qpos, qvel, keys):
        return planner.step(state, params, planner.evaluator(models, qpos, qvel, params), keys)

    s_jit, i_jit = jax.jit(jitted)(state0, params, models, setup.qpos0, setup.qvel0, keys)

    run = jax.jit(planner.rollout.run)  # the same physics, called from the host
    host_rollout = riskdr_core.Rollout(model=planner.rollout.model,
                                       prepare=planner.rollout.prepare,
                                       run=lambda *a: run(*a), jittable=False)
    host_planner = replace(planner, rollout=host_rollout)
    s_host, i_host = host_plan_step(host_planner, state0, params, models,
                                    np.asarray(setup.qpos0), np.asarray(setup.qvel0), keys)

    traced_episode = replace(episode, planner=planner)
    data = traced_episode.init_carry(setup, params).data
    traces = Tracer(traced_episode)(Carry(data, state0, carry_key), params, setup)

    np.testing.assert_allclose(s_host.mean, s_jit.mean, rtol=1e-6, atol=1e-7)
    assert int(i_host.best_index) == int(i_jit.best_index) == traces.chosen
    np.testing.assert_allclose(i_host.costs, i_jit.costs, rtol=1e-5)
    np.testing.assert_allclose(traces.costs, np.asarray(i_jit.costs), rtol=1e-5)
    assert int(i_host.nonfinite) == int(i_jit.nonfinite)


@pytest.mark.slow
def test_step_keeps_the_0_2_signature_with_a_warning(episode, setup):
    planner = episode.planner
    params = planner.default_params()
    models = planner.rollout.prepare(setup.theta_domains)
    state0 = planner.init(params)
    key = jax.random.PRNGKey(3)
    with pytest.warns(DeprecationWarning, match="Planner.step"):
        old = planner.step(state0, params, models, setup.qpos0, setup.qvel0, key)
    keys = jax.random.split(key, planner.spec.iterations)  # 0.2's schedule, literally
    new = planner.step(state0, params, planner.evaluator(models, setup.qpos0, setup.qvel0,
                                                         params), keys)
    np.testing.assert_array_equal(old[0].mean, new[0].mean)
