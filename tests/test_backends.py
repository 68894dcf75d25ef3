"""Backends agree on the rollout contract (riskdr_core.spc.rollout), and the host episode runs.

The MJX backend (float32, JAX) and the native MuJoCo backend (float64, C) roll out the same
tapes in the same domains; their costs agree to float32 / contact-solver tolerance.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from riskdr_core import registry
from riskdr_core.episode.core import seed_keys

K, H, R = 8, 20, 3


@pytest.fixture(scope="module")
def converged():
    """``pusht`` with 4 solver iterations: a converged solve, on which the backends agree.

    At the paper's single iteration the solve stops unconverged and MJX's Euler step
    (which re-solves for qacc) departs from MuJoCo C's: see test_one_solver_iteration_*,
    test_skip_zero_damping_* and docs/pusht.md.
    """
    from riskdr_core.episode.core import theta_fields

    task = registry.load("tasks", "pusht", solver_iterations=4)
    sampler = registry.load("samplers", "pusht")
    model = task.make_model(0.01)
    return task, sampler, model, theta_fields(sampler, model)


@pytest.fixture(scope="module")
def rollouts(converged):
    from riskdr_backends.mjx_backend import make_mjx_rollout
    from riskdr_backends.mujoco_backend import make_mujoco_rollout

    task, _, model, fields = converged
    return make_mjx_rollout(task, model, fields), make_mujoco_rollout(task, model, fields)


def _inputs():
    # the paper's Push-T (pusht): pusher 5 mm below the T's stem (stem bottom at -0.04 in
    # the block frame, radius 0.01), the block turned by 0.2 rad, pushing +y
    qpos = jnp.array([0.02, 0.01, 0.2, 0.031, -0.044])
    qvel = jnp.zeros(5)
    u = jax.random.uniform(jax.random.PRNGKey(0), (K, H, 2), minval=-1.0, maxval=1.0)
    u = u.at[:, :, 1].set(jnp.abs(u[:, :, 1]))
    return qpos, qvel, u


def _compare(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    scale = np.maximum(np.abs(a), 1e-3)
    return float(np.max(np.abs(a - b) / scale))


def _check_agreement(ra, ta, rb, tb):
    """MJX (float32) vs MuJoCo C (float64) through contacts.

    Observed on the paper's Push-T with a converged solve (4 Newton iterations, 10 ms):
    ~5e-5 per step and in totals, and the same ranking of tapes by total in every domain,
    which is what the planner uses.
    """
    assert _compare(ra, rb) < 1e-3
    assert _compare(ta, tb) < 1e-3
    Ja = np.asarray(ra).sum(-1) + np.asarray(ta)
    Jb = np.asarray(rb).sum(-1) + np.asarray(tb)
    assert _compare(Ja, Jb) < 1e-3
    for r in range(Ja.shape[1]):
        assert np.argmin(Ja[:, r]) == np.argmin(Jb[:, r])


def test_mujoco_matches_mjx_on_randomized_domains(converged, rollouts):
    task, sampler, model, _ = converged
    mjx_ro, mj_ro = rollouts
    qpos, qvel, u = _inputs()
    theta = sampler.sample(jax.random.PRNGKey(3), model, R)
    ra, ta = jax.jit(mjx_ro.run)(mjx_ro.prepare(theta), qpos, qvel, u, task.params)
    rb, tb = mj_ro.run(mj_ro.prepare(theta), qpos, qvel, u, task.params)
    assert rb.shape == (K, R, H) and tb.shape == (K, R)
    assert rb.dtype == jnp.float32 and tb.dtype == jnp.float32
    # step 0 is the initial state itself: identical
    np.testing.assert_allclose(np.asarray(ra)[:, :, 0], np.asarray(rb)[:, :, 0], rtol=1e-6)
    _check_agreement(ra, ta, rb, tb)


@pytest.mark.slow
def test_mjx_on_cpu_steps_large_batches_in_pieces(converged, rollouts, monkeypatch):
    """Above ``cpu_world_batch(nv)`` worlds the MJX rollout maps over batches of worlds on
    the CPU (jaxlib's LAPACK can deadlock on larger ones): the same costs in the same
    ``(K, R)`` order as one vmap over all of them."""
    from riskdr_backends import mjx_backend

    from riskdr_core import cpu_world_batch

    assert cpu_world_batch(15) == 178 and cpu_world_batch(6) == 2778  # measured thresholds
    task, sampler, model, fields = converged
    whole = rollouts[0]
    monkeypatch.setattr(mjx_backend, "cpu_world_batch", lambda nv: 5)  # 24 worlds: 5 pieces
    pieces = mjx_backend.make_mjx_rollout(task, model, fields)
    qpos, qvel, u = _inputs()
    models = whole.prepare(sampler.sample(jax.random.PRNGKey(4), model, R))
    ra, ta = jax.jit(whole.run)(models, qpos, qvel, u, task.params)
    rb, tb = jax.jit(pieces.run)(models, qpos, qvel, u, task.params)
    assert rb.shape == (K, R, H) and tb.shape == (K, R)
    np.testing.assert_allclose(np.asarray(rb), np.asarray(ra), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(tb), np.asarray(ta), rtol=1e-5, atol=1e-7)


def test_mujoco_matches_mjx_nominal(converged, rollouts):
    from riskdr_core.spc.domains import nominal_theta

    task, _, model, fields = converged
    mjx_ro, mj_ro = rollouts
    qpos, qvel, u = _inputs()
    theta = nominal_theta(model, fields)  # R = 0: the nominal model as one domain
    ra, ta = jax.jit(mjx_ro.run)(mjx_ro.prepare(theta), qpos, qvel, u, task.params)
    rb, tb = mj_ro.run(mj_ro.prepare(theta), qpos, qvel, u, task.params)
    assert rb.shape == (K, 1, H) and tb.shape == (K, 1)
    _check_agreement(ra, ta, rb, tb)


def test_one_solver_iteration_planner_tapes_rank_alike(pusht):
    """The paper's single Newton iteration: on planner-like tapes (zero-order knots,
    sigma 0.4 around a push towards the block, from a Table IV start) MJX and MuJoCo C
    totals differ at the percent level, and the best tape is the same in every domain."""
    from riskdr_backends.mjx_backend import make_mjx_rollout
    from riskdr_backends.mujoco_backend import make_mujoco_rollout

    task, sampler, model, fields = pusht
    assert model.opt.iterations == 1
    q, v = task.initial_state(jax.random.key(0))
    d = (q[0:2] - q[3:5]) / jnp.linalg.norm(q[0:2] - q[3:5])
    knots = 0.3 * d + 0.4 * jax.random.normal(jax.random.key(100), (K, 5, 2))
    u = jnp.clip(jnp.repeat(knots, H // 5, axis=1), -1.0, 1.0)
    theta = sampler.sample(jax.random.PRNGKey(3), model, R)
    a, b = make_mjx_rollout(task, model, fields), make_mujoco_rollout(task, model, fields)
    ra, ta = jax.jit(a.run)(a.prepare(theta), q, v, u, task.params)
    rb, tb = b.run(b.prepare(theta), q, v, u, task.params)
    Ja = np.asarray(ra, np.float64).sum(-1) + np.asarray(ta)
    Jb = np.asarray(rb, np.float64).sum(-1) + np.asarray(tb)
    assert _compare(Ja, Jb) < 5e-2
    for r in range(R):
        assert np.argmin(Ja[:, r]) == np.argmin(Jb[:, r])


def test_skip_zero_damping_matches_mujoco_c_at_one_iteration(pusht):
    """MJX's Euler step re-solves ``M qacc = qfrc_smooth + qfrc_constraint`` even without
    damping, MuJoCo C keeps the solver's ``qacc``: after one (unconverged) Newton iteration
    they differ (on this impact input, tape totals by up to ~300 % and the best tape in 2 of
    3 domains). With ``skip_zero_damping`` MJX agrees with MuJoCo C to ~0.4 % in totals with
    the same best tape everywhere, and the nominal model is untouched."""
    from riskdr_backends.mjx_backend import make_mjx_rollout, planner_mj_model
    from riskdr_backends.mujoco_backend import make_mujoco_rollout

    task, sampler, model, fields = pusht
    assert model.opt.iterations == 1 and not np.any(model.dof_damping)
    flag = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    assert planner_mj_model(model, fields, True).opt.disableflags & flag
    assert not model.opt.disableflags & flag
    assert planner_mj_model(model, (*fields, "dof_damping"), True) is model
    qpos, qvel, u = _inputs()
    theta = sampler.sample(jax.random.PRNGKey(3), model, R)
    a = make_mjx_rollout(task, model, fields, skip_zero_damping=True)
    b = make_mujoco_rollout(task, model, fields)
    ra, ta = jax.jit(a.run)(a.prepare(theta), qpos, qvel, u, task.params)
    rb, tb = b.run(b.prepare(theta), qpos, qvel, u, task.params)
    assert _compare(ra, rb) < 5e-2 and _compare(ta, tb) < 2e-2
    Ja = np.asarray(ra).sum(-1) + np.asarray(ta)
    Jb = np.asarray(rb).sum(-1) + np.asarray(tb)
    assert _compare(Ja, Jb) < 2e-2
    for r in range(R):
        assert np.argmin(Ja[:, r]) == np.argmin(Jb[:, r])


def test_mujoco_semantics_against_mj_step(converged, rollouts):
    """running[k, r, t] is the cost of the state *before* step t; terminal of x_H."""
    task, sampler, model, _ = converged
    _, mj_ro = rollouts
    qpos, qvel, u = _inputs()
    theta = sampler.sample(jax.random.PRNGKey(4), model, 2)
    running, terminal = mj_ro.run(mj_ro.prepare(theta), qpos, qvel, u, task.params)
    from riskdr_core import apply_theta

    for r in range(2):
        m = apply_theta(copy.copy(model), {k: np.asarray(v[r]) for k, v in theta.items()})
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(qpos)
        k = 5
        for t in range(H):
            c = task.running_cost(jnp.asarray(d.qpos, jnp.float32),
                                  jnp.asarray(d.qvel, jnp.float32), u[k, t], task.params)
            np.testing.assert_allclose(running[k, r, t], c, rtol=1e-5, atol=1e-7)
            d.ctrl[:] = np.asarray(u[k, t])
            mujoco.mj_step(m, d)
        c = task.terminal_cost(jnp.asarray(d.qpos, jnp.float32),
                               jnp.asarray(d.qvel, jnp.float32), task.params)
        np.testing.assert_allclose(terminal[k, r], c, rtol=1e-5, atol=1e-7)


def test_mass_randomization_reaches_simple_bodies(pusht):
    """MuJoCo C takes simple bodies' inertia from dof_M0: apply_theta refreshes it."""
    from riskdr_core import apply_theta

    _, _, model, _ = pusht
    mass = np.array(model.body_mass)
    pusher = mass[2]
    mass[2] *= 1.5  # the pusher (two slides: a "simple" body)
    m = apply_theta(copy.copy(model), {"body_mass": mass})
    d = mujoco.MjData(m)
    d.qpos[:] = [0.0, 0.0, 0.0, 0.1, 0.1]  # pusher clear of the T
    d.ctrl[:] = [0.5, 0.0]
    mujoco.mj_forward(m, d)
    assert d.qacc[3] == pytest.approx(d.qfrc_actuator[3] / (pusher * 1.5), rel=1e-9)
    assert model.dof_M0[3] == pytest.approx(pusher)  # the original is untouched


def test_mujoco_deterministic_over_threads(pusht):
    from riskdr_backends.mujoco_backend import make_mujoco_rollout

    task, sampler, model, fields = pusht
    qpos, qvel, u = _inputs()
    theta = sampler.sample(jax.random.PRNGKey(5), model, 2)
    outs = []
    for nthread in (0, 1, 3):
        ro = make_mujoco_rollout(task, model, fields, nthread=nthread)
        outs.append(np.asarray(ro.run(ro.prepare(theta), qpos, qvel, u, task.params)[0]))
        ro.run.close()
    for o in outs[1:]:
        np.testing.assert_array_equal(outs[0], o)


def test_mujoco_diverged_rollouts_are_nonfinite(pusht):
    from riskdr_backends.mujoco_backend import make_mujoco_rollout

    task, _, model, fields = pusht
    ro = make_mujoco_rollout(task, model, fields, nthread=0)
    qpos, qvel, u = _inputs()
    theta = {"actuator_gainprm": np.broadcast_to(model.actuator_gainprm, (2, 2, 10)).copy(),
             "actuator_biasprm": np.broadcast_to(model.actuator_biasprm, (2, 2, 10)).copy()}
    theta["actuator_gainprm"][1, :, 0] = 1e30  # domain 1 explodes
    theta["actuator_biasprm"][1, :, 2] = -1e30
    running, terminal = ro.run(ro.prepare(theta), qpos, qvel, u, task.params)
    assert np.all(np.isfinite(np.asarray(running[:, 0])))
    assert not np.any(np.isfinite(np.asarray(terminal[:, 1])))


def test_plugin_loads_and_config_is_checked():
    from riskdr_core.errors import ConfigError

    backend = registry.load("backends", "mujoco", nthread=1)
    assert backend.name == "mujoco" and not backend.jittable
    with pytest.raises(ConfigError):
        registry.load("backends", "mujoco", nthread=-1)


def test_nthread_is_bounded_by_the_cores(monkeypatch, pusht, cli_main, tmp_path):
    """More threads than a few per core only cost memory (nthread=100000 once ran into the
    process limit): the config, the library and the CLI refuse them, naming the bound."""
    from riskdr_backends import mujoco_backend as mb
    from riskdr_backends.mujoco_backend import make_mujoco_rollout

    from riskdr_core.errors import ConfigError

    monkeypatch.setattr(mb, "usable_cores", lambda: 2)
    bound = mb.max_nthread()
    assert bound == max(8, mb.default_nthread())
    assert registry.load("backends", "mujoco", nthread=bound).name == "mujoco"
    with pytest.raises(ConfigError, match=rf"nthread: must be at most {bound} \(4 x the 2 "
                                          rf"CPU core\(s\).*got {bound + 1}"):
        registry.load("backends", "mujoco", nthread=bound + 1)
    task, _, model, fields = pusht
    with pytest.raises(ValueError, match=rf"nthread must be at most {bound}"):
        make_mujoco_rollout(task, model, fields, nthread=100000)
    out = tmp_path / "run"
    code, _, err = cli_main(["run", "--backend", "mujoco:nthread=100000", "--seconds", "0.02",
                             "--no-video", "--out", str(out)])
    assert code == 2 and err.count("\n") == 1, err
    assert f"nthread: must be at most {bound}" in err and "got 100000" in err
    assert not out.exists()


# ------------------------------------------------------------------------ host episode
def _cfg(backend: str, seconds: float = 0.1, domains: int = 2, iterations: int = 1):
    from riskdr_core.experiment.config import validate_run

    return validate_run({"backend": {"name": backend}, "planner": {"samples": 16},
                         "task": {"config": {"solver_iterations": iterations}},
                         "episode": {"domains": domains, "seconds": seconds}, "seed": 1})


@pytest.fixture(scope="module")
def host_episode():
    from riskdr_core.episode.host import HostEpisode
    from riskdr_core.experiment import build

    episode = build.build_episode(_cfg("mujoco"))
    assert isinstance(episode, HostEpisode)
    return episode


def test_host_episode_runs_and_is_deterministic(host_episode):
    from riskdr_core.episode import metrics
    ep = host_episode
    params = ep.planner.default_params()
    keys = seed_keys([1, 2])
    a = ep.run(keys, params)
    b = ep.run(keys, params)
    N = ep.spec.num_replans
    assert np.asarray(a.records.cost).shape == (2, N)
    assert np.asarray(a.records.qpos).shape == (2, N, 5)
    assert np.asarray(a.records.ctrl).shape == (2, N, 2)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    m = metrics.trial_metrics(a, ep.planner.task, ep.spec.replan_period)
    assert len(m) == 2
    for row in m:
        assert np.isfinite(row["time_avg_cost"])
        assert np.isfinite(row["final_position_error"])
        assert np.isfinite(row["final_orientation_error"])


def test_host_episode_seed_tree_and_chunk(host_episode):
    """setup() is the jitted episode's seed tree; chunk() by chunk gives run()'s records."""
    from riskdr_core.episode.core import JaxEpisode

    ep = host_episode
    params = ep.planner.default_params()
    key = seed_keys([3])[0]
    ref = JaxEpisode(planner=ep.planner, sampler=ep.sampler, spec=ep.spec,
                     planner_model=ep.planner_model, exec_model=None, fields=ep.fields,
                     exec_grid=ep.exec_grid).setup(key)
    setup = ep.setup(key)
    for x, y in zip(jax.tree.leaves(setup), jax.tree.leaves(ref), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    carry = ep.init_carry(setup, params)
    first = carry
    costs = []
    for _ in range(ep.spec.num_replans):
        carry, rec = ep.chunk(carry, params, setup)
        costs.append(float(rec.cost))
    np.testing.assert_array_equal(first.data, ep.init_carry(setup, params).data)  # no mutation
    batch = ep.run(key[None], params)
    np.testing.assert_allclose(costs, np.asarray(batch.records.cost)[0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ep.final_qpos(carry)),
                               np.asarray(batch.final_qpos)[0], rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_host_episode_close_to_mjx_episode():
    from riskdr_core.experiment import build

    # a converged solve: at one iteration the backends' Newton steps differ (docs/pusht.md)
    host = build.build_episode(_cfg("mujoco", seconds=0.2, iterations=4))
    mjx_ep = build.build_episode(_cfg("mjx", seconds=0.2, iterations=4))
    params = host.planner.default_params()
    keys = seed_keys([1])
    a = host.run(keys, params)
    b = mjx_ep.compiled_run()(keys, params)
    np.testing.assert_allclose(np.asarray(a.records.cost), np.asarray(b.records.cost),
                               rtol=2e-2)
    np.testing.assert_allclose(np.asarray(a.final_qpos), np.asarray(b.final_qpos), atol=5e-3)


def test_runner_simulate_uses_host_episode():
    from riskdr_core.experiment.runner import simulate

    result, times, compile_s, _ = simulate(_cfg("mujoco", seconds=0.06, domains=0))
    assert np.asarray(result.records.cost).shape == (1, 3)
    assert np.all(np.isfinite(np.asarray(result.records.cost)))
    assert compile_s > 0 and len(times) == 3


def test_warp_backend_without_mujoco_warp_says_how_to_install(monkeypatch, cli_main,
                                                              tmp_path):
    import sys

    import riskdr_backends

    from riskdr_core.errors import ConfigError

    monkeypatch.setitem(sys.modules, "mujoco_warp", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "riskdr_backends.warp_engine", raising=False)
    # an earlier import leaves the submodule on its package too, which `from ... import`
    # would return without importing it again
    monkeypatch.delattr(riskdr_backends, "warp_engine", raising=False)
    with pytest.raises(ConfigError, match=r"riskdr\[warp\]"):
        registry.load("backends", "warp")
    code, _, err = cli_main(["run", "--set", "backend.name=warp", "--seconds", "0.02"])
    assert code != 0 and "riskdr[warp]" in err and "Traceback" not in err
    # the paper preset plans with warp: its error names the way out too
    code, _, err = cli_main(["study", "--preset", "paper", "--no-progress", "--out",
                             str(tmp_path / "paper")])
    assert code != 0 and "backend.name=mjx" in err and "Traceback" not in err
    assert not (tmp_path / "paper" / "cells").exists() or not any(
        (tmp_path / "paper" / "cells").iterdir())


@pytest.mark.slow
def test_mjx_cube_rotate_beyond_the_lapack_bound_finishes_on_cpu():
    """256 ``cube_rotate`` worlds (above ``cpu_world_batch(15)`` = 178) on MJX: one flat
    ``vmap`` deadlocked on a 2-core CPU in jaxlib's batched Cholesky (every thread idle);
    the rollout's batches of worlds finish. A subprocess, so that a hang fails the test."""
    import subprocess
    import sys

    code = (
        "import jax, jax.numpy as jnp\n"
        "from riskdr_core import registry\n"
        "from riskdr_core.episode.core import theta_fields\n"
        "from riskdr_backends.mjx_backend import make_mjx_rollout\n"
        "task = registry.load('tasks', 'cube_rotate')\n"
        "sampler = registry.load('samplers', 'cube_rotate')\n"
        "model = task.make_model()\n"
        "ro = make_mjx_rollout(task, model, theta_fields(sampler, model))\n"
        "models = ro.prepare(sampler.sample(jax.random.PRNGKey(0), model, 2))\n"
        "qpos, qvel = task.initial_state(jax.random.PRNGKey(1))\n"
        "run = jax.jit(ro.run)\n"
        "for i in range(5):\n"
        "    u = 0.3 * jax.random.normal(jax.random.PRNGKey(i), (128, 50, model.nu))\n"
        "    r, t = jax.block_until_ready(run(models, qpos, qvel, u, task.params))\n"
        "print('done', r.shape, t.shape)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "done (128, 2, 50) (128, 2)" in out.stdout
