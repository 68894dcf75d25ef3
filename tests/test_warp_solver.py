"""riskdr's fused Newton solver (``riskdr_backends.warp_solver``) against MuJoCo Warp's.

Real MuJoCo Warp physics on Warp's CPU kernels: a model with every row kind the fused
solver handles (an equality, friction loss, joint limits, pyramidal contacts of a free
box and of a two-link arm on the floor), stepped into contact, then the same constraint
problems solved by both solvers.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

import mujoco

XML = """
<mujoco>
  <option timestep="0.005" iterations="{iterations}" tolerance="{tolerance}"
          integrator="implicitfast"/>
  <worldbody>
    <geom type="plane" size="1 1 0.1"/>
    <body pos="0 0 0.12">
      <joint name="j1" type="hinge" axis="0 1 0" range="-0.4 0.4" frictionloss="0.05"
             damping="0.02"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03"/>
      <body pos="0.2 0 0">
        <joint name="j2" type="hinge" axis="0 1 0" range="-1 1" frictionloss="0.02"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03"/>
      </body>
    </body>
    <body pos="-0.3 0 0.08" euler="0.3 0.2 0">
      <freejoint/>
      <geom type="box" size="0.03 0.04 0.03"/>
    </body>
  </worldbody>
  <equality>
    <joint joint1="j2" joint2="j1" polycoef="0 0.5 0 0 0"/>
  </equality>
  <actuator>
    <velocity joint="j1" kv="2"/>
  </actuator>
</mujoco>
"""
W, NJMAX = 8, 48


def _stepped(iterations: int, tolerance: float, qvel: np.ndarray, ctrl: np.ndarray):
    """The model (MjModel, mujoco_warp Model and Data, M address map) after 30 steps of
    ``W`` worlds from rest pose with ``qvel`` (W, nv) and ``ctrl`` (W, nu): in contact."""
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_solver

    mjm = mujoco.MjModel.from_xml_string(XML.format(iterations=iterations,
                                                    tolerance=tolerance))
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(mjm)
        m.opt.warn_overflow = 0
        d = mjw.make_data(mjm, nworld=W, naconmax=W * 16, njmax=NJMAX)
        d.qvel.assign(qvel.astype(np.float32))
        d.ctrl.assign(ctrl.astype(np.float32))
        for _ in range(30):  # into contact (the box falls 2 cm, the arm hits)
            mjw.step(m, d)
        m_adr = wp.array(warp_solver.dense_m_address(m), dtype=int)
    return mjm, m, d, m_adr


@pytest.fixture(scope="module")
def solver_setup():
    rng = np.random.default_rng(0)
    qvel = np.zeros((W, 8))
    qvel[:, 0] = rng.uniform(-3, 3, W)  # the arm swings into its limits and the floor
    qvel[:, 2:5] = rng.uniform(-0.5, 0.5, (W, 3))  # the box slides
    return _stepped(100, 1e-10, qvel, rng.uniform(-1, 1, (W, 1)))


def _solve_both(m, d, m_adr):
    """(upstream, fused) results of the same constraint problem: qacc, force, state, ..."""
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_solver
    from riskdr_backends.warp_engine import _LaunchFilter

    names = ("qacc", "qfrc_constraint", "solver_niter")
    saved = {k: getattr(d, k).numpy().copy() for k in ("qpos", "qvel", "qacc_warmstart")}
    out = []
    for fused in (False, True):
        with wp.ScopedDevice("cpu"):
            for k, v in saved.items():
                getattr(d, k).assign(v)
            solve = (lambda mm, dd: warp_solver.solve(mm, dd, m_adr)) if fused else None
            with _LaunchFilter(frozenset(), frozenset(), solve) as f:
                mjw.forward(m, d)
            assert f.solves == int(fused)
            res = {k: getattr(d, k).numpy().copy() for k in names}
            res.update(force=d.efc.force.numpy().copy(), state=d.efc.state.numpy().copy(),
                       Ma=d.efc.Ma.numpy().copy(), nefc=d.nefc.numpy().copy(),
                       ne=d.ne.numpy().copy(), nf=d.nf.numpy().copy())
            out.append(res)
    return out


def test_fused_solver_matches_mujoco_warp_on_every_row_kind(solver_setup):
    _, m, d, m_adr = solver_setup
    up, fu = _solve_both(m, d, m_adr)
    np.testing.assert_array_equal(up["nefc"], fu["nefc"])
    # the problems have every kind of row the fused solver handles
    assert (up["ne"] > 0).all() and (up["nf"] > 0).all()
    assert (up["nefc"] > up["ne"] + up["nf"] + 8).all()  # limits and contacts
    assert up["nefc"].max() <= NJMAX
    # converged (tolerance 1e-10, 100 iterations): the same accelerations and forces
    scale = np.abs(up["qacc"]).max(axis=1, keepdims=True) + 1.0
    assert np.max(np.abs(up["qacc"] - fu["qacc"]) / scale) < 2e-3
    np.testing.assert_allclose(fu["Ma"], up["Ma"], atol=2e-3 * np.abs(up["Ma"]).max())
    np.testing.assert_allclose(fu["qfrc_constraint"], up["qfrc_constraint"],
                               atol=2e-3 * np.abs(up["qfrc_constraint"]).max())
    for w in range(W):
        n = up["nefc"][w]
        fmax = np.abs(up["force"][w, :n]).max()
        np.testing.assert_allclose(fu["force"][w, :n], up["force"][w, :n], atol=2e-3 * fmax)
        # states agree wherever a row is not at the edge of its active set
        clear = np.abs(up["force"][w, :n]) > 1e-3 * fmax
        np.testing.assert_array_equal(fu["state"][w, :n][clear], up["state"][w, :n][clear])
    # Newton converges in a few iterations either way
    assert (fu["solver_niter"] >= 1).all() and (fu["solver_niter"] <= 20).all()
    assert np.abs(fu["solver_niter"] - up["solver_niter"]).max() <= 3


def test_fused_solver_keeps_the_iteration_budget_and_flags_it():
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_solver

    qvel = np.zeros((W, 8))
    qvel[:, 0] = 3.0
    _, m, d, m_adr = _stepped(1, 1e-12, qvel, np.zeros((W, 1)))
    with wp.ScopedDevice("cpu"):
        d.qacc_warmstart.zero_()  # a cold start: one Newton step cannot be enough
        up, fu = _solve_both(m, d, m_adr)
        assert (fu["solver_niter"] == 1).all() and (up["solver_niter"] == 1).all()
        d.overflow.zero_()  # the last problem again, straight: unconverged worlds flag it
        warp_solver.solve(m, d, m_adr)
        np.testing.assert_array_equal(d.qacc.numpy(), fu["qacc"])
        assert (d.overflow.numpy() == int(mjw.OverflowType.ITERATIONS)).any()


def test_dense_address_and_unsupported_models(solver_setup):
    import mujoco_warp as mjw
    from riskdr_backends import warp_solver

    mjm, m, d, _ = solver_setup
    adr = warp_solver.dense_m_address(m)
    assert (adr == adr.T).all() and (np.diag(adr) >= 0).all()
    # the address map rebuilds MuJoCo's dense inertia of the current state
    dm = mujoco.MjData(mjm)
    dm.qpos[:] = d.qpos.numpy()[0]
    mujoco.mj_forward(mjm, dm)
    dense = np.zeros((mjm.nv, mjm.nv))
    mujoco.mj_fullM(mjm, dm, dense)
    M = np.where(adr >= 0, d.M.numpy()[0][np.maximum(adr, 0)], 0.0)
    np.testing.assert_allclose(M, dense, rtol=1e-4, atol=1e-6)
    assert warp_solver.unsupported(m, NJMAX) is None
    assert "128" in warp_solver.unsupported(m, 129)
    for field, value, match in (("solver", int(mjw.SolverType.CG), "Newton"),
                                ("cone", int(mjw.ConeType.ELLIPTIC), "elliptic"),
                                ("noslip_iterations", 2, "noslip")):
        old = getattr(m.opt, field)
        setattr(m.opt, field, value)
        try:
            assert match in warp_solver.unsupported(m, NJMAX)
        finally:
            setattr(m.opt, field, old)


def test_fused_solver_without_rows_returns_the_unconstrained_acceleration():
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends import warp_solver

    xml = """<mujoco><worldbody><geom type="plane" size="1 1 0.1"/>
      <body pos="0 0 1"><freejoint/><geom type="sphere" size="0.05"/></body>
      </worldbody></mujoco>"""
    mjm = mujoco.MjModel.from_xml_string(xml)
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(mjm)
        d = mjw.make_data(mjm, nworld=2, naconmax=8, njmax=8)
        d.qvel.assign(np.array([[0.1, 0, 0, 0, 0.3, 0], [0, -0.2, 0, 0.5, 0, 0]], np.float32))
        assert warp_solver.unsupported(m, 8) is None
        m_adr = wp.array(warp_solver.dense_m_address(m), dtype=int)
        up, fu = _solve_both(m, d, m_adr)
    assert (fu["nefc"] == 0).all()  # the ball flies 1 m above the floor: no rows
    np.testing.assert_allclose(fu["qacc"], d.qacc_smooth.numpy(), atol=1e-6)
    np.testing.assert_allclose(fu["qacc"], up["qacc"], atol=1e-6)
    np.testing.assert_allclose(fu["qacc"][:, 2], -9.81, rtol=1e-5)
    assert (fu["qfrc_constraint"] == 0).all() and (fu["solver_niter"] == 1).all()


def test_solver_lanes_policy():
    """``fused_solver_lanes``: a block of lanes per world (the smallest power of two that
    covers ``njmax``, at most 32) up to ``AUTO_LANES_MAX_WORLDS`` worlds and
    ``AUTO_LANES_MAX_NV`` dofs with "auto", one beyond and always one on the CPU; anything
    but SOLVER_LANES or "auto" is refused."""
    from riskdr_backends.warp_auto import AUTO_LANES_MAX_WORLDS, SOLVER_LANES, solver_lanes

    assert solver_lanes("auto", 5, 76, 2048, False) == 32  # pusht
    assert solver_lanes("auto", 6, 10, 128, False) == 16  # pusht_floor
    assert solver_lanes("auto", 5, 3, AUTO_LANES_MAX_WORLDS, False) == 4
    assert solver_lanes("auto", 5, 76, AUTO_LANES_MAX_WORLDS + 1, False) == 1
    assert solver_lanes("auto", 15, 50, 2048, False) == 1  # cube_rotate: slower with lanes
    assert solver_lanes("auto", 5, 76, 128, True) == 1
    assert [solver_lanes(n, 15, 76, 10**6, False) for n in SOLVER_LANES] == list(
        SOLVER_LANES)
    assert solver_lanes(32, 5, 76, 128, True) == 1
    for bad in (0, 3, 64, "fast", None):
        with pytest.raises(ValueError, match=r"fused_solver_lanes must be one of"):
            solver_lanes(bad, 5, 76, 128, False)


def test_lanes_config_is_checked_and_reaches_the_engine():
    from pydantic import ValidationError
    from riskdr_backends.warp_backend import WarpConfig
    from riskdr_backends.warp_engine import WarpEngine

    assert WarpConfig().fused_solver_lanes == "auto"
    assert WarpConfig(fused_solver_lanes=8).fused_solver_lanes == 8
    with pytest.raises(ValidationError, match="fused_solver_lanes"):
        WarpConfig(fused_solver_lanes=3)
    mjm = mujoco.MjModel.from_xml_string(XML.format(iterations=4, tolerance=1e-8))
    with pytest.raises(ValueError, match="fused_solver_lanes"):
        WarpEngine(mjm, (), 8, NJMAX, graph=False, fused_solver_lanes=12)
    engine = WarpEngine(mjm, (), 8, NJMAX, graph=False, fused_solver_lanes=32)
    g = engine.buffers(2, 1, "cpu").groups[0]
    assert g.solve.lanes == 1  # Warp's CPU blocks are one thread wide

