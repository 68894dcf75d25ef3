"""The pivot and cube_rotate tasks: their models, goals and target encoding, on real physics."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskdr_core import load


@pytest.fixture(scope="module")
def pivot():
    return load("tasks", "pivot")


@pytest.fixture(scope="module")
def cube():
    return load("tasks", "cube_rotate")


def test_pivot_goal_is_the_rest_pose_after_a_scripted_push(pivot):
    """Pushing the box's upper left to the right tips it onto the step, into the goal."""
    from riskdr_pivot.task import GOAL_CENTER, box_center

    m = pivot.make_model(0.01)
    d = mujoco.MjData(m)
    d.qpos[:] = [-0.05, 0.0, 0.0, -0.11, 0.055]
    start = pivot.errors(jnp.asarray(d.qpos), None)
    assert not bool(pivot.goal_reached(start))
    for t in range(250):
        d.ctrl[:] = [0.2, 0.0] if t < 150 else [-0.2, 0.0]  # push, then back off
        mujoco.mj_step(m, d)
    errs = pivot.errors(jnp.asarray(d.qpos), None)
    assert bool(pivot.goal_reached(errs))
    np.testing.assert_allclose(np.asarray(box_center(jnp.asarray(d.qpos))), GOAL_CENTER,
                               atol=5e-3)
    assert abs(d.qvel[2]) < 1e-3  # at rest on the step


def test_pivot_sampler_draws_floor_and_step_friction_separately(pivot):
    from riskdr_pivot.sampler import FLOOR_PAIRS, STEP_PAIRS

    m = pivot.make_model(0.01)
    sampler = load("samplers", "pivot")
    theta = jax.jit(lambda k: sampler.sample(k, m, 64))(jax.random.PRNGKey(0))
    f = np.asarray(theta["pair_friction"])
    rows = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_PAIR, n) for n in
            (*FLOOR_PAIRS, *STEP_PAIRS)}
    floor = f[:, [rows[n] for n in FLOOR_PAIRS], 0]
    step = f[:, [rows[n] for n in STEP_PAIRS], 0]
    assert np.all(floor == floor[:, :1]) and np.all(step == step[:, :1])  # one draw each
    assert np.all((floor >= 0.5) & (floor <= 1.5)) and np.all((step >= 0.5) & (step <= 1.5))
    assert abs(np.corrcoef(floor[:, 0], step[:, 0])[0, 1]) < 0.4  # independent draws
    mass = np.asarray(theta["body_mass"])
    box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box")
    ratio = mass[:, box] / m.body_mass[box]
    np.testing.assert_allclose(np.asarray(theta["body_inertia"])[:, box] / m.body_inertia[box],
                               np.repeat(ratio[:, None], 3, 1), rtol=1e-5)


def test_cube_target_is_constant_under_any_controls(cube):
    """Nothing acts on the ghost's ball joint: the target stays put through contacts."""
    m = cube.make_model(0.01)
    d = mujoco.MjData(m)
    q, v = cube.initial_state(jax.random.PRNGKey(4))
    d.qpos[:], d.qvel[:] = np.asarray(q), np.asarray(v)
    target = d.qpos[13:17].copy()
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange.T
    for t in range(150):
        if t % 15 == 0:
            d.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(d.qpos[13:17], target, atol=1e-9)
    assert np.all(d.qvel[12:15] == 0.0)
    assert np.linalg.norm(d.qpos[:2]) > 1e-4  # the fingers did move the cube


def test_cube_initial_states_draw_targets_in_range(cube):
    from riskdr_cube_rotate.task import HALF, fingertips, quat_angle

    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(64))
    q, _ = jax.jit(jax.vmap(cube.initial_state))(keys)
    ang = np.asarray(jax.jit(quat_angle)(q[:, 3:7], q[:, 13:17]))
    assert np.all((ang >= math.pi / 4 - 1e-4) & (ang <= math.pi / 2 + 1e-4))
    tips = np.asarray(jax.jit(jax.vmap(fingertips))(q))
    clear = np.linalg.norm(tips - np.asarray(q)[:, None, :2], axis=-1)
    assert np.all(clear > HALF * math.sqrt(2) + 0.008)  # no fingertip touches in any yaw
    # six faces up: world up, in the cube's frame (R^T e_z), is each of the six face normals
    q = np.asarray(q, np.float64)
    w, x, y, z = (q[:, 3 + i] for i in range(4))
    up = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)
    faces = {tuple(np.round(u).astype(int)) for u in up}
    assert len(faces) == 6


def test_cube_drop_test(cube):
    from riskdr_cube_rotate.task import make_dropped

    dropped = make_dropped(0.05)
    assert bool(dropped({"position": jnp.asarray(0.06), "orientation": jnp.asarray(0.0)}))
    assert not bool(dropped({"position": jnp.asarray(0.01), "orientation": jnp.asarray(3.0)}))
    assert not bool(cube.goal_reached({"position": jnp.asarray(0.06),
                                       "orientation": jnp.asarray(0.0)}))
    assert cube.failed is not None and bool(cube.failed({"position": jnp.asarray(0.06),
                                                          "orientation": jnp.asarray(0.0)}))


@pytest.mark.parametrize("drop_radius", [0.05, 1e-4])
def test_a_dropped_cube_fails_the_trial(drop_radius):
    """A real episode's metrics: the drop test fails the trial (never a success, no time to
    goal). The cube starts up to 5 mm off home, so a 0.1 mm drop radius always fails."""
    import riskdr_core as rd
    from riskdr_core.episode import metrics
    tol = min(0.02, drop_radius / 2)  # the drop radius must exceed the goal's tolerance
    cfg = rd.validate_run({"task": {"name": "cube_rotate",
                                    "config": {"drop_radius": drop_radius,
                                               "position_tolerance": tol}},
                           "backend": {"name": "mujoco"},
                           "planner": {"samples": 4, "horizon": 0.05, "knots": 2},
                           "episode": {"domains": 0, "seconds": 0.04}, "seed": 1})
    episode = rd.build_episode(cfg)
    result = episode.run(rd.seed_keys([1]), episode.planner.default_params())
    (m,) = metrics.trial_metrics(result, episode.planner.task, episode.spec.replan_period)
    drift = float(np.asarray(result.records.errors["position"]).max())
    assert m["failed"] is (drift > drop_radius) and m["diverged"] is False
    if m["failed"]:
        assert m["success"] is False and math.isnan(m["time_to_goal"])
        assert math.isfinite(m["time_avg_cost"])  # a failed trial keeps its costs


unit = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1)


@settings(max_examples=40, deadline=None)
@given(unit, unit, st.floats(-3.0, 3.0))
def test_quat_angle_is_a_rotation_metric(a, b, yaw):
    from riskdr_cube_rotate.task import quat_angle, quat_mul, yaw_quat

    a, b = jnp.asarray(a), jnp.asarray(b)
    a, b = a / jnp.linalg.norm(a), b / jnp.linalg.norm(b)
    assert float(quat_angle(a, a)) < 2e-3
    assert abs(float(quat_angle(a, b)) - float(quat_angle(b, a))) < 1e-5
    assert abs(float(quat_angle(a, -b)) - float(quat_angle(a, b))) < 1e-5  # q and -q
    # a yaw turn applied to a rotation moves it by |yaw|
    turned = quat_mul(yaw_quat(yaw), a)
    assert abs(float(quat_angle(a, turned)) - abs(yaw)) < 2e-3


@pytest.mark.parametrize("task", ["pivot", "cube_rotate"])
def test_task_presets_ship_through_the_entry_point_group(task):
    """Each package's *.toml files are presets (entry-point group riskdr.presets)."""
    from riskdr_core.experiment import grid
    assert {task, f"{task}-quick"} <= set(grid.preset_names())
    quick = grid.expand(grid.load_preset(f"{task}-quick"))
    assert {c.config.task.name for c in quick} == {task}
    assert {c.config.backend.name for c in quick} == {"mujoco"}
    cells = grid.expand(grid.load_preset(task))
    assert sorted({c.config.episode.domains for c in cells}) == [0, 4, 16, 64]
    risks = {(c.config.risk.name, c.config.risk.config.get("alpha")) for c in cells}
    assert risks == {("mean", None), ("max", None), ("min", None), ("cvar", 0.1),
                     ("cvar", 0.5)}
