"""The ``warp`` backend (MuJoCo Warp through one JAX FFI call) keeps the rollout contract.

Runs on Warp's CPU kernels here (CI has no GPU); the CUDA-graph path is exercised by
``riskdr bench --backend warp`` on a GPU (docs/performance.md). Skipped where MuJoCo Warp
is not installed (``pip install "riskdr[warp]"``).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

from riskdr_core import registry

K, H, R = 6, 15, 3


@pytest.fixture(scope="module")
def pusht4():
    """The paper's Push-T with a converged solve (4 Newton iterations), like conftest's
    ``pusht``: at the paper's single iteration the backends' unconverged Newton steps
    differ after impacts (docs/pusht.md), so backend comparisons use 4."""
    from riskdr_core.episode.core import theta_fields

    task = registry.load("tasks", "pusht", solver_iterations=4)
    sampler = registry.load("samplers", "pusht")
    model = task.make_model(0.01)
    return task, sampler, model, theta_fields(sampler, model)


@pytest.fixture(scope="module")
def rollouts(pusht4):
    from riskdr_backends.mjx_backend import make_mjx_rollout
    from riskdr_backends.warp_backend import make_warp_rollout

    task, _, model, fields = pusht4
    return make_mjx_rollout(task, model, fields), make_warp_rollout(task, model, fields)


@pytest.fixture(scope="module")
def inputs(pusht4):
    _, sampler, model, _ = pusht4
    # the paper's Push-T: pusher 5 mm below the T's stem, pushing +y: contacts from the
    # first steps
    qpos = jnp.array([0.02, 0.01, 0.2, 0.031, -0.044])
    u = jax.random.uniform(jax.random.PRNGKey(0), (K, H, 2), minval=-1.0, maxval=1.0)
    u = u.at[:, :, 1].set(jnp.abs(u[:, :, 1]))
    theta = sampler.sample(jax.random.PRNGKey(3), model, R)
    return qpos, jnp.zeros(5), u, theta


@pytest.fixture(scope="module")
def warp_run(rollouts):
    return jax.jit(rollouts[1].run)


def _rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape and np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-3)))


def test_warp_matches_mjx_on_randomized_domains(pusht4, rollouts, inputs, warp_run):
    task = pusht4[0]
    mjx_ro, warp_ro = rollouts
    qpos, qvel, u, theta = inputs
    ra, ta = jax.jit(mjx_ro.run)(mjx_ro.prepare(theta), qpos, qvel, u, task.params)
    rb, tb = warp_run(warp_ro.prepare(theta), qpos, qvel, u, task.params)
    assert rb.shape == (K, R, H) and tb.shape == (K, R)
    # both float32 with the same Newton solver; the line searches differ (MuJoCo Warp's is
    # iterative with 8 steps), which moves contact onsets slightly: observed per step 3 %,
    # totals about 1 % at worst, most to 6 digits
    assert _rel(ra, rb) < 6e-2 and _rel(ta, tb) < 2e-2
    Ja, Jb = np.asarray(ra).sum(-1) + ta, np.asarray(rb).sum(-1) + tb
    assert _rel(Ja, Jb) < 2e-2
    assert np.all(np.argmin(Ja, 0) == np.argmin(Jb, 0))
    # the domains matter: the same tape costs differently across them
    assert np.ptp(Jb, axis=1).max() > 1e-4


def test_warp_physics_records_states_before_each_step(pusht4, rollouts, inputs):
    import mujoco

    model = pusht4[2]
    warp_ro = rollouts[1]
    qpos, qvel, u, theta = inputs
    qs, vs = jax.jit(warp_ro.physics)(warp_ro.prepare(theta), qpos, qvel, u)
    assert qs.shape == (K, R, H + 1, model.nq) and vs.shape == (K, R, H + 1, model.nv)
    np.testing.assert_allclose(qs[:, :, 0], np.broadcast_to(qpos, (K, R, model.nq)))
    # nominal domain against MuJoCo C, step by step (float32 vs float64)
    from riskdr_core.spc.domains import nominal_theta

    nominal = warp_ro.prepare(nominal_theta(model, pusht4[3]))
    q1, _ = jax.jit(warp_ro.physics)(nominal, qpos, qvel, u[:1])
    d = mujoco.MjData(model)
    d.qpos[:] = np.asarray(qpos)
    for t in range(H):
        d.ctrl[:] = np.asarray(u[0, t])
        mujoco.mj_step(model, d)
    np.testing.assert_allclose(np.asarray(q1[0, 0, H]), d.qpos, atol=2e-3)


def test_warp_vmap_over_seeds_is_a_reshape(pusht4, rollouts, inputs, warp_run):
    task = pusht4[0]
    warp_ro = rollouts[1]
    qpos, qvel, u, theta = inputs
    models = warp_ro.prepare(theta)
    r1, t1 = warp_run(models, qpos, qvel, u, task.params)
    many = jax.jit(jax.vmap(warp_ro.run, in_axes=(0, None, None, 0, None)))
    r2, t2 = many(jnp.stack([models, models[::-1]]), qpos, qvel,
                  jnp.stack([u, u[::-1]]), task.params)
    np.testing.assert_allclose(t2[0], t1, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(t2[1], t1[::-1, ::-1], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(r2[1], r1[::-1, ::-1], rtol=1e-5, atol=1e-6)


def test_warp_config_and_missing_fields(pusht4, rollouts):
    from riskdr_core.errors import ConfigError

    backend = registry.load("backends", "warp", nconmax=4, graph=False)
    assert backend.name == "warp" and backend.jittable
    with pytest.raises(ConfigError, match="nconmax"):
        registry.load("backends", "warp", nconmax=0)
    with pytest.raises(ValueError, match="lacks the randomized fields"):
        rollouts[1].prepare({"body_mass": jnp.ones((2, pusht4[2].nbody))})


def test_warp_opt_overrides_reach_the_rollout_model(pusht4, rollouts, inputs):
    from riskdr_backends.warp_backend import WarpConfig, make_warp_rollout

    from riskdr_core.errors import ConfigError

    task, _, model, fields = pusht4
    qpos, qvel, u, theta = inputs
    fixed = make_warp_rollout(task, model, fields, WarpConfig(
        opt={"graph_conditional": False, "ls_iterations": 5}))
    models = fixed.prepare(theta)
    q1, v1 = jax.jit(fixed.physics)(models, qpos, qvel, u)
    mjw_model = fixed.handle.buffers(K * R, H, "cpu").model
    opt = mjw_model.opt
    assert opt.graph_conditional is False and opt.ls_iterations == 5
    # camera and light poses are skipped (they never reach the recorded states)
    assert model.ncam > 0 and model.nlight > 0 and mjw_model.ncam == mjw_model.nlight == 0
    # Push-T has no friction loss: its per-step kernel is disabled (no rows either way)
    import mujoco_warp as mjw

    assert not model.dof_frictionloss.any()
    assert opt.disableflags & int(mjw.DisableBit.FRICTIONLOSS)
    fixed.handle.clear()  # frees every cached size; the next call rebuilds it
    assert not fixed.handle._cache
    q2, _v2 = jax.jit(fixed.physics)(models, qpos, qvel, u)
    np.testing.assert_array_equal(q2, q1)
    # converged worlds skip the remaining iterations either way: the same physics
    q0, v0 = jax.jit(rollouts[1].physics)(rollouts[1].prepare(theta), qpos, qvel, u)
    assert float(jnp.max(jnp.abs(q1 - q0))) < 1e-3
    assert float(jnp.max(jnp.abs(v1 - v0))) < 1e-2
    for bad, match in (({"nope": 1}, "opt.nope.*allowed: .*iterations"),
                       ({"cone": 1}, "opt.cone")):
        with pytest.raises(ConfigError, match=match):
            make_warp_rollout(task, model, fields, WarpConfig(opt=bad))
    with pytest.raises(ConfigError, match="opt"):  # not an integer or a flag
        registry.load("backends", "warp", opt={"iterations": 0.5})


def test_warp_streams_split_worlds_without_changing_physics(pusht4, rollouts, inputs):
    from riskdr_backends.warp_backend import WarpConfig, make_warp_rollout
    from riskdr_backends.warp_engine import split_worlds

    task, _, model, fields = pusht4
    qpos, qvel, u, theta = inputs
    split = make_warp_rollout(task, model, fields, WarpConfig(streams=4))
    q1, v1 = jax.jit(split.physics)(split.prepare(theta), qpos, qvel, u)
    groups = split.handle.buffers(K * R, H, "cpu").groups
    assert [g.rows.stop - g.rows.start for g in groups] == [5, 5, 4, 4]  # 18 worlds
    q0, v0 = jax.jit(rollouts[1].physics)(rollouts[1].prepare(theta), qpos, qvel, u)
    np.testing.assert_array_equal(q1, q0)  # worlds never interact: bit-identical
    np.testing.assert_array_equal(v1, v0)
    for W in (1, 5, 18, 2048):
        for n in (1, 3, 4, 7):
            rows = split_worlds(W, n)
            sizes = [r.stop - r.start for r in rows]
            assert len(rows) == min(n, W) and sum(sizes) == W and rows[0].start == 0
            assert all(a.stop == b.start for a, b in itertools.pairwise(rows))
            assert max(sizes) - min(sizes) <= 1
    from riskdr_core.errors import ConfigError

    with pytest.raises(ConfigError, match="streams"):
        registry.load("backends", "warp", streams=0)


def test_warp_pruned_kernels_do_nothing_for_the_model(pusht4, rollouts, inputs):
    from riskdr_backends.warp_backend import WarpConfig, make_warp_rollout
    from riskdr_backends.warp_engine import _LaunchFilter, prunable_kernels, prunable_zeroes

    task, _, model, fields = pusht4
    qpos, qvel, u, theta = inputs
    full = make_warp_rollout(task, model, fields, WarpConfig(prune=False))
    assert not full.handle.pruned
    q1, v1 = jax.jit(full.physics)(full.prepare(theta), qpos, qvel, u)
    pruned = rollouts[1].handle.pruned
    keys = {key for _, key in pruned}
    assert keys == {"_gravity_force__locals__kernel", "_apply_ft",
                    "_qfrc_actuator_gravcomp_limits", "_next_activation",
                    "_spring_damper_dof_passive"}
    # the tendon-damping derivative exists only with the implicit integrators (pusht_floor)
    import riskdr_core as rd

    floor = rd.load("tasks", "pusht_floor").make_model(0.01)
    assert ("mujoco_warp._src.derivative", "_qderiv_tendon_damping") in prunable_kernels(
        floor, ())
    q0, v0 = jax.jit(rollouts[1].physics)(rollouts[1].prepare(theta), qpos, qvel, u)
    np.testing.assert_array_equal(q0, q1)  # skipped launches change nothing, bit for bit
    np.testing.assert_array_equal(v0, v1)
    # every pruned key names a kernel that MuJoCo Warp really launches once per step (an
    # upstream rename would otherwise make pruning silently do nothing)
    engine = rollouts[1].handle
    b = engine.buffers(K * R, H, "cpu")
    g = b.groups[0]
    # the memsets of arrays nothing writes any more are skipped too, each once per step
    zeroes = prunable_zeroes(g.model, pruned)
    assert zeroes == {"qfrc_gravcomp", "qfrc_adhesion", "energy"}
    assert g.zeroed == {id(getattr(g.data, name)) for name in zeroes}
    with _LaunchFilter(pruned, g.zeroed) as f:
        engine._launch_steps(b, g, None)
    assert dict(f.skipped) == dict.fromkeys(keys, H)
    assert dict(f.skipped_zeroes) == dict.fromkeys(g.zeroed, H)
    import warp as wp

    assert wp.launch is f._launch  # the filter is gone after the call
    assert wp.array.zero_ is f._zero
    assert not full.handle.buffers(K * R, H, "cpu").groups[0].zeroed
    # a model that has the term keeps its kernel; so does one that randomizes it
    import copy

    damped = copy.deepcopy(model)
    damped.dof_damping[0] = 0.1
    damped.body_gravcomp[1] = 1.0
    left = {key for _, key in prunable_kernels(damped, fields)}
    assert "_spring_damper_dof_passive" not in left
    assert "_gravity_force__locals__kernel" not in left
    left = {key for _, key in prunable_kernels(model, (*fields, "dof_damping"))}
    assert "_spring_damper_dof_passive" not in left and "_next_activation" in left
    # gravcomp's memset stays with its kernel; energy's when the energy is computed
    import mujoco_warp as mjw

    kept = prunable_kernels(damped, fields)
    assert "qfrc_gravcomp" not in prunable_zeroes(g.model, kept)
    g.model.opt.enableflags = int(g.model.opt.enableflags) | int(mjw.EnableBit.ENERGY)
    try:
        assert "energy" not in prunable_zeroes(g.model, pruned)
    finally:
        g.model.opt.enableflags = int(g.model.opt.enableflags) & ~int(mjw.EnableBit.ENERGY)


def test_warp_fused_solver_replaces_mujoco_warps_and_agrees(pusht4, rollouts, inputs,
                                                            pusht):
    from riskdr_backends.warp_backend import WarpConfig, make_warp_rollout
    from riskdr_backends.warp_engine import _LaunchFilter

    task, _, model, fields = pusht4
    qpos, qvel, u, theta = inputs
    engine = rollouts[1].handle  # the default: fused where the model allows it
    upstream = make_warp_rollout(task, model, fields, WarpConfig(fused_solver=False))
    q1, v1 = jax.jit(upstream.physics)(upstream.prepare(theta), qpos, qvel, u)
    q0, v0 = jax.jit(rollouts[1].physics)(rollouts[1].prepare(theta), qpos, qvel, u)
    assert engine.fused_solver_reason is None
    assert upstream.handle.fused_solver_reason == "turned off"
    # the same Newton method to the same tolerance: the states agree far below the
    # planner's noise (observed at 4 iterations over 15 steps of pushing: qpos ~1e-6,
    # qvel up to 1.4e-3 in one yaw rate, where the two stop iterating differently)
    assert float(jnp.max(jnp.abs(q0 - q1))) < 1e-4
    assert float(jnp.max(jnp.abs(v0 - v1))) < 5e-3
    # the paper's single iteration: the fused solver applies and takes the same step
    one = {f: make_warp_rollout(pusht[0], pusht[2], pusht[3], WarpConfig(fused_solver=f))
           for f in (True, False)}
    assert one[True].handle.fused_solver_reason is None
    th1 = pusht[1].sample(jax.random.PRNGKey(3), pusht[2], R)
    (qa, va), (qb, vb) = (jax.jit(r.physics)(r.prepare(th1), qpos, qvel, u)
                          for r in one.values())
    assert float(jnp.max(jnp.abs(qa - qb))) < 1e-4
    assert float(jnp.max(jnp.abs(va - vb))) < 1e-3
    # it really runs in place of MuJoCo Warp's solver: once per step, and none of
    # MuJoCo Warp's solver kernels is launched
    b = engine.buffers(K * R, H, "cpu")
    g = b.groups[0]
    import warp as wp
    from mujoco_warp._src import solver as mjw_solver

    launched = []
    with _LaunchFilter(engine.pruned, g.zeroed, g.solve) as f:
        inner = wp.launch

        def spy(kernel, *args, **kwargs):
            launched.append(getattr(getattr(kernel, "func", None), "__module__", ""))
            return inner(kernel, *args, **kwargs)

        wp.launch = spy
        try:
            engine._launch_steps(b, g, None)
        finally:
            wp.launch = inner
    assert f.solves == H
    assert mjw_solver.__name__ not in launched and len(launched) > H
    assert mjw_solver.solve is f._solve  # restored on exit
    # a model it does not support keeps MuJoCo Warp's solver, with the reason
    cg = make_warp_rollout(task, model, fields, WarpConfig(opt={"solver": 1}))
    q2, _ = jax.jit(cg.physics)(cg.prepare(theta), qpos, qvel, u)
    assert "Newton" in cg.handle.fused_solver_reason
    assert cg.handle.buffers(K * R, H, "cpu").groups[0].solve is None
    assert bool(jnp.isfinite(q2).all())  # CG's own physics (6 iterations: not Newton's)


@pytest.mark.slow
def test_warp_episode_runs_like_mjx():
    """A short closed-loop episode with the warp planner: same seed tree, close costs."""
    from riskdr_core.episode.core import seed_keys
    from riskdr_core.experiment import build
    from riskdr_core.experiment.config import RunConfig

    def episode(backend):
        cfg = RunConfig.model_validate({
            "task": {"name": "pusht", "config": {"solver_iterations": 4}},
            "backend": {"name": backend},
            "planner": {"samples": 8, "horizon": 0.1},
            "episode": {"seconds": 0.06, "domains": 2}})
        ep = build.build_episode(cfg)
        return ep, ep.compiled_run()(seed_keys([1]), ep.planner.default_params(0))

    ep_w, res_w = episode("warp")
    _, res_m = episode("mjx")
    assert res_w.records.cost.shape == (1, ep_w.spec.num_replans)
    np.testing.assert_allclose(res_w.records.cost, res_m.records.cost, rtol=5e-2)
    np.testing.assert_allclose(res_w.final_qpos, res_m.final_qpos, atol=5e-3)


def test_contact_capacity_counts_pairs_and_dynamic_contacts(pusht4):
    import mujoco
    from riskdr_backends.warp_backend import contact_capacity

    # the paper's Push-T, contacts by contype/conaffinity: two boxes on the floor plane
    # (up to 8 corners each in MuJoCo Warp), the sphere pusher against both boxes and the
    # floor, all condim 3 (4 pyramidal rows each): within the fused solver's njmax <= 128
    assert contact_capacity(pusht4[2]) == (19, 76)
    # pusht_floor: two sphere feet on the floor (condim 3: 4 pyramidal rows each) and the
    # sphere pusher against two boxes (condim 1), all explicit pairs
    assert contact_capacity(registry.load("tasks", "pusht_floor").make_model(0.01)) == (4, 10)
    box = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="plane" size="1 1 1"/><body><freejoint/>'
        '<geom type="box" size=".1 .1 .1"/></body></worldbody></mujoco>')
    ncon, njmax = contact_capacity(box)
    assert ncon >= 4 and njmax >= 4 * ncon


def test_contact_capacity_holds_a_box_sunk_into_a_plane():
    """MuJoCo Warp writes every box corner under a plane (8 for a sunk box) where MuJoCo C
    keeps 4: the capacity holds what MuJoCo Warp makes, so no row is dropped."""
    import mujoco
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends.warp_backend import contact_capacity

    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom name="p" type="plane" size="1 1 .1" contype="0" '
        'conaffinity="0"/><body pos="0 0 -0.2"><freejoint/><geom name="b" type="box" '
        'size=".05 .05 .05" contype="0" conaffinity="0"/></body></worldbody>'
        '<contact><pair geom1="p" geom2="b" condim="3"/></contact></mujoco>')
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert d.ncon == 4  # MuJoCo C
    nconmax, njmax = contact_capacity(m)
    with wp.ScopedDevice("cpu"):
        mw = mjw.put_model(m)
        dw = mjw.put_data(m, d, nconmax=nconmax, njmax=njmax)
        mjw.forward(mw, dw)
        nacon, nefc = int(dw.nacon.numpy()[0]), int(dw.nefc.numpy()[0])
    assert nacon == 8 and nefc == 32  # MuJoCo Warp: every corner
    assert nacon <= nconmax and nefc <= njmax


def test_warp_patches_guard_falls_back_on_untested_versions(pusht, rollouts, inputs,
                                                           monkeypatch):
    """On a mujoco-warp version the patches were not tested on, the engine runs MuJoCo
    Warp's own launches and solver (one warning) and the physics equals that path's."""
    from riskdr_backends import warp_engine
    from riskdr_backends.warp_backend import WarpConfig, make_warp_rollout

    task, _, model, fields = pusht
    qpos, qvel, u, theta = inputs
    assert warp_engine.installed_version() in warp_engine.TESTED_MUJOCO_WARP
    assert warp_engine.patches_unsupported() is None
    assert rollouts[1].handle.pruned  # the tested version: patches on
    monkeypatch.setattr(warp_engine, "installed_version", lambda: "99.0.0")
    monkeypatch.setattr(warp_engine, "_WARNED", set())
    with pytest.warns(RuntimeWarning, match=r"mujoco-warp 99\.0\.0 is not a version"):
        guarded = make_warp_rollout(task, model, fields)
    engine = guarded.handle
    assert not engine.pruned and not engine.prune and not engine.fused_solver
    assert "99.0.0" in engine.fused_solver_reason
    b = engine.buffers(K * R, H, "cpu")
    assert all(g.solve is None and not g.zeroed for g in b.groups)
    plain = make_warp_rollout(task, model, fields, WarpConfig(prune=False, fused_solver=False))
    q0, v0 = jax.jit(guarded.physics)(guarded.prepare(theta), qpos, qvel, u)
    q1, v1 = jax.jit(plain.physics)(plain.prepare(theta), qpos, qvel, u)
    np.testing.assert_array_equal(np.asarray(q0), np.asarray(q1))
    np.testing.assert_array_equal(np.asarray(v0), np.asarray(v1))
    assert bool(jnp.isfinite(q0).all())


@pytest.mark.parametrize("warm", [True, False])
def test_kernels_compile_when_the_rollout_is_built(warm):
    """``warm`` (the default) compiles the model's kernels in make_warp_rollout, so that
    the first (timed) rollout loads none but the world-count-dependent broadphase. Each
    case uses a solver iteration count no other test uses: its fused solver kernel is new
    in this process."""
    from riskdr_backends.warp_backend import WarpConfig, make_warp_rollout
    from warp._src import context as wctx

    from riskdr_core.episode.core import theta_fields

    loads: list[str] = []
    load = wctx.Module.load

    def spy(self, device, *args, **kwargs):
        ctx = wctx.runtime.get_device(device).context
        if not any(key[0] == ctx for key in self.execs):
            loads.append(self.name)
        return load(self, device, *args, **kwargs)

    task = registry.load("tasks", "pusht", solver_iterations=7 if warm else 8)
    sampler = registry.load("samplers", "pusht")
    model = task.make_model(0.01)
    fields = theta_fields(sampler, model)
    wctx.Module.load = spy
    try:
        ro = make_warp_rollout(task, model, fields, WarpConfig(warm=warm))
        built = list(loads)
        theta = sampler.sample(jax.random.PRNGKey(3), model, 2)
        u = jnp.zeros((3, 4, model.nu))
        qpos, qvel = task.initial_state(jax.random.PRNGKey(0))
        jax.block_until_ready(jax.jit(ro.run)(ro.prepare(theta), qpos, qvel, u, task.params))
    finally:
        wctx.Module.load = load
    in_run = [n for n in loads[len(built):] if not n.startswith("_nxn_broadphase")]
    if warm:
        assert built and in_run == []
    else:
        assert built == [] and in_run


def test_auto_turns_the_fused_smooth_stages_off_for_larger_models(monkeypatch):
    """``"auto"`` (the default of fused_position / velocity / tail / contact) keeps them on up to
    AUTO_FUSED_MAX_NV dofs (pusht, nv = 5) and off above (cube_rotate, nv = 15), saying why
    once; ``true`` forces them on, ``false`` off."""
    import warnings

    from riskdr_backends import warp_engine
    from riskdr_backends.warp_backend import AUTO_FUSED_MAX_NV, WarpConfig, make_warp_rollout
    from riskdr_backends.warp_engine import WarpEngine

    monkeypatch.setattr(warp_engine, "_WARNED", set())  # notes print once per process

    stages = ("fused_position", "fused_velocity", "fused_tail", "fused_contact")
    cube = registry.load("tasks", "cube_rotate")
    big = cube.make_model()
    assert WarpConfig().fused_tail == "auto" and big.nv > AUTO_FUSED_MAX_NV
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        auto = make_warp_rollout(cube, big, (), WarpConfig(warm=False)).handle
        again = WarpEngine(big, (), 8, 64, graph=False, fused_tail="auto")
    notes = [str(w.message) for w in caught if "stage(s) are off" in str(w.message)]
    assert len(notes) == 2 and f"nv = {big.nv} > {AUTO_FUSED_MAX_NV}" in notes[0], notes
    assert "fused position, velocity, tail, contact stage(s)" in notes[0]
    assert "--option warp.fused_position=true" in notes[0]
    assert "fused tail stage(s)" in notes[1]
    assert not any(getattr(auto, s) for s in stages) and auto.fused_solver
    assert all(getattr(auto, s + "_reason") == auto.auto_reason for s in stages)
    assert again.fused_tail_reason == again.auto_reason and again.fused_position
    forced = make_warp_rollout(cube, big, (), WarpConfig(
        warm=False, fused_position=True, fused_velocity=True, fused_tail=True,
        fused_contact=True)).handle
    assert all(getattr(forced, s) for s in stages) and forced.auto_reason is None
    pusht = registry.load("tasks", "pusht")
    small = make_warp_rollout(pusht, pusht.make_model(), (), WarpConfig(warm=False)).handle
    assert all(getattr(small, s) for s in stages) and small.auto_reason is None
    off = make_warp_rollout(pusht, pusht.make_model(), (), WarpConfig(
        warm=False, fused_tail=False)).handle
    assert off.fused_tail_reason == "turned off" and off.fused_position
    with pytest.raises(ValueError, match="fused_tail must be true, false or 'auto'"):
        WarpEngine(big, (), 8, 64, fused_tail="sometimes")
