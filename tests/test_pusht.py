"""Push-T tasks and their domain samplers: costs, initial states, DR ranges, real physics.

Most tests here are on the ``pusht_floor`` variant (explicit contact pairs, floor friction);
the paper's ``pusht`` model has its own section at the end. One jitted MJX rollout (the
model is an argument, so changing values or the timestep does not retrace) is shared by
every physics test; MuJoCo C runs the same scripts for comparison.
"""

from __future__ import annotations

import math
import tomllib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mujoco import mjx
from riskdr_pusht import task as pt
from riskdr_pusht.geometry import TGeometry, wrap_angle
from riskdr_pusht.task import PUSHT, PUSHT_FLOOR

import riskdr_core as rd
from riskdr_core.spc.domains import apply_theta, apply_to_mjmodel, batch_model, select

BAR, STEM, PUSHER, FLOOR = "bar", "stem", "pusher", "floor"
STEPS = 200
DR_FIELDS = {"pair_friction", "pair_solref", "body_mass", "body_inertia",
             "actuator_gainprm", "actuator_biasprm"}


# ---------------------------------------------------------------------------- fixtures
FL = PUSHT_FLOOR
BLOCK_Z = 3  # pusht_floor's vertical slide


def floor_model(dt):
    return pt.make_model(dt, layout=FL)


@pytest.fixture(scope="module")
def task():
    return rd.load("tasks", "pusht_floor")


@pytest.fixture(scope="module")
def mj1():
    return floor_model(0.001)


@pytest.fixture(scope="module")
def mx1(mj1):
    return mjx.put_model(mj1)


def _gid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


def _rollout(mx, qpos, qvel, ctrls):
    d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)

    def step(d, u):
        d = mjx.step(mx, d.replace(ctrl=u))
        # the contacts of d were detected at the pre-step state
        return d, (d.qpos, d.qvel, d._impl.contact.dist, d._impl.contact.geom)

    return jax.lax.scan(step, d, ctrls)[1]


@pytest.fixture(scope="module")
def mjx_rollout():
    """``(mx, qpos, qvel, ctrls (STEPS, 2)) -> qpos, qvel, contact dist, geoms`` per step."""
    return jax.jit(_rollout)


def committed(theta):
    """theta as committed device arrays, like ``mjx.put_model``'s.

    jax 0.10 keys its compile cache on argument committedness: a model mixing committed
    leaves (put_model) with uncommitted ones (jnp.asarray) recompiles (~20 s) though it does
    not retrace.
    """
    dev = jax.devices()[0]
    return {k: jax.device_put(jnp.asarray(v, jnp.float32), dev) for k, v in theta.items()}


def c_rollout(m, qpos, qvel, ctrls):
    """MuJoCo C: qpos/qvel after each step and whether pusher contacts were active."""
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    pid = _gid(m, PUSHER)
    qs, vs, touch = [], [], []
    for u in ctrls:
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        qs.append(d.qpos.copy())
        vs.append(d.qvel.copy())
        touch.append(any(pid in d.contact.geom[i] and d.contact.dist[i] < 0
                         for i in range(d.ncon)))
    return np.array(qs), np.array(vs), np.array(touch)


def push_script(n=STEPS):
    ctrls = np.zeros((n, 2))
    ctrls[:, 0] = 0.4
    ctrls[n // 2:, 1] = 0.1
    return ctrls


PUSH_QPOS = np.array([0.0, 0.0, 0.0, 0.0, -0.06, -0.03])  # pusher aimed at the stem, off-centre


def both(mj, mx, rollout, qpos, qvel, ctrls):
    cq, cv, ctouch = c_rollout(mj, qpos, qvel, ctrls)
    jq, jv, jdist, _ = rollout(mx, jnp.asarray(qpos, jnp.float32),
                               jnp.asarray(qvel, jnp.float32), jnp.asarray(ctrls, jnp.float32))
    return cq, cv, ctouch, np.asarray(jq), np.asarray(jv), np.asarray(jdist)


# ------------------------------------------------------------------------------- model
def test_model_layout_and_options(task):
    m = task.make_model(0.004)
    assert isinstance(m, mujoco.MjModel) and m.opt.timestep == pytest.approx(0.004)
    assert task.make_model(0.004) is not m  # fresh model every call
    assert (m.nq, m.nv, m.nu) == (FL.nq, FL.nq, FL.nu) == (6, 6, 2)
    assert m.opt.iterations == 6
    for i, name in enumerate(FL.joints):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.jnt_qposadr[j] == i and m.jnt_dofadr[j] == i
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    # contacts pruned: no geom collides by contype, only the declared pairs
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_PAIR, i) for i in range(m.npair)]
    assert names == ["bar_floor", "stem_floor", "bar_pusher", "stem_pusher"]
    assert list(m.pair_dim) == [3, 3, 1, 1]
    # velocity servos: force = kv (u - v)
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 10.0)
    np.testing.assert_allclose(m.actuator_biasprm[:, :3], [[0, 0, -10.0]] * 2)
    assert m.actuator_ctrllimited.all()
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-1, 1], [-1, 1]])
    # T: bar 0.2 x 0.05, stem 0.05 x 0.15; origin at its area centroid
    block = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "block")
    assert m.body_mass[block] == pytest.approx(0.175)
    np.testing.assert_allclose(m.body_ipos[block], 0.0, atol=1e-6)
    assert task.render_camera is not None
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, task.render_camera) >= 0
    with pytest.raises(ValueError):
        floor_model(0.0)


def test_plugin_config(task):
    assert task.name == "pusht_floor" and task.default_sampler == "pusht_floor"
    assert {k: float(v) for k, v in task.params.items()} == pytest.approx(
        {"w_p": 2.0, "w_q": 1.0, "w_c": 0.01, "w_v": 0.01, "w_terminal": 1.0})
    assert all(v.dtype == jnp.float32 for v in task.params.values())
    t = rd.load("tasks", "pusht_floor", w_p=3.0, position_tolerance=0.05)
    assert float(t.params["w_p"]) == 3.0
    assert bool(t.goal_reached({"position": jnp.array(0.04), "orientation": jnp.array(0.0)}))
    for bad in ({"w_p": -1.0}, {"position_tolerance": 0.0}, {"nope": 1}):
        with pytest.raises(rd.ConfigError):
            rd.load("tasks", "pusht_floor", **bad)
    with pytest.raises(rd.ConfigError, match="collision-free"):
        rd.load("tasks", "pusht_floor", block_position_range=0.0, pusher_position_range=0.005)


# ------------------------------------------------------------------------------- costs
def _state(bx=0.0, by=0.0, yaw=0.0, px=0.0, py=0.0, pvx=0.0, pvy=0.0):
    qpos = jnp.array([bx, by, yaw, 0.0, px, py], jnp.float32)
    qvel = jnp.array([0.3, -0.2, 0.5, 0.1, pvx, pvy], jnp.float32)  # block vel is not costed
    return qpos, qvel


def test_running_cost_hand_values(task):
    p, ctrl = task.params, jnp.array([0.7, -0.3])
    q, v = _state(0.1, -0.2, 0.5, 0.3, 0.1, 0.4, -0.3)
    expect = (2.0 * (0.01 + 0.04) + 1.0 * 0.25 + 0.01 * (0.2**2 + 0.3**2)
              + 0.01 * (0.16 + 0.09))
    assert float(task.running_cost(q, v, ctrl, p)) == pytest.approx(expect, rel=1e-5)
    assert float(task.running_cost(*_state(), ctrl, p)) == 0.0
    # wrapping: pi - 0.1 and -pi + 0.1 are both (pi - 0.1) from the goal; 2 pi - 0.1 is 0.1
    for yaw, err in [(math.pi - 0.1, math.pi - 0.1), (-math.pi + 0.1, math.pi - 0.1),
                     (2 * math.pi - 0.1, 0.1), (-2 * math.pi + 0.1, 0.1),
                     (3 * math.pi, math.pi), (-7.0, 7.0 - 2 * math.pi)]:
        q, v = _state(yaw=yaw)
        assert float(task.running_cost(q, v, ctrl, p)) == pytest.approx(err**2, rel=1e-4)
        assert float(task.terminal_cost(q, v, p)) == pytest.approx(err**2, rel=1e-4)
        assert float(task.errors(q, v)["orientation"]) == pytest.approx(err, rel=1e-4)
    q, v = _state(0.03, -0.04, 0.2, 0.5, 0.5, 1.0, 1.0)
    assert float(task.terminal_cost(q, v, p)) == pytest.approx(
        2.0 * 0.0025 + 0.04, rel=1e-5)
    assert float(task.terminal_cost(q, v, {**p, "w_terminal": jnp.float32(3.0)})) == (
        pytest.approx(3 * (2.0 * 0.0025 + 0.04), rel=1e-5))
    e = task.errors(q, v)
    assert float(e["position"]) == pytest.approx(0.05, rel=1e-5)
    assert float(e["orientation"]) == pytest.approx(0.2, rel=1e-5)
    assert not bool(task.goal_reached(e))
    assert bool(task.goal_reached(task.errors(*_state(0.01, 0.01, -0.09))))
    assert not bool(task.goal_reached(task.errors(*_state(0.01, 0.01, 0.11))))


def test_cost_params_are_traced(task):
    traces = []

    def f(q, v, u, params):
        traces.append(1)
        return task.running_cost(q, v, u, params) + task.terminal_cost(q, v, params)

    jf = jax.jit(f)
    q, v = _state(0.1, 0.0, 1.0, 0.2, 0.0, 0.5, 0.0)
    u = jnp.zeros(2)
    a = float(jf(q, v, u, task.params))
    p2 = {**task.params, "w_p": jnp.float32(10.0), "w_v": jnp.float32(0.0)}
    b = float(jf(q, v, u, p2))
    assert len(traces) == 1 and a != b
    assert b == pytest.approx(10 * 0.01 + 1.0 + 0.01 * 0.01 + 1.0 * (10 * 0.01 + 1.0), rel=1e-5)
    g = jax.grad(lambda p: task.running_cost(q, v, u, p))(task.params)
    assert float(g["w_q"]) == pytest.approx(1.0, rel=1e-5)


@settings(max_examples=60, deadline=None)
@given(st.floats(-50.0, 50.0, allow_nan=False))
def test_wrap_angle_range(a):
    w = float(wrap_angle(jnp.float32(a)))
    assert -math.pi - 1e-5 < w <= math.pi + 1e-5
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-4)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-4)


# ------------------------------------------------------------------------ initial state
def test_initial_states_collision_free(task, mj1):
    keys = jax.random.split(jax.random.key(7), 400)
    qpos, qvel = jax.jit(jax.vmap(task.initial_state))(keys)
    qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel)
    assert qpos.shape == (400, 6) and qvel.shape == (400, 6)
    assert (qvel == 0).all() and (qpos[:, BLOCK_Z] == 0).all()
    assert (np.abs(qpos[:, [0, 1, 4, 5]]) <= 0.1).all()
    assert (np.abs(qpos[:, 2]) <= math.pi).all()
    assert qpos[:, 2].min() < -2.5 and qpos[:, 2].max() > 2.5  # covers the yaw range
    assert len(np.unique(qpos[:, 0])) == 400
    geom = TGeometry.from_model(mj1)
    gap = np.asarray(geom.pusher_distance(qpos[:, :2], qpos[:, 2], qpos[:, 4:6]))
    assert (gap > 0.005).all()
    d = mujoco.MjData(mj1)
    pid, bars = _gid(mj1, PUSHER), (_gid(mj1, BAR), _gid(mj1, STEM))
    fromto = np.zeros(6)
    for i in range(len(qpos)):
        d.qpos[:] = qpos[i]
        mujoco.mj_forward(mj1, d)
        assert not any(pid in d.contact.geom[c] for c in range(d.ncon))
        dist = min(mujoco.mj_geomDistance(mj1, d, pid, b, 1.0, fromto) for b in bars)
        assert dist == pytest.approx(gap[i], abs=2e-4)  # analytic planar distance
    # the same key gives the same state, jitted or not
    q0, _ = task.initial_state(keys[3])
    np.testing.assert_allclose(np.asarray(q0), qpos[3], atol=1e-6)


def test_rejection_actually_rejects(task):
    """Pusher start positions inside the T are drawn often; none survives."""
    cfg = pt.PushTFloorConfig(block_position_range=0.0, block_yaw_range=0.0,
                              pusher_position_range=0.1)
    geom = TGeometry.from_model(floor_model(0.01))
    init = jax.jit(jax.vmap(pt.make_initial_state(cfg, geom, FL)))
    qpos, _ = init(jax.random.split(jax.random.key(0), 300))
    gap = np.asarray(geom.pusher_distance(qpos[:, :2], qpos[:, 2], qpos[:, 4:6]))
    assert (gap > cfg.clearance).all()
    # raw draws from the same box hit the T about a third of the time
    raw = np.random.default_rng(0).uniform(-0.1, 0.1, (2000, 2))
    raw_gap = np.asarray(geom.pusher_distance(np.zeros((2000, 2)), np.zeros(2000), raw))
    assert 0.2 < np.mean(raw_gap <= cfg.clearance) < 0.7


# -------------------------------------------------------------------------- DR sampler
@pytest.fixture(scope="module")
def theta(mx1):
    s = rd.load("samplers", "pusht_floor")
    th = jax.jit(s.sample, static_argnums=2)(jax.random.key(0), mx1, 2000)
    return {k: np.asarray(v) for k, v in th.items()}


def _uniform_ok(x, lo, hi):
    x = np.ravel(x)
    assert x.min() >= lo and x.max() <= hi
    w = hi - lo
    assert np.mean(x) == pytest.approx((lo + hi) / 2, abs=0.03 * w)
    q = np.quantile(x, [0.1, 0.25, 0.5, 0.75, 0.9])
    np.testing.assert_allclose(q, lo + w * np.array([0.1, 0.25, 0.5, 0.75, 0.9]),
                               atol=0.04 * w)


def test_pusht_sampler_ranges(theta, mj1):
    assert set(theta) == DR_FIELDS
    for k, v in theta.items():
        assert v.shape == (2000, *getattr(mj1, k).shape), k
    f = theta["pair_friction"]
    _uniform_ok(f[:, :2, 0], 0.5, 1.5)
    np.testing.assert_array_equal(f[:, :2, 1], f[:, :2, 0])  # isotropic
    assert abs(np.corrcoef(f[:, 0, 0], f[:, 1, 0])[0, 1]) < 0.1  # one lambda per floor pair
    np.testing.assert_allclose(f[:, :2, 2:], np.broadcast_to(mj1.pair_friction[:2, 2:],
                                                             (2000, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(f[:, 2:], np.broadcast_to(mj1.pair_friction[2:], (2000, 2, 5)),
                               rtol=1e-6)
    s = theta["pair_solref"]
    _uniform_ok(s[:, :, 0], 0.01, 0.03)
    np.testing.assert_allclose(s[:, :, 1], 1.0)
    scale = theta["body_mass"][:, 1:] / mj1.body_mass[1:]
    _uniform_ok(scale, 0.8, 1.2)
    assert (theta["body_mass"][:, 0] == 0).all() and (theta["body_inertia"][:, 0] == 0).all()
    np.testing.assert_allclose(theta["body_inertia"][:, 1:] / mj1.body_inertia[1:],
                               np.repeat(scale[:, :, None], 3, axis=2), rtol=1e-5)
    g, b = theta["actuator_gainprm"], theta["actuator_biasprm"]
    _uniform_ok(g[:, :, 0] / 10.0, 0.8, 1.2)
    assert abs(np.corrcoef(g[:, 0, 0], g[:, 1, 0])[0, 1]) < 0.1  # per actuator
    np.testing.assert_allclose(b[:, :, 2], -g[:, :, 0], rtol=1e-6)
    np.testing.assert_allclose(g[:, :, 1:], 0.0)
    np.testing.assert_allclose(b[:, :, [0, 1, *range(3, 10)]], 0.0)


def test_sampler_theta_fits_batch_model(theta, mx1):
    small = {k: jnp.asarray(v[:4]) for k, v in theta.items()}
    batched, in_axes = batch_model(mx1, small)
    assert batched.pair_friction.shape == (4, 4, 5) and in_axes.pair_friction == 0
    assert in_axes.geom_friction is None


def test_sampler_deterministic_and_describe(mx1):
    s = rd.load("samplers", "pusht_floor")
    a = s.sample(jax.random.key(3), mx1, 5)
    b = s.sample(jax.random.key(3), mx1, 5)
    c = s.sample(jax.random.key(4), mx1, 5)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    assert not np.array_equal(np.asarray(a["pair_friction"]), np.asarray(c["pair_friction"]))
    text = s.describe()
    for word in ("pair_friction", "U(0.5, 1.5)", "U(0.01, 0.03)", "body_inertia",
                 "actuator_biasprm"):
        assert word in text
    assert "no randomization" in rd.load("samplers", "uniform").describe()
    assert rd.load("samplers", "uniform").sample(jax.random.key(0), mx1, 3) == {}


def test_declarative_override_from_toml(mx1, mj1):
    cfg = tomllib.loads("""
        [[rules]]
        field = "pair_friction"
        rows = ["bar_floor", "stem_floor"]
        cols = [0, 1]
        low = 0.2
        high = 0.3
        per = "field"

        [[rules]]
        field = "actuator_gainprm"
        cols = [0]
        mode = "scale"
        low = 0.5
        high = 0.6
        also_scale = [{ field = "actuator_biasprm", cols = [2] }]
    """)
    s = rd.load("samplers", "pusht_floor", **cfg)  # same schema as uniform, defaults replaced
    th = {k: np.asarray(v) for k, v in s.sample(jax.random.key(1), mx1, 500).items()}
    assert set(th) == {"pair_friction", "actuator_gainprm", "actuator_biasprm"}
    f = th["pair_friction"][:, :2, :2]
    assert f.min() >= 0.2 and f.max() <= 0.3
    np.testing.assert_array_equal(f, np.broadcast_to(f[:, :1, :1], f.shape))  # one per domain
    k = th["actuator_gainprm"][:, :, 0] / 10.0
    assert k.min() >= 0.5 and k.max() <= 0.6
    np.testing.assert_allclose(th["actuator_biasprm"][:, :, 2], -10.0 * k, rtol=1e-6)
    u = rd.load("samplers", "uniform", **cfg)
    assert set(u.sample(jax.random.key(1), mx1, 2)) == set(th)


# ---------------------------------------------------------------------- physics: MJX vs C
@pytest.mark.parametrize("dt", [0.001, 0.01])
def test_mjx_matches_mujoco_scripted_push(dt, mjx_rollout):
    mj = floor_model(dt)
    mx = mjx.put_model(mj)
    ctrls = push_script()
    cq, _, ctouch, jq, _, jdist = both(mj, mx, mjx_rollout, PUSH_QPOS, np.zeros(6), ctrls)
    moved = np.linalg.norm(cq[-1, :2])
    assert moved > 0.02  # the pusher really pushed the block (sphere-box contact works)
    np.testing.assert_allclose(jq[-1, :2], cq[-1, :2], atol=2e-3)
    assert abs(jq[-1, 2] - cq[-1, 2]) < 2e-2
    assert np.abs(jq[:, :2] - cq[:, :2]).max() < 2e-3
    # the block stays on the floor (the two foot-plane contacts carry it)
    assert np.abs(cq[:, BLOCK_Z]).max() < 5e-3 and np.abs(jq[:, BLOCK_Z]).max() < 5e-3
    # MJX's contact slots are exactly the declared pairs; pusher contact seen as in C
    pusher_touch = (jdist[:, :2] < 0).any(axis=1)
    sure = np.abs(jdist[:, :2]).min(axis=1) > 1e-5
    assert pusher_touch.sum() > 20
    np.testing.assert_array_equal(pusher_touch[sure], ctouch[sure])


def test_mjx_contact_slots(mx1, mj1, mjx_rollout):
    groups = {}
    out = mjx_rollout(mx1, jnp.asarray(PUSH_QPOS, jnp.float32), jnp.zeros(6),
                      jnp.zeros((STEPS, 2)))
    for g1, g2 in np.asarray(out[3][-1]):
        key = tuple(sorted((int(g1), int(g2))))
        groups[key] = groups.get(key, 0) + 1
    f, b, s, p = (_gid(mj1, n) for n in (FLOOR, BAR, STEM, PUSHER))
    bf, sf = _gid(mj1, "bar_foot"), _gid(mj1, "stem_foot")
    # one sphere-plane contact per floor foot; sphere-box: 1 per box
    assert groups == {tuple(sorted((f, bf))): 1, tuple(sorted((f, sf))): 1,
                      tuple(sorted((p, b))): 1, tuple(sorted((p, s))): 1}


def _slide(mj, mx, rollout, mu):
    """Block launched at 0.5 m/s along x, pusher far away, floor friction mu."""
    th = {"pair_friction": np.array(mj.pair_friction)}
    th["pair_friction"][:2, :2] = mu
    mjm = apply_to_mjmodel(floor_model(mj.opt.timestep), th)
    mxm = apply_theta(mx, committed(th))
    qpos = np.array([0.0, 0.0, 0.0, 0.0, -0.3, 0.3])
    qvel = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    cq, cv, _, jq, jv, _ = both(mjm, mxm, rollout, qpos, qvel, np.zeros((STEPS, 2)))
    return cq, cv, jq, jv


def test_floor_friction_decelerates_block(mj1, mx1, mjx_rollout):
    stops = {}
    for mu in (0.5, 1.5):
        cq, cv, jq, jv = _slide(mj1, mx1, mjx_rollout, mu)
        for q, v in ((cq, cv), (jq, jv)):
            assert np.abs(v[-1, 0]) < 0.01  # stopped within 0.2 s
            assert (np.diff(v[:, 0]) < 1e-4).all()  # monotone deceleration
            coulomb = 0.5**2 / (2 * mu * 9.81)
            assert q[-1, 0] == pytest.approx(coulomb, rel=0.35)
            assert abs(q[-1, 2]) < 0.01  # no spurious spin
        np.testing.assert_allclose(jq[:, 0], cq[:, 0], atol=2e-4)
        stops[mu] = cq[-1, 0]
    assert stops[0.5] > 2.0 * stops[1.5]


def test_planar_joints_alone_give_no_floor_friction():
    """Why ``block_z`` exists: without it the floor contacts carry no normal force."""
    xml = pt.model_xml(FL).replace(
        '<joint name="block_z" type="slide" axis="0 0 1"/>', "")
    m = mujoco.MjModel.from_xml_string(xml)
    m.opt.timestep = 0.001
    assert m.nq == 5
    d = mujoco.MjData(m)
    d.qpos[:] = [0.0, 0.0, 0.0, -0.3, 0.3]
    d.qvel[0] = 0.5
    for _ in range(100):
        mujoco.mj_step(m, d)
    assert d.ncon == 2  # the floor contacts exist (one per foot) ...
    assert d.qvel[0] == pytest.approx(0.5, abs=1e-6)  # ... but do not slow the block


def test_dr_fields_change_mjx_dynamics(mj1, mx1, mjx_rollout):
    """Each randomized field acts in MJX, and MJX with theta agrees with C with theta."""
    ctrls = push_script()
    _, _, _, jq0, _, _ = both(mj1, mx1, mjx_rollout, PUSH_QPOS, np.zeros(6), ctrls)
    f = np.array(mj1.pair_friction)
    f[:2, :2] = 0.5
    sr = np.array(mj1.pair_solref)
    sr[:, 0] = 0.03
    g, b = np.array(mj1.actuator_gainprm), np.array(mj1.actuator_biasprm)
    g[:, 0] *= 0.8
    b[:, 2] *= 0.8
    cases = {
        "friction": {"pair_friction": f},
        "solref": {"pair_solref": sr},
        "mass": {"body_mass": mj1.body_mass * 1.2, "body_inertia": mj1.body_inertia * 1.2},
        "kv": {"actuator_gainprm": g, "actuator_biasprm": b},
    }
    for name, th in cases.items():
        mjm = apply_to_mjmodel(floor_model(0.001), th)
        cq, _, _, jq, _, _ = both(mjm, apply_theta(mx1, committed(th)), mjx_rollout, PUSH_QPOS,
                                  np.zeros(6), ctrls)
        effect = np.abs(jq[-1, :3] - jq0[-1, :3]).max()
        gap = np.abs(jq[-1, :3] - cq[-1, :3]).max()
        assert effect > 1e-3, name
        assert gap < 0.1 * effect, (name, effect, gap)


def test_sampled_domain_mjx_vs_c(theta, mx1, mjx_rollout):
    one = select({k: jnp.asarray(v) for k, v in theta.items()}, 5)
    mjm = apply_to_mjmodel(floor_model(0.001), one)
    cq, _, _, jq, _, _ = both(mjm, apply_theta(mx1, committed(one)), mjx_rollout, PUSH_QPOS,
                              np.zeros(6), push_script())
    assert np.linalg.norm(cq[-1, :2]) > 0.01
    np.testing.assert_allclose(jq[-1, :2], cq[-1, :2], atol=2e-3)


# ------------------------------------------------------------- the paper's model: pusht
CONTACT_GEOMS = ("floor", "stem", "bar", "pusher")


@pytest.fixture(scope="module")
def paper_task():
    return rd.load("tasks", "pusht")


@pytest.fixture(scope="module")
def paper_mj(paper_task):
    return paper_task.make_model(0.01)


def test_paper_model_facts(paper_task, paper_mj):
    m = paper_mj
    assert paper_task.name == "pusht" and paper_task.default_sampler == "pusht"
    assert (m.nq, m.nv, m.nu) == (pt.NQ, pt.NV, pt.NU) == (5, 5, 2)
    assert PUSHT.joints == pt.JOINTS
    for i, name in enumerate(PUSHT.joints):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.jnt_qposadr[j] == i and m.jnt_dofadr[j] == i
    # options: 10 ms, Newton with 1 iteration and 4 line-search iterations, default
    # integrator (Euler) and cone (pyramidal)
    o = m.opt
    assert o.timestep == pytest.approx(0.01) and o.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert (o.iterations, o.ls_iterations) == (1, 4)
    assert o.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert o.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    # T of two boxes in the block frame; block origin = stem centre at z = 0.0095
    g = {n: _gid(m, n) for n in (*CONTACT_GEOMS, "goal_stem", "goal_bar")}
    np.testing.assert_allclose(m.geom_size[g["stem"]], [0.01, 0.04, 0.01])
    np.testing.assert_allclose(m.geom_pos[g["stem"]], 0.0)
    np.testing.assert_allclose(m.geom_size[g["bar"]], [0.03, 0.01, 0.01])
    np.testing.assert_allclose(m.geom_pos[g["bar"]], [0.0, 0.03, 0.0])
    block = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "block")
    pusher = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pusher")
    np.testing.assert_allclose(m.body_pos[block], [0.0, 0.0, 0.0095])
    np.testing.assert_allclose(m.body_pos[pusher], [0.0, 0.0, 0.011])
    assert m.geom_type[g["pusher"]] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert m.geom_size[g["pusher"], 0] == pytest.approx(0.01)
    # contacts by default contype / conaffinity, parameters from the geom defaults
    assert m.npair == 0
    for n in CONTACT_GEOMS:
        i = g[n]
        assert (m.geom_contype[i], m.geom_conaffinity[i]) == (1, 1), n
        np.testing.assert_allclose(m.geom_friction[i, 0], 1.0)
        np.testing.assert_allclose(m.geom_solref[i], [0.02, 1.0])
        np.testing.assert_allclose(m.geom_solimp[i, :3], [0.0, 0.95, 0.005])
    for n in ("goal_stem", "goal_bar"):  # visual only
        assert m.geom_contype[g[n]] == 0 and m.geom_conaffinity[g[n]] == 0
    # velocity actuators kv = 0.1, |u| <= 1
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 0.1)
    np.testing.assert_allclose(m.actuator_biasprm[:, :3], [[0, 0, -0.1]] * 2)
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-1, 1], [-1, 1]])
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, paper_task.render_camera) >= 0
    assert m.vis.quality.shadowsize == 1024 and m.vis.quality.offsamples == 0


def test_paper_solver_iterations_option():
    assert rd.load("tasks", "pusht", solver_iterations=10).make_model(0.001).opt.iterations == 10
    assert rd.load("tasks", "pusht_floor").make_model(0.01).opt.iterations == 6
    with pytest.raises(rd.ConfigError, match="solver_iterations"):
        rd.load("tasks", "pusht", solver_iterations=0)


def test_paper_costs_read_the_five_dof_layout(paper_task):
    assert pt.W_TERMINAL_PUSHT == 100.0  # 1 / dt: the paper's dt-weighted running costs
    p = paper_task.params
    assert {k: float(v) for k, v in p.items()} == pytest.approx(
        {"w_p": 2.0, "w_q": 1.0, "w_c": 0.01, "w_v": 0.01, "w_terminal": pt.W_TERMINAL_PUSHT})
    q = jnp.array([0.03, -0.04, 0.2, 0.1, 0.2], jnp.float32)  # block x, y, yaw, pusher x, y
    v = jnp.array([0.5, 0.5, 0.5, 0.3, -0.4], jnp.float32)
    expect = 2.0 * 0.0025 + 0.04 + 0.01 * (0.07**2 + 0.24**2) + 0.01 * 0.25
    assert float(paper_task.running_cost(q, v, jnp.zeros(2), p)) == pytest.approx(expect,
                                                                                   rel=1e-5)
    e = paper_task.errors(q, v)
    assert float(e["position"]) == pytest.approx(0.05, rel=1e-5)  # stem centre to goal
    assert float(e["orientation"]) == pytest.approx(0.2, rel=1e-5)
    assert float(paper_task.terminal_cost(q, v, p)) == pytest.approx(
        pt.W_TERMINAL_PUSHT * (2.0 * 0.0025 + 0.04), rel=1e-5)


def test_paper_initial_states_collision_free(paper_task, paper_mj):
    keys = jax.random.split(jax.random.key(11), 300)
    qpos, qvel = jax.jit(jax.vmap(paper_task.initial_state))(keys)
    qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel)
    assert qpos.shape == (300, 5) and (qvel == 0).all()
    assert (np.abs(qpos[:, [0, 1, 3, 4]]) <= 0.1).all() and (np.abs(qpos[:, 2]) <= math.pi).all()
    m = paper_mj
    d = mujoco.MjData(m)
    pid, boxes = _gid(m, PUSHER), (_gid(m, BAR), _gid(m, STEM))
    geom = TGeometry.from_model(m)
    gap = np.asarray(geom.pusher_distance(qpos[:, :2], qpos[:, 2], qpos[:, 3:5]))
    assert (gap > 0.005).all()
    fromto = np.zeros(6)
    for i in range(len(qpos)):
        d.qpos[:] = qpos[i]
        mujoco.mj_forward(m, d)
        assert not any(pid in d.contact.geom[c] for c in range(d.ncon))
        dist = min(mujoco.mj_geomDistance(m, d, pid, b, 1.0, fromto) for b in boxes)
        assert dist == pytest.approx(gap[i], abs=2e-4)  # analytic planar distance
    # raw pusher draws hit the small T (inflated by r + clearance) less often than the big one
    raw = np.random.default_rng(0).uniform(-0.1, 0.1, (4000, 2))
    raw_gap = np.asarray(geom.pusher_distance(np.zeros((4000, 2)), np.zeros(4000), raw))
    assert 0.1 < np.mean(raw_gap <= 0.005) < 0.25  # 17.5 %


@pytest.fixture(scope="module")
def paper_theta(paper_mj):
    s = rd.load("samplers", "pusht")
    th = s.sample(jax.random.key(0), paper_mj, 2000)
    return {k: np.asarray(v) for k, v in th.items()}


def test_paper_sampler_ranges(paper_theta, paper_mj):
    m = paper_mj
    assert set(paper_theta) == {"geom_friction", "geom_solref", "body_mass", "body_inertia",
                                "actuator_gainprm", "actuator_biasprm"}
    rows = [_gid(m, n) for n in CONTACT_GEOMS]
    others = [i for i in range(m.ngeom) if i not in rows]
    f, s = paper_theta["geom_friction"], paper_theta["geom_solref"]
    _uniform_ok(f[:, rows, 0], 0.5, 1.5)
    _uniform_ok(s[:, rows, 0], 0.01, 0.03)
    assert abs(np.corrcoef(f[:, rows[1], 0], f[:, rows[3], 0])[0, 1]) < 0.1  # per geom
    np.testing.assert_allclose(f[:, :, 1:], np.broadcast_to(m.geom_friction[:, 1:],
                                                            (2000, m.ngeom, 2)), rtol=1e-6)
    np.testing.assert_allclose(f[:, others], np.broadcast_to(m.geom_friction[others],
                                                             (2000, len(others), 3)))
    np.testing.assert_allclose(s[:, :, 1], 1.0)
    scale = paper_theta["body_mass"][:, 1:] / m.body_mass[1:]
    _uniform_ok(scale, 0.8, 1.2)
    np.testing.assert_allclose(paper_theta["body_inertia"][:, 1:] / m.body_inertia[1:],
                               np.repeat(scale[:, :, None], 3, axis=2), rtol=1e-5)
    g, b = paper_theta["actuator_gainprm"], paper_theta["actuator_biasprm"]
    _uniform_ok(g[:, :, 0] / 0.1, 0.8, 1.2)
    np.testing.assert_allclose(b[:, :, 2], -g[:, :, 0], rtol=1e-6)
    text = rd.load("samplers", "pusht").describe()
    assert "max" in text and "geom_friction" in text


def test_paper_sampled_geoms_set_the_contacts_as_documented(paper_theta, paper_mj):
    """A contact's sliding friction is the max of its geoms', its solref their mean."""
    m = apply_to_mjmodel(pt.make_model(0.01), select(
        {k: jnp.asarray(v) for k, v in paper_theta.items()}, 7))
    f, s = m.geom_friction[:, 0], m.geom_solref[:, 0]
    d = mujoco.MjData(m)
    d.qpos[:] = [0.0, 0.0, 0.0, 0.0, -0.0495]  # pusher touching the stem's bottom face
    mujoco.mj_forward(m, d)
    seen = set()
    for c in (d.contact[i] for i in range(d.ncon)):
        g1, g2 = (int(x) for x in c.geom)
        assert c.friction[0] == pytest.approx(max(f[g1], f[g2]), rel=1e-6)
        assert c.solref[0] == pytest.approx(0.5 * (s[g1] + s[g2]), rel=1e-6)
        seen.add(frozenset((g1, g2)))
    assert frozenset((_gid(m, PUSHER), _gid(m, STEM))) in seen
    assert frozenset((_gid(m, FLOOR), _gid(m, BAR))) in seen


def test_paper_scripted_push_moves_the_block_in_the_plane(paper_mj):
    """MuJoCo C at the paper's settings (10 ms, 1 iteration): the pusher pushes the T."""
    ctrls = np.zeros((150, 2))
    ctrls[:, 1] = 0.2
    q0 = np.array([0.0, 0.0, 0.0, 0.005, -0.06])  # below the stem, slightly off-centre
    cq, cv, touch = c_rollout(paper_mj, q0, np.zeros(5), ctrls)
    assert touch.sum() > 50
    assert 0.05 < cq[-1, 1] < 0.3 and abs(cq[-1, 0]) < 0.05  # pushed along +y
    assert np.all(np.isfinite(cq)) and np.abs(cv[-1, 3:]).max() < 1.0


# ---------------------------------------------------------------------------- presets
def test_paper_presets_run_the_two_models(cli_main):
    from riskdr_core.experiment import grid
    paper, floor = grid.load_preset("paper"), grid.load_preset("paper-floor")
    assert paper.base.task.name == "pusht" and floor.base.task.name == "pusht_floor"
    assert grid.load_preset("quick").base.task.name == "pusht"
    a, b = grid.expand(paper), grid.expand(floor)
    assert len(a) == len(b) == 15
    for x, y in zip(a, b, strict=True):  # the same study, only the task differs
        cx, cy = x.config.model_dump(), y.config.model_dump()
        assert cx.pop("task") != cy.pop("task") and cx == cy
    code, _, err = cli_main(["study", "--preset", "paper", "--set", "task.name=nosuch"])
    assert code == 2 and "nosuch" in err and len(err.strip().splitlines()) == 1
