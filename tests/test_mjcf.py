"""The ``mjcf`` task: kinematics, cost kinds, errors and regions, initial states, traced
params, the generic sampler, bad input (one line each) and the CLI on a run file."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mjcf_examples import EXAMPLES, task_config
from riskdr_mjcf.initial import contact_depths
from riskdr_mjcf.kinematics import Frame, Kinematics
from typer.testing import CliRunner

import riskdr_core as rd
from riskdr_core.cli.main import app
from riskdr_core.errors import RiskdrError

# ------------------------------------------------------------------------- kinematics
TREE = """
<mujoco><worldbody>
<body name="a" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 0.2">
  <joint name="h1" type="hinge" axis="0.3 1 0.2" pos="0.05 0 0.02" ref="0.3"/>
  <joint name="s1" type="slide" axis="1 0.5 0" ref="0.1"/>
  <geom size="0.1"/>
  <site name="sa" pos="0.1 -0.05 0.2" quat="0.7 0.7 0 0"/>
  <body name="b" pos="0.3 0 0.1" euler="0.2 0.4 0.1">
    <joint name="ball" type="ball" pos="0.02 0.03 0"/>
    <geom size="0.05"/>
    <site name="sb" pos="0 0.2 0"/>
  </body>
</body>
<body name="f" pos="1 0 0"><freejoint name="free"/><geom size="0.1"/>
  <body name="g" pos="0.1 0.2 0"><joint name="h2" axis="0 0 1"/><geom size="0.02"/>
    <site name="sg" pos="0.1 0 0"/></body>
</body>
</worldbody></mujoco>"""


def _random_state(m, rng):
    q = m.qpos0 + rng.normal(size=m.nq)
    for j in range(m.njnt):  # unit quaternions for ball and free joints
        a = m.jnt_qposadr[j] + (3 if m.jnt_type[j] == 0 else 0)
        if m.jnt_type[j] in (0, 1):
            q[a:a + 4] /= np.linalg.norm(q[a:a + 4])
    return q, rng.normal(size=m.nv)


def test_kinematics_match_mujoco_for_every_joint_type():
    """Poses and linear velocities of every body and site equal MuJoCo's (float64)."""
    with jax.enable_x64(True):
        m = mujoco.MjModel.from_xml_string(TREE)
        d = mujoco.MjData(m)
        kin = Kinematics(m)
        frames = ([Frame("body", i, "") for i in range(m.nbody)]
                  + [Frame("site", i, "") for i in range(m.nsite)])
        rng = np.random.default_rng(0)
        for _ in range(3):
            d.qpos[:], d.qvel[:] = _random_state(m, rng)
            mujoco.mj_forward(m, d)
            poses = kin.poses(jnp.asarray(d.qpos), frames)
            vels = kin.velocities(jnp.asarray(d.qpos), jnp.asarray(d.qvel), frames)
            for f in frames:
                jac = np.zeros((3, m.nv))
                if f.kind == "body":
                    want_p, want_q = d.xpos[f.id], d.xquat[f.id].copy()
                    mujoco.mj_jac(m, d, jac, None, d.xpos[f.id], f.id)
                else:
                    want_p, want_q = d.site_xpos[f.id], np.zeros(4)
                    mujoco.mju_mat2Quat(want_q, d.site_xmat[f.id])
                    mujoco.mj_jacSite(m, d, jac, None, f.id)
                p, q = (np.asarray(x) for x in poses[f])
                np.testing.assert_allclose(p, want_p, atol=1e-12)
                np.testing.assert_allclose(q * np.sign(q[0]), want_q * np.sign(want_q[0]),
                                           atol=1e-12)
                np.testing.assert_allclose(np.asarray(vels[f]), jac @ d.qvel, atol=1e-12)


# ------------------------------------------------------------------------- the tasks
@pytest.fixture(scope="module")
def ledge():
    return rd.load("tasks", "mjcf", **task_config("mjcf_ledge"))


def _ledge_state(book=(-0.03, 0.0, 0.0), pusher=(-0.2, 0.03)):
    return jnp.asarray([*book, *pusher], jnp.float32), jnp.zeros(5, jnp.float32)


def test_errors_goal_and_failure_regions(ledge):
    assert [(s.name, s.unit, s.goal) for s in ledge.error_specs] == [
        ("position", "m", 0.01), ("tilt", "rad", 0.1), ("drop", "m", None)]
    at_goal = ledge.errors(*_ledge_state())
    assert all(float(v) < 1e-6 for v in at_goal.values())
    assert bool(ledge.goal_reached(at_goal)) and not bool(ledge.failed(at_goal))
    short = ledge.errors(*_ledge_state(book=(-0.1, 0.0, 0.0)))
    np.testing.assert_allclose(float(short["position"]), 0.07, rtol=1e-5)
    assert not bool(ledge.goal_reached(short)) and not bool(ledge.failed(short))
    tipped = ledge.errors(*_ledge_state(book=(-0.03, 0.0, 0.3)))  # pitch 0.3 rad
    np.testing.assert_allclose(float(tipped["tilt"]), 0.3, rtol=1e-5)
    assert not bool(ledge.goal_reached(tipped))
    fallen = ledge.errors(*_ledge_state(book=(0.05, -0.25, 1.4)))  # on its way down
    np.testing.assert_allclose(float(fallen["drop"]), 0.25, rtol=1e-5)
    assert bool(ledge.failed(fallen)) and not bool(ledge.goal_reached(fallen))
    assert bool(ledge.failed({**at_goal, "drop": jnp.asarray(jnp.nan)}))


def test_running_and_terminal_costs_follow_the_terms(ledge):
    """At the goal only the pusher's terms cost; the terminal cost is the goal terms."""
    q, v = _ledge_state(book=(-0.05, 0.0, 0.2), pusher=(-0.2, 0.03))
    v = v.at[3].set(0.4)
    pusher = np.array([-0.2, 0.0, 0.03])
    book_left = np.array([-0.05, 0.0, 0.01]) + 0.07 * np.array(
        [-math.cos(0.2), 0.0, math.sin(0.2)])
    reach = (np.linalg.norm(pusher - book_left) - 0.005) ** 2
    goal = 20.0 * 0.02 ** 2 + 1.0 * 0.2 ** 2
    u = jnp.asarray([0.3, -0.1])
    np.testing.assert_allclose(float(ledge.running_cost(q, v, u, ledge.params)),
                               goal + 2.0 * reach + 0.01 * 0.16, rtol=1e-5)
    np.testing.assert_allclose(float(ledge.terminal_cost(q, v, ledge.params)), goal, rtol=1e-5)


def test_weights_and_targets_are_traced_params(ledge):
    """Changing a weight, a target or the terminal weight changes the cost, with one
    trace of the jitted function."""
    traces = []

    def running(q, v, u, p):
        traces.append(1)
        return ledge.running_cost(q, v, u, p)

    f = jax.jit(running)
    q, v = _ledge_state(book=(-0.05, 0.0, 0.0), pusher=(-0.2, 0.01))
    u = jnp.zeros(2)
    base = float(f(q, v, u, ledge.params))
    p = jax.tree.map(lambda x: x, ledge.params)
    p["terms"]["position"]["weight"] = p["terms"]["position"]["weight"] * 2
    p["terms"]["position"]["target"] = jnp.asarray([-0.05, 0.0, 0.01])
    moved = float(f(q, v, u, p))
    assert len(traces) == 1
    p2 = jax.tree.map(lambda x: x, ledge.params)
    p2["terms"]["position"]["target"] = jnp.asarray([-0.05, 0.0, 0.01])
    np.testing.assert_allclose(base - moved, 20.0 * 0.02 ** 2, rtol=1e-4)
    assert float(ledge.terminal_cost(q, v, {**ledge.params, "terminal_weight": 0.0})) == 0.0
    leaves = jax.tree.leaves(ledge.params)
    assert all(jnp.issubdtype(x.dtype, jnp.floating) for x in leaves)


def test_norms_and_the_list_form():
    """The same terms as a list of tables; l1, l2 and smooth_l2 norms of one residual."""
    cfg = task_config("mjcf_ledge")
    terms = [{**t, "name": n} for n, t in cfg["cost"].items()]
    as_list = rd.load("tasks", "mjcf", **{**cfg, "cost": terms})
    table = rd.load("tasks", "mjcf", **cfg)
    q, v = _ledge_state(book=(-0.08, 0.005, 0.1))
    u = jnp.asarray([0.1, 0.2])
    assert float(as_list.running_cost(q, v, u, as_list.params)) == float(
        table.running_cost(q, v, u, table.params))
    d = 0.05  # the book's centre is 5 cm short of its goal (and 5 mm up): r = (-0.05, 0, .005)
    r = np.array([-d, 0.0, 0.005])
    for norm, want in (("l1", np.abs(r).sum()), ("l2", np.linalg.norm(r)),
                       ("smooth_l2", math.sqrt(r @ r + 0.01 ** 2) - 0.01)):
        one = [{"kind": "position", "site": "book_center", "target": [-0.03, 0.0, 0.01],
                "norm": norm, "error": {"name": "position", "goal": 0.01}}]
        t = rd.load("tasks", "mjcf", model=cfg["model"], cost=one)
        np.testing.assert_allclose(float(t.running_cost(q, v, u, t.params)), want, rtol=1e-5)


def test_initial_states_reject_contact():
    cfg = task_config("mjcf_ledge")
    task = rd.load("tasks", "mjcf", **cfg)
    model = task.make_model(0.01)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(24))
    qpos, qvel = jax.jit(jax.vmap(task.initial_state))(keys)
    assert qpos.shape == (24, 5) and np.all(np.asarray(qvel) == 0)
    assert np.all(contact_depths(model, np.asarray(qpos)) <= 1e-4)
    lo, hi = np.asarray([cfg["initial"]["ranges"][j] for j in ("book_x", "pusher_x")]).T
    assert np.all((np.asarray(qpos[:, [0, 3]]) >= lo) & (np.asarray(qpos[:, [0, 3]]) <= hi))
    np.testing.assert_array_equal(np.asarray(jax.jit(task.initial_state)(keys[3])[0]),
                                  np.asarray(qpos[3]))
    # without rejection the same ranges give starts with the pusher inside the book or table
    free = rd.load("tasks", "mjcf", **{**cfg, "initial": {**cfg["initial"],
                                                          "reject_contact": False}})
    raw = jax.jit(jax.vmap(free.initial_state))(jax.vmap(jax.random.PRNGKey)(jnp.arange(200)))
    assert np.any(contact_depths(model, np.asarray(raw[0])) > 1e-3)


def test_keyframe_start(tmp_path):
    xml = (EXAMPLES / "mjcf_ledge" / "ledge.xml").read_text().replace(
        "</mujoco>", '<keyframe><key name="near" qpos="-0.1 0 0 -0.18 0.02"/></keyframe>'
                     "</mujoco>")
    (tmp_path / "ledge.xml").write_text(xml)
    cfg = {**task_config("mjcf_ledge"), "model": str(tmp_path / "ledge.xml"),
           "initial": {"keyframe": "near", "ranges": {"pusher_z": [0.02, 0.03]}}}
    q, _ = rd.load("tasks", "mjcf", **cfg).initial_state(jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(q)[[0, 1, 2, 3]], [-0.1, 0, 0, -0.18], atol=1e-7)
    assert 0.02 <= float(q[4]) <= 0.03


def test_the_bundled_default_and_the_generic_sampler():
    task = rd.load("tasks", "mjcf")
    assert task.error_names == ("reach",) and task.default_sampler == "mjcf"
    assert task.render_camera == "top"
    sampler = rd.load("samplers", "mjcf")
    theta = sampler.sample(jax.random.PRNGKey(0), task.make_model(0.01), 3)
    assert sorted(theta) == ["body_inertia", "body_mass", "geom_friction"]  # no pairs
    ledge = rd.load("tasks", "mjcf", **task_config("mjcf_ledge")).make_model(0.01)
    theta = sampler.sample(jax.random.PRNGKey(0), ledge, 3)
    ratio = np.asarray(theta["pair_friction"])[:, :, :2] / ledge.pair_friction[:, :2]
    assert np.all((ratio >= 0.8) & (ratio <= 1.2)) and np.ptp(ratio) > 0.05
    assert "mass" in sampler.describe()


def test_a_pinned_hash_and_the_summary():
    cfg = task_config("mjcf_ledge")
    from riskdr_mjcf.model import sha256

    digest = sha256(Path(cfg["model"]))
    task = rd.load("tasks", "mjcf", **{**cfg, "model_sha256": digest})
    assert digest[:12] in task.summary


# --------------------------------------------------------------------------- bad input
TINY = """<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="ball" pos="0 0 0.1"><freejoint name="free"/><geom name="ball" size="0.05"/>
      <site name="tip"/></body>
    <body name="arm"><joint name="hinge" axis="0 0 1" range="-1 1"/>
      <geom size="0.02" fromto="0 0 0 0.1 0 0" type="capsule"/></body>
  </worldbody>
  <actuator><motor name="m" joint="hinge" ctrlrange="-1 1"/></actuator>
</mujoco>
"""
GOAL = {"kind": "position", "site": "tip", "target": [0, 0, 0.1],
        "error": {"name": "height", "goal": 0.01}}


def _tiny(tmp_path, xml=TINY):
    path = tmp_path / "tiny.xml"
    path.write_text(xml)
    return str(path)


BAD = [  # (config change, text the one-line error must hold)
    ({"cost": [{**GOAL, "site": "tipp"}]}, ["cost.0.site 'tipp'", "no site", "its sites: tip",
                                             "did you mean 'tip'"]),
    ({"cost": [{**GOAL, "kind": "positon"}]}, ["cost.0.kind='positon'", "'position'",
                                               "'orientation'", "'yaw'", "'joint'",
                                               "'velocity'", "'effort'", "'distance'"]),
    ({"model": "missing.xml"}, ["model file 'missing.xml' not found"]),
    ({"xml": TINY.replace('size="0.05"', 'sizee="0.05"')},
     ["MuJoCo cannot load it", "unrecognized attribute: 'sizee'", "line 5"]),
    ({"xml": TINY.replace("</body>\n    <body", "\n    <body", 1)},
     ["MuJoCo cannot load it", "XML_ERROR_MISMATCHED_ELEMENT", "Line number="]),
    ({"xml": TINY.replace('<motor name="m" joint="hinge" ctrlrange="-1 1"/>', "")},
     ["has no actuators"]),
    ({"xml": TINY.replace(' ctrlrange="-1 1"', "")}, ["actuator 'm' has no control range"]),
    ({"cost": [GOAL, {"kind": "joint", "joints": ["hingee"]}]},
     ["cost.1.joints 'hingee'", "its joints: free, hinge"]),
    ({"cost": [GOAL, {"kind": "joint", "joints": ["free"]}]},
     ["'free' is a free joint", "hinge or slide"]),
    ({"cost": [GOAL, {"kind": "effort", "actuators": ["mm"]}]},
     ["cost.1.actuators 'mm'", "its actuators: m"]),
    ({"cost": [{**GOAL, "site": None, "body": "bal"}]}, ["cost.0.body 'bal'",
                                                          "its bodies: world, ball, arm"]),
    ({"cost": [{**GOAL, "target": [0, 0]}]}, ["cost.0", "a point [x, y, z]"]),
    ({"cost": [GOAL, {"kind": "orientation", "body": "ball"}]},
     ["cost.1", "needs a target: a quaternion"]),
    ({"cost": [GOAL, {"kind": "distance", "sites": ["tip", "tip"], "axis": [0, 0, 1]}]},
     ["kind 'distance' takes no 'axis'"]),
    ({"cost": [{**GOAL, "body": "ball"}]}, ["needs exactly one of site or body"]),
    ({"cost": [{**GOAL, "error": None}]}, ["no term names an error"]),
    ({"cost": [{**GOAL, "error": "height"}]}, ["no error has a goal"]),
    ({"cost": [GOAL], "failure": {"hieght": 0.1}},
     ["failure.hieght: no such error", "the errors are height"]),
    ({"cost": [GOAL], "failure": {"height": 0.005}}, ["must exceed the error's goal"]),
    ({"cost": [GOAL, {"kind": "effort", "error": "effort"}]}, ["effort' cannot be an error"]),
    ({"cost": [GOAL, {"kind": "effort", "terminal": True}]}, ["terminal cost does not have"]),
    ({"cost": [{**GOAL, "weight": -1.0}]}, ["cost.0.weight=-1.0", "greater than or equal"]),
    ({"cost": [{**GOAL, "wieght": 1.0}]}, ["cost.0.wieght: unknown key (did you mean "
                                           "'weight'? allowed: kind, name, site"]),
    ({"cost": {"reach": {**GOAL, "wieght": 1.0}}}, ["cost.reach.wieght: unknown key (did you "
                                                    "mean 'weight'? allowed: kind, name"]),
    ({"cost": {"reach": {**GOAL, "kind": "positon"}}}, ["cost.reach.kind='positon'"]),
    ({"cost": [{**GOAL, "error": {"name": "a-b", "goal": 0.1}}]},
     ["cost.0.error.name", "not a Python identifier"]),
    ({"cost": [GOAL, {**GOAL, "site": "tip"}]}, ["two terms declare the error 'height'"]),
    ({"cost": [GOAL, {"kind": "effort", "name": "position0"}]},
     ["two terms are named 'position0'"]),
    ({"cost": []}, ["give at least one cost term", "kinds: position"]),
    ({"cost": None}, ["a model of your own needs its cost terms"]),
    ({"model": None, "cost": [GOAL]}, ["cost.0.site 'tip'", "reach.xml",
                                       "its sites: target, fingertip"]),
    ({"cost": [GOAL], "initial": {"ranges": {"hing": [0, 1]}}},
     ["initial.ranges joint 'hing'", "its joints: free, hinge"]),
    ({"cost": [GOAL], "initial": {"ranges": {"hinge": [-2, 0]}}},
     ["initial.ranges.hinge = [-2, 0] leaves the joint's range [-1, 1]"]),
    ({"cost": [GOAL], "initial": {"ranges": {"hinge": [0.5, 0.1]}}}, ["needs low <= high"]),
    ({"cost": [GOAL], "initial": {"keyframe": "home"}},
     ["initial.keyframe 'home'", "it has no named keys"]),
    ({"cost": [GOAL], "initial": {"reject_contact": True}},
     ["none of 64 starts", "floor / geom 2 of body arm, 20.00 mm deep"]),
    ({"cost": [GOAL], "camera": "top"}, ["camera 'top'", "it has no named cameras"]),
    ({"cost": [GOAL], "trace": ["hand"]}, ["trace 'hand'", "its sites: tip"]),
    ({"cost": [GOAL], "model_sha256": "0" * 64}, ["has SHA-256", "the file changed"]),
    ({"cost": [GOAL], "modle": "x.xml"}, ["modle: unknown key", "did you mean 'model'"]),
    ({"cost": [GOAL, {"kind": "velocity", "joints": ["hinge"], "target": [0.0, 1.0]}]},
     ["velocity target has 2 numbers for 1 joints"]),
    ({"cost": [GOAL, {"kind": "joint", "joints": ["hinge"], "wrap": True},
               {"kind": "yaw", "body": "ball", "axis": [0, 0, 0]}]},
     ["axis must be a non-zero vector"]),
]


@pytest.mark.parametrize(("change", "texts"), BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_model_and_cost_give_one_line(tmp_path, change, texts):
    change = copy.deepcopy(change)
    xml = change.pop("xml", TINY)
    cfg = {"model": _tiny(tmp_path, xml), "cost": [GOAL], **change}
    cfg = {k: v for k, v in cfg.items() if v is not None or k in ("cost", "model")}
    if cfg.get("model") is None:
        cfg.pop("model")
    with pytest.raises(rd.ConfigError) as exc:
        rd.load("tasks", "mjcf", **cfg)
    msg = str(exc.value)
    assert "\n" not in msg, msg
    for text in texts:
        assert text in msg, (text, msg)


def test_there_are_at_least_fifteen_bad_inputs():
    assert len(BAD) >= 15


# --------------------------------------------------------------------------------- CLI
def test_riskdr_run_on_the_example_run_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # any directory: the model is relative to the run file
    out = tmp_path / "run"
    run_file = str(EXAMPLES / "mjcf_ledge" / "run.toml")
    res = CliRunner().invoke(app, ["run", run_file, "--seconds", "0.1",
                                   "--domains", "2", "--samples", "8", "--no-video",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"final_position_error", "final_tilt_error", "final_drop_error",
            "failed"} <= set(metrics)
    assert "final position error" in res.output
    config = json.loads((out / "config.json").read_text())["config"]
    # the file's relative model path, against the file's folder: the absolute path used
    assert config["task"]["config"]["model"] == str(EXAMPLES / "mjcf_ledge" / "ledge.xml")


def test_riskdr_run_with_a_missing_model_is_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a command-line path: against the current directory
    res = CliRunner().invoke(app, ["run", "--task", "mjcf", "--set",
                                   "task.config.model=nothere.xml", "--set",
                                   f"task.config.cost={json.dumps([GOAL])}",
                                   "--out", str(tmp_path / "x")])
    assert isinstance(res.exception, RiskdrError)
    msg = str(res.exception)
    assert "\n" not in msg
    assert f"model file '{tmp_path.resolve() / 'nothere.xml'}' not found" in msg


def test_velocity_orientation_and_joint_terms(tmp_path):
    """A free body's world velocity and orientation, a hinge's wrapped position."""
    cost = [GOAL,
            {"kind": "velocity", "body": "ball", "error": {"name": "speed"}, "weight": 2.0},
            {"kind": "orientation", "body": "ball", "target": [0, 0, 0, 1],
             "error": "turned"},
            {"kind": "joint", "joints": ["hinge"], "target": 3.0, "wrap": True,
             "error": "hinge"}]
    task = rd.load("tasks", "mjcf", model=_tiny(tmp_path), cost=cost)
    assert [(s.name, s.unit) for s in task.error_specs] == [
        ("height", "m"), ("speed", "m/s"), ("turned", "rad"), ("hinge", "rad")]
    half = math.sqrt(0.5)
    qpos = jnp.asarray([0.0, 0.0, 0.1, half, 0.0, 0.0, half, -3.0])  # yaw +90°, hinge -3
    qvel = jnp.asarray([0.3, 0.4, 0.0, 0.0, 0.0, 2.0, 0.0])  # spinning about its centre
    errs = task.errors(qpos, qvel)
    np.testing.assert_allclose(float(errs["speed"]), 0.5, rtol=1e-6)
    np.testing.assert_allclose(float(errs["turned"]), math.pi / 2, rtol=1e-6)
    np.testing.assert_allclose(float(errs["hinge"]), 2 * math.pi - 6.0, rtol=1e-5)
    running = float(task.running_cost(qpos, qvel, jnp.zeros(1), task.params))
    np.testing.assert_allclose(running, 2.0 * 0.25 + (math.pi / 2) ** 2
                               + (2 * math.pi - 6.0) ** 2, rtol=1e-5)


@pytest.mark.slow
def test_the_ledge_study_reports_the_tasks_errors(tmp_path, monkeypatch):
    """The example study (tiny: 2 seeds, 0.1 s, R in {0, 2} x {mean, min}) through the CLI,
    from another directory: trials.csv, summary.md and report.html carry the task's own
    error names."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "ledge"
    res = CliRunner().invoke(app, [
        "study", str(EXAMPLES / "mjcf_ledge" / "study.toml"), "--out", str(out), "--set",
        "study.seeds=2", "--set", "episode.seconds=0.1", "--set", "planner.samples=8",
        "--set", "study.grid.episode.domains=[0, 2]", "--set", "study.grid.risk=[mean, min]",
        "--set", "study.figure_domains=[0, 2]"])
    assert res.exit_code == 0, res.output
    header = (out / "trials.csv").read_text().splitlines()[0].split(",")
    assert {"final_position_error", "final_tilt_error", "final_drop_error",
            "failed"} <= set(header)
    summary = (out / "summary.md").read_text()
    assert "final tilt error [rad]" in summary and "book centre to its goal" in summary
    report = (out / "report.html").read_text()
    assert "tilt" in report and "drop" in report and "position" in report
    study = json.loads((out / "study.json").read_text())
    assert study["config"]["task"]["config"]["model"] == str(EXAMPLES / "mjcf_ledge" / "ledge.xml")
