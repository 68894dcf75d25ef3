"""Pivot re-expressed as a model file and a cost (examples/mjcf_pivot) equals the Python
``pivot`` task: the same costs and errors of any state, and the same rollout costs of fixed
tapes in the same randomized domains."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mjcf_examples import sampler_rules, task_config

import riskdr_core as rd
from riskdr_core.tools import testing


@pytest.fixture(scope="module")
def tasks():
    return rd.load("tasks", "pivot"), rd.load("tasks", "mjcf", **task_config("mjcf_pivot"))


def _states(n: int, seed: int = 0):
    """States around the task's range: box anywhere from flat to tipped past the goal."""
    rng = np.random.default_rng(seed)
    qpos = np.stack([rng.uniform(-0.1, 0.05, n), rng.uniform(0.0, 0.04, n),
                     rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.2, 0.05, n),
                     rng.uniform(0.0, 0.1, n)], axis=-1)
    qvel = rng.normal(0.0, 0.3, (n, 5))
    ctrl = rng.uniform(-0.5, 0.5, (n, 2))
    return (jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32),
            jnp.asarray(ctrl, jnp.float32))


def test_the_same_model_and_errors(tasks):
    py, mj = tasks
    a, b = py.make_model(0.01), mj.make_model(0.01)
    assert (a.nq, a.nv, a.nu, a.npair) == (b.nq, b.nv, b.nu, b.npair)
    np.testing.assert_array_equal(a.body_mass, b.body_mass)
    np.testing.assert_array_equal(a.pair_friction, b.pair_friction)
    assert [s.name for s in py.error_specs] == [s.name for s in mj.error_specs]
    assert {s.name: s.goal for s in py.error_specs} == {s.name: s.goal for s in mj.error_specs}


def test_costs_and_errors_of_states_equal_the_python_tasks(tasks):
    py, mj = tasks
    qpos, qvel, ctrl = _states(512)
    for fn in ("running_cost",):
        want = jax.vmap(getattr(py, fn), (0, 0, 0, None))(qpos, qvel, ctrl, py.params)
        got = jax.vmap(getattr(mj, fn), (0, 0, 0, None))(qpos, qvel, ctrl, mj.params)
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-7)
    want = jax.vmap(py.terminal_cost, (0, 0, None))(qpos, qvel, py.params)
    got = jax.vmap(mj.terminal_cost, (0, 0, None))(qpos, qvel, mj.params)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-7)
    ew, eg = jax.vmap(py.errors)(qpos, qvel), jax.vmap(mj.errors)(qpos, qvel)
    for name in ew:
        np.testing.assert_allclose(eg[name], ew[name], rtol=1e-5, atol=1e-6, err_msg=name)
    np.testing.assert_array_equal(jax.vmap(mj.goal_reached)(eg), jax.vmap(py.goal_reached)(ew))


def test_rollout_costs_of_a_fixed_tape_equal_the_python_tasks(tasks):
    """K = 8 fixed random tapes of 50 steps, in the pivot sampler's 3 domains, from a start in
    contact and from the Python task's start, on the native MuJoCo backend."""
    py, mj = tasks
    model_py, model_mj = py.make_model(0.01), mj.make_model(0.01)
    pivot = rd.load("samplers", "pivot")
    mine = rd.load("samplers", "uniform", rules=sampler_rules("mjcf_pivot"))
    key = jax.random.PRNGKey(3)
    theta_py, theta_mj = pivot.sample(key, model_py, 3), mine.sample(key, model_mj, 3)
    assert sorted(theta_py) == sorted(theta_mj)
    for f in theta_py:  # the example's rules are the pivot sampler's
        np.testing.assert_array_equal(np.asarray(theta_py[f]), np.asarray(theta_mj[f]))
    u = testing.random_controls(model_py, jax.random.PRNGKey(4), 8, 50)
    starts = [(jnp.array([-0.045, 0.0, 0.0, -0.0948, 0.05]), jnp.zeros(5)),
              py.initial_state(jax.random.PRNGKey(5))]
    backend = rd.load("backends", "mujoco")
    ro_py = backend.make_rollout(py, model_py, tuple(sorted(theta_py)))
    ro_mj = backend.make_rollout(mj, model_mj, tuple(sorted(theta_mj)))
    for qpos, qvel in starts:
        run_py = ro_py.run(ro_py.prepare(theta_py), qpos, qvel, u, py.params)
        run_mj = ro_mj.run(ro_mj.prepare(theta_mj), qpos, qvel, u, mj.params)
        for want, got in zip(run_py, run_mj, strict=True):
            assert np.all(np.isfinite(np.asarray(want)))
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=2e-5, atol=1e-7)
        total = np.asarray(run_py[0]).sum(-1) + np.asarray(run_py[1])
        assert np.ptp(total) > 0.01 * np.abs(total).max()  # the tapes and domains differ
    ro_py.release()
    ro_mj.release()
