"""riskdr's fused warp kernels against MuJoCo Warp's own, on every registered task.

Real MuJoCo Warp physics on Warp's CPU kernels, each task's planner model exactly as the
warp backend builds it (``WarpEngine``: contact capacity, pruning, option tweaks), ``W``
worlds from the task's own random start states driven by random controls into contact:

* the fused constraint solver (``riskdr_backends.warp_solver``) applies to the task and,
  converged, solves the same constraint problems as MuJoCo Warp's Newton solver;
* the fused integration tail (``riskdr_backends.warp_tail``) gives MuJoCo Warp's states
  over a few dozen steps;
* the fused contact rows (``riskdr_backends.warp_contact``) write MuJoCo Warp's contact
  constraint rows;
* the fused velocity stage (``riskdr_backends.warp_velocity``) writes MuJoCo Warp's
  velocity, actuation and smooth-acceleration quantities, the fused position stage
  (``riskdr_backends.warp_position``) its kinematics, inertias and mass matrix, and all
  fused parts together give the fused solver's states.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

import jax

from riskdr_core import names

# Every task with a model of its own. The `mjcf` task's model is the user's file: its
# bundled default (a two-link arm reaching a point: no contacts, two sites, so the fused
# solver and position stages have nothing to do or are off by design) is checked against
# MuJoCo Warp in tests/test_mjcf_conformance.py, with the example models.
TASKS = [t for t in names("tasks") if t != "mjcf"]
W, STEPS = 4, 24


def _engine(task_name: str, **kw):
    """The warp backend's engine for the task's planner model (no randomized fields)."""
    from riskdr_backends.warp_backend import contact_capacity
    from riskdr_backends.warp_engine import WarpEngine

    import riskdr_core as rd

    model = rd.load("tasks", task_name).make_model(0.01)
    nconmax, njmax = contact_capacity(model)
    return model, WarpEngine(model, (), nconmax, njmax, graph=False, **kw)


def _start(task_name: str, model, seed: int = 0):
    """``W`` start states of the task and ``(STEPS, W, nu)`` random controls in range."""
    import riskdr_core as rd

    task = rd.load("tasks", task_name)
    keys = jax.random.split(jax.random.PRNGKey(seed), W)
    states = [task.initial_state(k) for k in keys]
    qpos = np.stack([np.asarray(q, np.float32) for q, _ in states])
    qvel = np.stack([np.asarray(v, np.float32) for _, v in states])
    rng = np.random.default_rng(seed)
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    ctrl = rng.uniform(lo, hi, (STEPS, W, model.nu)).astype(np.float32)
    return qpos, qvel, ctrl


def _rollout(engine, group, qpos, qvel, ctrl, *, before_step=None, after_step=None,
             **parts):
    """``qpos (STEPS + 1, W, nq)``, ``qvel`` of ``mjw.step`` under the engine's filter with
    the fused ``parts`` given (``solve=``, ``tail=``, ``velocity=``, ``position=``,
    ``contact=``; else MuJoCo Warp's); ``before_step(data)`` and ``after_step(data)``, if
    given, run around each step."""
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_contact
    from riskdr_backends.warp_engine import _LaunchFilter

    d = group.data
    qs, vs = [qpos], [qvel]
    with wp.ScopedDevice("cpu"):
        d.qpos.assign(qpos)
        d.qvel.assign(qvel)
        d.qacc_warmstart.zero_()
        d.act.zero_()
        d.time.zero_()
        with _LaunchFilter(engine.pruned, group.zeroed, **parts) as f:
            for u in ctrl:
                d.ctrl.assign(u)
                if before_step is not None:
                    before_step(d)
                mjw.step(group.model, d)
                if after_step is not None:
                    after_step(d)
                qs.append(d.qpos.numpy().copy())
                vs.append(d.qvel.numpy().copy())
    # the fused parts given really ran, once per step, in place of MuJoCo Warp's
    assert f.solves == len(ctrl) * ("solve" in parts)
    assert f.tails == len(ctrl) * ("tail" in parts)
    assert f.velocities == len(ctrl) * ("velocity" in parts)
    assert f.positions == len(ctrl) * ("position" in parts)
    assert f.contacts == len(ctrl) * ("contact" in parts)
    assert f.transmissions == len(ctrl) * ("velocity" in parts and "tail" in parts)
    replaced = {key for _, key in warp_contact.REPLACED}
    assert {k: f.skipped[k] for k in replaced} == {  # with them, none of the three ran
        k: len(ctrl) * ("contact" in parts) for k in replaced}
    return np.stack(qs), np.stack(vs)


@pytest.fixture(scope="module", params=TASKS)
def task_world(request):
    """(task name, MjModel, engine, group) after ``STEPS`` steps into contact."""
    model, engine = _engine(request.param)
    g = engine.buffers(W, 1, "cpu").groups[0]
    qpos, qvel, ctrl = _start(request.param, model)
    _rollout(engine, g, qpos, qvel, ctrl)  # MuJoCo Warp's own solver and tail
    return request.param, model, engine, g, (qpos, qvel, ctrl)


def test_fused_solver_covers_every_task_and_matches_mujoco_warp(task_world):
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_solver
    from riskdr_backends.warp_engine import _LaunchFilter

    name, _, engine, g, _ = task_world
    assert engine.fused_solver_reason is None, (name, engine.fused_solver_reason)
    assert g.solve is not None
    m, d = g.model, g.data
    saved = {k: getattr(d, k).numpy().copy() for k in ("qpos", "qvel", "qacc_warmstart")}
    old = int(m.opt.iterations), float(m.opt.tolerance.numpy()[0])
    m.opt.iterations = 100  # converged solves: both solvers reach the same minimum
    m.opt.tolerance.fill_(1e-10)
    out = []
    try:
        for solve in (None, g.solve):
            with wp.ScopedDevice("cpu"):
                for k, v in saved.items():
                    getattr(d, k).assign(v)
                with _LaunchFilter(engine.pruned, g.zeroed, solve) as f:
                    mjw.forward(m, d)
                assert f.solves == (solve is not None)
                out.append({"qacc": d.qacc.numpy().copy(), "nefc": d.nefc.numpy().copy(),
                            "qfrc": d.qfrc_constraint.numpy().copy(),
                            "force": d.efc.force.numpy().copy()})
    finally:
        m.opt.iterations = old[0]
        m.opt.tolerance.fill_(old[1])
    up, fu = out
    assert (up["nefc"] > 0).all(), f"{name}: no constraint rows after {STEPS} steps"
    assert up["nefc"].max() <= engine.njmax <= warp_solver.MAX_NJMAX
    scale = np.abs(up["qacc"]).max(axis=1, keepdims=True) + 1.0
    assert np.max(np.abs(up["qacc"] - fu["qacc"]) / scale) < 2e-3, name
    np.testing.assert_allclose(fu["qfrc"], up["qfrc"], atol=2e-3 * np.abs(up["qfrc"]).max()
                               + 1e-6)
    for w in range(W):
        n = up["nefc"][w]
        fmax = np.abs(up["force"][w, :n]).max()
        np.testing.assert_allclose(fu["force"][w, :n], up["force"][w, :n],
                                   atol=2e-3 * fmax + 1e-6)


_ROWS = ("J", "D", "aref", "pos", "margin", "vel", "frictionloss", "type", "id")


def _rows_rollout(engine, g, qpos, qvel, ctrl, contact):
    """Per step of ``mjw.step`` (MuJoCo Warp's solver and stages; its contact rows, or the
    fused ``contact`` rows): ``qpos``, ``qvel``, ``nefc`` and each row's data."""
    out = []

    def sentinels(d):
        # finite sentinels: a row left unwritten shows (MuJoCo Warp's tiled solver reads
        # rows past nefc, so not NaN; not in J: its limit rows write only their nonzero
        # entries; the condim test fills J too)
        for k in _ROWS[1:]:
            getattr(d.efc, k).fill_(-7 if k in ("type", "id") else 12345.0)

    def record(d):
        out.append({k: getattr(d.efc, k).numpy().copy() for k in _ROWS}
                   | {"qpos": d.qpos.numpy().copy(), "qvel": d.qvel.numpy().copy(),
                      "nefc": d.nefc.numpy().copy()})

    parts = {} if contact is None else {"contact": contact}
    _rollout(engine, g, qpos, qvel, ctrl, before_step=sentinels, after_step=record, **parts)
    return out


def test_fused_contact_rows_cover_every_task_and_match_mujoco_warp(task_world):
    """``STEPS`` steps into contact with MuJoCo Warp's own solver and stages: the fused
    contact rows (one thread per contact) write the rows MuJoCo Warp's three contact
    kernels write, in the same places, and the states follow."""
    import warp as wp

    name, _, engine, g, (qpos, qvel, ctrl) = task_world
    assert engine.fused_contact_reason is None, (name, engine.fused_contact_reason)
    assert g.contact is not None
    saved = {k: getattr(g.data.efc, k).numpy().copy() for k in _ROWS}
    try:
        up = _rows_rollout(engine, g, qpos, qvel, ctrl, None)
        fu = _rows_rollout(engine, g, qpos, qvel, ctrl, g.contact)
    finally:  # the module's other tests share this data
        with wp.ScopedDevice("cpu"):
            for k, v in saved.items():
                getattr(g.data.efc, k).assign(v)
    rows = 0
    for t, (a, b) in enumerate(zip(up, fu, strict=True)):
        np.testing.assert_array_equal(b["nefc"], a["nefc"], err_msg=f"{name} step {t}")
        for w in range(W):
            n = a["nefc"][w]
            rows += n
            if n == 0:
                continue
            for k in ("type", "id"):
                np.testing.assert_array_equal(b[k][w, :n], a[k][w, :n], err_msg=k)
            assert np.isfinite(b["J"][w, :n]).all() and (b["D"][w, :n] != 12345.0).all()
            for k in ("J", "D", "aref", "pos", "margin", "vel", "frictionloss"):
                x, y = a[k][w, :n], b[k][w, :n]
                # the same arithmetic but J·qvel summed in dof order (MuJoCo Warp: a tile
                # reduction): observed bit-identical on CPU
                np.testing.assert_allclose(y, x, rtol=1e-5, atol=1e-6 * (np.abs(x).max()
                                                                          + 1.0), err_msg=k)
        assert np.isfinite(a["qvel"]).all() and np.isfinite(b["qvel"]).all(), (name, t)
        np.testing.assert_allclose(b["qpos"], a["qpos"], atol=1e-5, err_msg=f"step {t}")
        np.testing.assert_allclose(b["qvel"], a["qvel"], atol=1e-4 * (
            np.abs(a["qvel"]).max() + 1.0), err_msg=f"step {t}")
    assert rows > 0, f"{name}: no constraint rows in {STEPS} steps"


_CONDIM_XML = """
<mujoco><option cone="pyramidal" jacobian="dense"/>
  <worldbody><geom type="plane" size="5 5 .1" condim="{c}"/>
    <body pos="0 0 0.09"><freejoint/>
      <geom type="box" size=".1 .1 .1" condim="{c}" friction="1 .3 .02"/></body>
    <body pos="0.5 0 0.09"><freejoint/>
      <geom type="sphere" size=".1" condim="{c}" friction=".8 .2 .05"/></body>
  </worldbody></mujoco>"""


@pytest.mark.parametrize("condim,njmax", [(1, 200), (3, 200), (4, 200), (6, 200), (6, 13),
                                          (3, 7)])
def test_fused_contact_rows_every_condim_and_overflow(condim, njmax):
    """A box and a sphere sunk into the floor (free joints, random velocities), every
    pyramidal contact dimension, and row buffers too small for every contact (rows past
    ``njmax`` get address -1): every row array and contact address equals MuJoCo Warp's,
    from buffers filled with sentinels first, so a row the fused kernel misses shows."""
    import mujoco
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_contact
    from riskdr_backends.warp_engine import _LaunchFilter

    mjm = mujoco.MjModel.from_xml_string(_CONDIM_XML.format(c=condim))
    rng = np.random.default_rng(condim)
    qpos = np.tile(mjm.qpos0, (3, 1)).astype(np.float32)
    qpos[:, 2] = qpos[:, 9] = 0.09
    qvel = rng.normal(size=(3, mjm.nv)).astype(np.float32)
    rows = ("J", "Jqvel", "D", "aref", "pos", "margin", "vel", "type", "id", "frictionloss")
    out = []
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(mjm)
        assert warp_contact.unsupported(m) is None
        d = mjw.make_data(mjm, nworld=3, nconmax=64, njmax=njmax)
        for contact in (None, warp_contact.rows):
            d.qpos.assign(qpos)
            d.qvel.assign(qvel)
            for k in rows:
                getattr(d.efc, k).fill_(-7 if k in ("type", "id") else np.nan)
            d.contact.efc_address.fill_(-7)
            with _LaunchFilter(frozenset(), contact=contact) as f:
                mjw.forward(m, d)
            assert f.contacts == (contact is not None)
            out.append({k: getattr(d.efc, k).numpy().copy() for k in rows}
                       | {"nefc": d.nefc.numpy().copy(), "nacon": int(d.nacon.numpy()[0]),
                          "adr": d.contact.efc_address.numpy().copy(),
                          "qacc": d.qacc.numpy().copy()})
    up, fu = out
    nc = up["nacon"]
    assert nc > 0 and fu["nacon"] == nc
    np.testing.assert_array_equal(fu["nefc"], up["nefc"])
    np.testing.assert_array_equal(fu["adr"][:nc], up["adr"][:nc])
    if njmax < 200:
        assert (up["nefc"] > njmax).any() and (up["adr"][:nc] == -1).any()  # overflowed
    for w in range(3):
        n = min(int(up["nefc"][w]), njmax)
        for k in rows:
            np.testing.assert_array_equal(fu[k][w, :n], up[k][w, :n], err_msg=k)
    np.testing.assert_array_equal(fu["qacc"], up["qacc"])


def test_mujoco_warps_own_make_constraint_is_untouched_inside_the_filter():
    """Only ``constraint.make_constraint`` as MuJoCo Warp's step calls it is wrapped: the
    public ``mujoco_warp.make_constraint``, called directly inside the filter, still
    writes the contact rows with MuJoCo Warp's own kernels."""
    import mujoco
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_contact
    from riskdr_backends.warp_engine import _LaunchFilter

    mjm = mujoco.MjModel.from_xml_string(_CONDIM_XML.format(c=3))
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(mjm)
        d = mjw.make_data(mjm, nworld=1, nconmax=16, njmax=64)
        q = np.asarray(mjm.qpos0, np.float32)[None].copy()
        q[:, 2] = q[:, 9] = 0.09
        d.qpos.assign(q)
        mjw.forward(m, d)
        want = int(d.nefc.numpy()[0])
        with _LaunchFilter(frozenset(), contact=warp_contact.rows) as f:
            mjw.make_constraint(m, d)
        assert want > 0 and int(d.nefc.numpy()[0]) == want
        assert f.contacts == 0 and not f.skipped


def test_fused_contact_rows_reasons(monkeypatch):
    """A model the fused contact rows do not cover keeps MuJoCo Warp's, saying why once."""
    import mujoco
    from riskdr_backends import warp_contact, warp_engine
    from riskdr_backends.warp_engine import WarpEngine

    monkeypatch.setattr(warp_engine, "_WARNED", set())
    model, _ = _engine("pusht")
    model.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    engine = WarpEngine(model, (), 8, 64, graph=False, fused_solver=False)
    with pytest.warns(RuntimeWarning, match=r"fused contact rows is off .*elliptic"):
        g = engine.buffers(2, 1, "cpu").groups[0]
    assert g.contact is None and "elliptic" in engine.fused_contact_reason
    g.model.opt.cone = int(mujoco.mjtCone.mjCONE_PYRAMIDAL)
    assert warp_contact.unsupported(g.model) is None
    off = WarpEngine(model, (), 8, 64, graph=False, fused_contact=False)
    assert off.fused_contact_reason == "turned off"


def test_fused_solver_limits_and_the_printed_reason(monkeypatch):
    from riskdr_backends import warp_engine, warp_solver

    assert warp_solver.MAX_NV >= 24 and warp_solver.MAX_NJMAX >= 128
    monkeypatch.setattr(warp_engine, "_WARNED", set())
    _model, engine = _engine("pusht", opt={"solver": 1})  # CG: not the fused Newton solver
    with pytest.warns(RuntimeWarning, match=r"fused solver is off for this model .*Newton"):
        g = engine.buffers(2, 1, "cpu").groups[0]
    assert g.solve is None and "Newton" in engine.fused_solver_reason
    import mujoco_warp as mjw

    g.model.opt.solver = int(mjw.SolverType.NEWTON)
    assert warp_solver.unsupported(g.model, warp_solver.MAX_NJMAX) is None
    assert f"1..{warp_solver.MAX_NJMAX}" in warp_solver.unsupported(g.model, 129)


def test_fused_tail_covers_every_task_and_matches_mujoco_warp(task_world):
    """``STEPS`` steps from the task's start states with random controls: the fused
    integration tail against MuJoCo Warp's integrator, both with MuJoCo Warp's solver."""
    name, _, engine, g, (qpos, qvel, ctrl) = task_world
    assert engine.fused_tail_reason is None, (name, engine.fused_tail_reason)
    assert g.tail is not None
    q0, v0 = _rollout(engine, g, qpos, qvel, ctrl)
    q1, v1 = _rollout(engine, g, qpos, qvel, ctrl, tail=g.tail)
    assert np.isfinite(q1).all() and np.isfinite(v1).all()
    dq, dv = np.abs(q1 - q0).max(), np.abs(v1 - v0).max()
    vscale = np.abs(v0).max() + 1.0
    print(f"{name}: max |dqpos| {dq:.2e}, max |dqvel| {dv:.2e} (scale {vscale:.2f})")
    # the same integrator in float32 (a dense LU in place of MuJoCo Warp's block LDL):
    # observed up to 1.5e-7 in qpos and 2e-6 in qvel (cube_rotate's fingers on the cube);
    # 100x that leaves room for contact onsets amplifying rounding, far below any error
    # in the terms (a missing damping or actuator derivative moves qvel by ~1e-2)
    assert dq < 2e-5 and dv < 2e-4 * vscale, (name, dq, dv)


SPIN_XML = """
<mujoco>
  <option timestep="0.005" integrator="{integrator}"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body pos="0 0 1">
      <joint type="free" damping="0.02"/>
      <geom type="box" size="0.1 0.05 0.02" pos="0.05 0.02 0" mass="1"/>
      <geom type="sphere" size="0.03" pos="-0.1 0 0.05" mass="0.3"/>
    </body>
    <body pos="1 0 1" gravcomp="0.5">
      <joint type="ball" damping="0.05" armature="0.005"/>
      <geom type="capsule" fromto="0 0 0 0.2 0.1 0" size="0.02"/>
      <body pos="0.2 0.1 0" euler="0.3 0 0.2">
        <joint name="hinge" type="hinge" axis="0 1 0" damping="0.1"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02"/>
        <body pos="0.2 0 0">
          <joint name="slide" type="slide" axis="1 0 0" damping="0.2" stiffness="20"
                 armature="0.01"/>
          <geom type="sphere" size="0.03"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity joint="hinge" kv="0.5"/>
    <general joint="slide" gaintype="affine" gainprm="1 0 0.3" biastype="affine"
             biasprm="0 -2 -0.4" forcelimited="true" forcerange="-0.5 0.5"/>
  </actuator>
</mujoco>
"""


@pytest.mark.parametrize("integrator", ["Euler", "implicitfast"])
def test_fused_tail_on_a_spinning_free_body_and_a_chain(integrator):
    """Every term of the tail and the velocity stage at work: a free body with an offset
    centre of mass and no symmetry spinning at 20 rad/s (its gyroscopic block, its
    Coriolis forces), damping on free, ball, hinge and slide joints, gravity compensation,
    a velocity actuator and an affine one (gain and bias on length and velocity) clamped by
    its force range, bodies offset and rotated from their parents, their joints and
    inertias. MuJoCo Warp's own path against the fused tail alone and against every fused
    part together."""
    import mujoco
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_position, warp_solver, warp_tail, warp_velocity
    from riskdr_backends.warp_engine import _LaunchFilter

    mjm = mujoco.MjModel.from_xml_string(SPIN_XML.format(integrator=integrator))
    n, steps = 2, 60
    rng = np.random.default_rng(1)
    qvel = np.zeros((n, mjm.nv), np.float32)
    qvel[:, 3:6] = [[20.0, -7.0, 11.0], [-5.0, 18.0, 3.0]]  # the free body spins
    qvel[:, 6:] = rng.uniform(-1, 1, (n, mjm.nv - 6))
    ctrl = rng.uniform(-1, 1, (steps, n, mjm.nu)).astype(np.float32)
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(mjm)
        assert warp_tail.unsupported(m) is None
        assert warp_velocity.unsupported(m) is None
        tail = warp_tail.Tail(m, "cpu")
        assert tail.nfree == 1
        m_adr = wp.array(warp_solver.dense_m_address(m), dtype=int)
        velocity = warp_velocity.Velocity(m, "cpu")
        assert warp_position.unsupported(m) is None
        position = warp_position.Position(m, "cpu")
        out = []
        for parts in ((), ("tail",), ("solve", "tail", "velocity", "position")):
            d = mjw.make_data(mjm, nworld=n, njmax=4)
            d.qvel.assign(qvel)
            force = []
            with _LaunchFilter(frozenset(), frozenset(),
                               (lambda mm, dd: warp_solver.solve(mm, dd, m_adr))
                               if "solve" in parts else None,
                               tail if "tail" in parts else None,
                               velocity if "velocity" in parts else None,
                               position if "position" in parts else None) as f:
                for u in ctrl:
                    d.ctrl.assign(u)
                    mjw.step(m, d)
                    force.append(d.actuator_force.numpy()[:, 1].copy())
            assert f.tails == steps * ("tail" in parts)
            assert f.velocities == steps * ("velocity" in parts)
            assert f.positions == steps * ("position" in parts)
            out.append((d.qpos.numpy(), d.qvel.numpy(), d.time.numpy(), np.array(force)))
    q0, v0, t0, f0 = out[0]
    assert (np.abs(f0) >= 0.5 - 1e-6).any()  # the affine actuator hits its force range
    assert (np.abs(f0) < 0.5 - 1e-3).any()  # and works inside it
    for q1, v1, t1, f1 in out[1:]:
        np.testing.assert_allclose(t1, t0, rtol=1e-6)
        np.testing.assert_allclose(q1, q0, atol=2e-5)
        np.testing.assert_allclose(v1, v0, atol=2e-4 * (np.abs(v0).max() + 1.0))
        np.testing.assert_allclose(f1, f0, atol=2e-4)
        # the quaternions stay unit quaternions
        np.testing.assert_allclose(np.linalg.norm(q1[:, 3:7], axis=1), 1.0, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(q1[:, 7:11], axis=1), 1.0, atol=1e-6)


def test_fused_tail_reasons():
    import mujoco
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_tail

    def reason(xml_integrator="implicitfast", extra="", fields=()):
        mjm = mujoco.MjModel.from_xml_string(
            SPIN_XML.format(integrator=xml_integrator).replace("</mujoco>",
                                                               extra + "</mujoco>"))
        with wp.ScopedDevice("cpu"):
            return warp_tail.unsupported(mjw.put_model(mjm), fields)

    assert reason() is None and reason("Euler") is None
    assert "RK4" in reason("RK4")
    assert "IMPLICIT" in reason("implicit")
    assert "tendon" in reason(extra='<tendon><fixed name="t"><joint joint="hinge" coef="1"/>'
                                    '</fixed></tendon>')
    assert "na = 1" in reason(extra='<actuator><general joint="hinge" dyntype="filter" '
                                    'dynprm="0.1"/></actuator>')
    assert "actuator_damping" in reason(fields=("actuator_damping",))



_STAGE = ("actuator_length", "actuator_velocity", "cvel", "cdof_dot", "cacc", "cfrc_int",
          "qfrc_damper", "qfrc_gravcomp", "qfrc_passive", "qfrc_bias", "actuator_force",
          "qfrc_actuator", "qfrc_smooth", "qacc_smooth")


def test_fused_velocity_stage_covers_every_task_and_matches_mujoco_warp(task_world):
    """The fused velocity stage writes what MuJoCo Warp's velocity, actuation and
    smooth-acceleration stages and (with the fused tail, which skips it) its transmission
    write (its outputs are NaN before it runs), and the states over ``STEPS`` steps with
    everything fused equal MuJoCo Warp's path's."""
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends.warp_engine import _LaunchFilter

    name, _, engine, g, (qpos, qvel, ctrl) = task_world
    assert engine.fused_velocity_reason is None, (name, engine.fused_velocity_reason)
    assert g.velocity is not None
    d = g.data
    saved = {k: getattr(d, k).numpy().copy() for k in ("qpos", "qvel", "qacc_warmstart")}
    out = []
    for velocity in (None, g.velocity):
        with wp.ScopedDevice("cpu"):
            for k, v in saved.items():
                getattr(d, k).assign(v)
            if velocity is not None:
                for k in _STAGE:
                    getattr(d, k).fill_(float("nan"))
            tail = g.tail if velocity is not None else None  # the transmission skipped
            with _LaunchFilter(engine.pruned, g.zeroed, g.solve, tail, velocity) as f:
                mjw.forward(g.model, d)
            assert f.velocities == f.transmissions == (velocity is not None)
            out.append({k: getattr(d, k).numpy().copy() for k in _STAGE})
    up, fu = out
    for k in _STAGE:
        # the same operations in float32, the subtree sums and the solve in another order:
        # observed equal to the bit but for cfrc_int (2e-9) and qacc_smooth (1e-7 of its
        # scale, Cholesky instead of MuJoCo Warp's per-tree LDL)
        scale = np.abs(up[k]).max() + 1e-6
        assert np.isfinite(fu[k]).all(), (name, k)
        assert np.abs(fu[k] - up[k]).max() <= 1e-5 * scale, (name, k)
    q0, v0 = _rollout(engine, g, qpos, qvel, ctrl)
    q1, v1 = _rollout(engine, g, qpos, qvel, ctrl, solve=g.solve, tail=g.tail,
                      velocity=g.velocity)
    q2, v2 = _rollout(engine, g, qpos, qvel, ctrl, solve=g.solve)
    # everything fused against the fused solver alone (the velocity stage and the tail
    # agree to rounding, as above) and against MuJoCo Warp's own path (its solver stops
    # iterating at other points: the solver's tolerance, not rounding)
    vscale = np.abs(v2).max() + 1.0
    assert np.abs(q1 - q2).max() < 2e-5 and np.abs(v1 - v2).max() < 2e-4 * vscale, name
    assert np.isfinite(q0).all()
    print(f"{name}: all fused vs MuJoCo Warp: |dqpos| {np.abs(q1 - q0).max():.1e}, "
          f"|dqvel| {np.abs(v1 - v0).max():.1e}")


_POSITION = ("xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis", "subtree_com",
             "cinert", "cdof", "crb", "M")
_EXACT = ("xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis", "cdof", "geom_xpos",
          "geom_xmat")
_MOVING = ("xpos", "xquat", "xmat", "xipos", "ximat", "subtree_com", "cinert", "crb")


def test_fused_position_stage_covers_every_task_and_matches_mujoco_warp(task_world):
    """The fused position stage writes what MuJoCo Warp's kinematics, com, inertia and
    mass-matrix kernels write (NaN before it runs, but for the world body's row, which
    ``make_data`` sets and no step writes), and every fused part together gives the fused
    solver's states."""
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends.warp_engine import _LaunchFilter

    name, _, engine, g, (qpos, qvel, ctrl) = task_world
    assert engine.fused_position_reason is None, (name, engine.fused_position_reason)
    assert g.position is not None
    d = g.data
    saved = {k: getattr(d, k).numpy().copy() for k in ("qpos", "qvel", "qacc_warmstart")}
    out = []
    for position in (None, g.position):
        with wp.ScopedDevice("cpu"):
            for k, v in saved.items():
                getattr(d, k).assign(v)
            if position is not None:
                for k in _POSITION:
                    a = getattr(d, k)
                    fill = np.full(a.numpy().shape, np.nan, a.numpy().dtype)
                    if k in _MOVING:
                        fill[:, 0] = a.numpy()[:, 0]
                    a.assign(fill)
            with _LaunchFilter(engine.pruned, g.zeroed, g.solve, None, g.velocity,
                               position) as f:
                mjw.forward(g.model, d)
            assert f.positions == (position is not None)
            out.append({k: getattr(d, k).numpy().astype(np.float64)
                        for k in (*_POSITION, "geom_xpos", "geom_xmat")})
    up, fu = out
    for k in (*_POSITION, "geom_xpos", "geom_xmat"):
        scale = np.abs(up[k]).max() + 1e-6
        assert np.isfinite(fu[k]).all(), (name, k)
        if k in _EXACT:  # MuJoCo's own rotation arithmetic: the same bits (contacts hinge on them)
            np.testing.assert_array_equal(fu[k], up[k], err_msg=f"{name}: {k}")
        else:  # sums in another order: observed at most 4e-9 m (subtree com), 4e-10 of scale
            assert np.abs(fu[k] - up[k]).max() <= 2e-6 * max(scale, 1.0), (name, k)
    # every fused part, as the warp backend's default runs them on pusht and pivot
    q1, v1 = _rollout(engine, g, qpos, qvel, ctrl, solve=g.solve, tail=g.tail,
                      velocity=g.velocity, position=g.position, contact=g.contact)
    q2, v2 = _rollout(engine, g, qpos, qvel, ctrl, solve=g.solve)
    vscale = np.abs(v2).max() + 1.0
    assert np.abs(q1 - q2).max() < 2e-5 and np.abs(v1 - v2).max() < 2e-4 * vscale, name


def test_contact_lanes_config_is_checked_and_the_cpu_runs_one():
    from pydantic import ValidationError
    from riskdr_backends import warp_contact
    from riskdr_backends.warp_auto import AUTO_CONTACT_LANES_MAX_WORLDS, contact_lanes
    from riskdr_backends.warp_backend import WarpConfig

    assert WarpConfig().fused_contact_lanes == "auto"
    with pytest.raises(ValidationError, match="fused_contact_lanes"):
        WarpConfig(fused_contact_lanes=3)
    with pytest.raises(ValueError, match="fused_contact_lanes"):
        _engine("pusht", fused_contact_lanes=32)
    # "auto": the rows per contact, rounded up to a power of two, up to the world cap
    assert contact_lanes("auto", 4, 128, False) == 4  # pusht: pyramidal condim 3
    assert contact_lanes("auto", 6, AUTO_CONTACT_LANES_MAX_WORLDS, False) == 8
    assert contact_lanes("auto", 1, 1, False) == 1  # frictionless
    assert contact_lanes("auto", 4, AUTO_CONTACT_LANES_MAX_WORLDS + 1, False) == 1
    assert contact_lanes(2, 4, 10_000, False) == 2  # an explicit setting is kept
    assert contact_lanes("auto", 4, 1, True) == contact_lanes(8, 4, 1, True) == 1
    with pytest.raises(ValueError, match="fused_contact_lanes"):
        contact_lanes(3, 4, 1, False)
    model, engine = _engine("pusht", fused_contact_lanes=4)
    g = engine.buffers(2, 1, "cpu").groups[0]
    assert g.contact.lanes == 1  # Warp's CPU blocks are one thread wide
    assert engine.contact_lanes_used == {2: 1}
    import mujoco_warp as mjw

    assert warp_contact.max_rows(mjw.put_model(model)) == 4  # condim 3: 4 pyramid edges


def test_topology_is_the_models_structure(task_world):
    """The constants the fused position and velocity kernels are generated for: the tree,
    each dof's ancestors in ``M``'s sparse layout and each body's ancestor dofs, as
    MuJoCo's own arrays give them; equal models give one (hashable) key."""
    import mujoco_warp as mjw
    from riskdr_backends import warp_solver
    from riskdr_backends.warp_topology import Topology

    name, model, _, g, _ = task_world
    top = Topology.of(g.model)
    assert (top.nbody, top.njnt, top.nv, top.ngeom, top.nu) == (
        model.nbody, model.njnt, model.nv, model.ngeom, model.nu)
    assert top.body_parentid == tuple(int(p) for p in model.body_parentid)
    adr = warp_solver.dense_m_address(g.model)
    for i, (diag, ancestors) in enumerate(top.m_rows):
        assert diag == adr[i, i] >= 0
        chain, j = [], int(model.dof_parentid[i])
        while j >= 0 and adr[i, j] >= 0:  # the ancestors with an entry in i's row of M
            chain.append((j, int(adr[i, j])))
            j = int(model.dof_parentid[j])
        assert ancestors == tuple(chain), name
        assert {j for j, _ in ancestors} == {j for j in range(i) if adr[i, j] >= 0}, name
    assert {(i, j) for i, j, _ in top.m_dense} == set(zip(*np.nonzero(adr >= 0), strict=True))
    for b in range(model.nbody):  # a dof moves body b iff it is on b's path to the world
        moving = {i for i in range(model.nv) if _moves(model, int(model.dof_bodyid[i]), b)}
        assert set(top.body_ancestor_dofs[b]) == moving, (name, b)
    assert Topology.of(mjw.put_model(model)) == top and hash(Topology.of(g.model)) == hash(top)


def _moves(model, dof_body: int, body: int) -> bool:
    """Whether ``dof_body`` is ``body`` or one of its ancestors."""
    while body > 0:
        if body == dof_body:
            return True
        body = int(model.body_parentid[body])
    return False


def test_the_tail_records_each_step_as_the_engines_record_kernel(task_world):
    """With the fused tail the engine's per-step ``_record`` launch is merged into the
    tail's: the recorded states and the controls each step reads are the same bits as
    with the separate launch (which the engine keeps when a host hook runs between
    steps)."""
    name, model, engine, _, (qpos, qvel, _) = task_world
    H = 6
    b = engine.buffers(W, H, "cpu")
    g = b.groups[0]
    assert g.tail is not None, name
    rng = np.random.default_rng(2)
    b.qpos0.assign(qpos)
    b.qvel0.assign(qvel)
    b.ctrl.assign(rng.uniform(model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1],
                              (W, H, model.nu)).astype(np.float32))
    outs, steps = [], []
    for hook in (None, lambda t, group: steps.append(t)):
        b.out_q.fill_(np.nan)
        b.out_v.fill_(np.nan)
        engine._steps(b, after_step=hook)
        outs.append((b.out_q.numpy().copy(), b.out_v.numpy().copy()))
        assert g.tail.record is None
    assert steps == list(range(H))  # the hook ran: the separate record kernel was used
    (q1, v1), (q0, v0) = outs
    assert np.isfinite(q1).all() and np.isfinite(v1).all(), name
    np.testing.assert_array_equal(q1, q0, err_msg=name)
    np.testing.assert_array_equal(v1, v0, err_msg=name)
    assert not np.array_equal(q1[:, 0], q1[:, -1]), name  # the states did move


def _counted_steps(engine, b, counts: set[int]) -> dict[str, int]:
    """``engine._steps(b)``, counting its allocations, ``_zero_constraint_counts`` launches
    and memsets of the arrays whose ids are ``counts``."""
    import warp as wp

    launch, empty, zero = wp.launch, wp.empty, wp.array.zero_
    seen = {"alloc": 0, "zero_counts": 0, "count_memsets": 0}

    def counted_launch(kernel, *args, **kwargs):
        seen["zero_counts"] += kernel.key == "_zero_constraint_counts"
        return launch(kernel, *args, **kwargs)

    def counted_empty(*args, **kwargs):
        seen["alloc"] += 1
        return empty(*args, **kwargs)

    def counted_zero(array):
        seen["count_memsets"] += id(array) in counts
        return zero(array)

    wp.launch, wp.empty, wp.array.zero_ = counted_launch, counted_empty, counted_zero
    try:
        engine._steps(b)
    finally:
        wp.launch, wp.empty, wp.array.zero_ = launch, empty, zero
    return seen


def test_a_step_allocates_nothing_and_the_position_stage_resets_its_counts(task_world):
    """The engine's steps reuse one collision context and ``efc_nnz`` per group (inside a
    CUDA graph each allocation is a ``MEM_ALLOC`` and a ``MEM_FREE`` node per step), and
    the fused position stage zeroes the contact, pair and constraint counts, so that
    ``_zero_constraint_counts`` and the memsets of ``nacon`` and ``ncollision`` never run:
    the recorded states and the last step's counts are the same bits as with MuJoCo Warp's
    own allocations and resets."""
    name, model, engine, _, (qpos, qvel, _) = task_world
    H = 6
    rng = np.random.default_rng(3)
    ctrl = rng.uniform(model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1],
                       (W, H, model.nu)).astype(np.float32)
    out = []
    for own in (True, False):
        b = engine._allocate(W, H, "cpu")
        g = b.groups[0]
        assert g.position is not None and g.position.resets and g.scratch is not None, name
        counts = {id(g.data.nacon), id(g.data.ncollision)}
        assert g.resets == counts
        if not own:  # MuJoCo Warp's allocations and resets
            g.scratch, g.resets, g.position.resets = None, frozenset(), False
        b.qpos0.assign(qpos)
        b.qvel0.assign(qvel)
        b.ctrl.assign(ctrl)
        seen = _counted_steps(engine, b, counts)
        out.append((seen, b.out_q.numpy(), b.out_v.numpy(),
                    {k: getattr(g.data, k).numpy() for k in ("nacon", "ncollision", "nefc")}))
    (ours, q1, v1, n1), (theirs, q0, v0, n0) = out
    assert ours == {"alloc": 0, "zero_counts": 0, "count_memsets": 0}, (name, ours)
    assert theirs["alloc"] >= 4 * H and theirs["zero_counts"] == H, (name, theirs)
    assert theirs["count_memsets"] == 2 * H, (name, theirs)
    np.testing.assert_array_equal(q1, q0, err_msg=name)
    np.testing.assert_array_equal(v1, v0, err_msg=name)
    for k in n0:
        np.testing.assert_array_equal(n1[k], n0[k], err_msg=f"{name}: {k}")
    assert n0["nacon"][0] > 0 and not np.array_equal(q1[:, 0], q1[:, -1]), name
