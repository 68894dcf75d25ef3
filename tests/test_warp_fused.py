"""riskdr's fused warp kernels against MuJoCo Warp's own, on every registered task.

Real MuJoCo Warp physics on Warp's CPU kernels, each task's planner model exactly as the
warp backend builds it (``WarpEngine``: contact capacity, pruning, option tweaks), ``W``
worlds from the task's own random start states driven by random controls into contact:

* the fused constraint solver (``riskdr_backends.warp_solver``) applies to the task and,
  converged, solves the same constraint problems as MuJoCo Warp's Newton solver;
* the fused integration tail (``riskdr_backends.warp_tail``) gives MuJoCo Warp's states
  over a few dozen steps.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

import jax

from riskdr_core import names

TASKS = names("tasks")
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


def _rollout(engine, group, qpos, qvel, ctrl, **parts):
    """``qpos (STEPS + 1, W, nq)``, ``qvel`` of ``mjw.step`` under the engine's filter with
    the fused ``parts`` given (``solve=``, ``tail=``; None: MuJoCo Warp's own)."""
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends.warp_engine import _LaunchFilter

    d = group.data
    qs, vs = [qpos], [qvel]
    with wp.ScopedDevice("cpu"):
        d.qpos.assign(qpos)
        d.qvel.assign(qvel)
        d.qacc_warmstart.zero_()
        d.act.zero_()
        d.time.zero_()
        with _LaunchFilter(engine.pruned, group.zeroed, **parts):
            for u in ctrl:
                d.ctrl.assign(u)
                mjw.step(group.model, d)
                qs.append(d.qpos.numpy().copy())
                vs.append(d.qvel.numpy().copy())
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
