"""The ``warp`` backend with every fused kernel against MuJoCo C (the ``mujoco`` backend).

For each task the fused path covers, planner-like inputs: ``K`` tapes sampled around a
nominal push into contact (Gaussian knots held piecewise constant, clipped to the control
range, as predictive sampling draws them) from a state in contact, rolled out in ``R``
randomized domains by both backends (float32 MuJoCo Warp on Warp's CPU kernels, float64
MuJoCo C). The totals agree to the solvers' tolerance, and the planner would pick the same
tape: the same best tape per domain and under the mean and max risk operators, and where
two tapes' costs are closer than the backends' difference, a choice as good as MuJoCo C's
best to within that difference.

``pusht`` runs with 4 Newton iterations (a converged solve): at the paper's single
iteration the unconverged Newton steps of any two implementations differ after impacts
(docs/pusht.md). Where MuJoCo Warp itself departs from MuJoCo C (``cube_rotate``, with
the fused parts forced on, and the ``mjcf`` ledge example), the fused path is checked
against MuJoCo Warp's own stages and to depart from MuJoCo C only as they do.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

import jax
import jax.numpy as jnp

import riskdr_core as rd

K, H, R, KNOTS = 16, 40, 3, 5
# the warp backend's fused parts (WarpConfig fields)
FUSED = ("fused_solver", "fused_contact", "fused_position", "fused_velocity", "fused_tail")

# task: (its config, qpos in contact or None for the task's initial state, the largest
# relative difference of the totals allowed; observed on these inputs in the comment)
CASES = {
    # the paper's Push-T, the pusher 5 mm below the T's stem: 1.3e-3
    "pusht": ({"solver_iterations": 4}, [0.02, 0.01, 0.2, 0.031, -0.044], 1e-2),
    # the pusher 0.2 mm from the box's upper left: 1.4e-2
    "pivot": ({}, [-0.045, 0.0, 0.0, -0.0948, 0.05], 4e-2),
    # the task's own start, the pusher driven at the T (frictionless, converged): 2.8e-7
    "pusht_floor": ({}, None, 1e-4),
}
FAST = ("pusht", "pivot")


def _tapes(model, qpos, task_name):
    """``(K, H, nu)`` float32 tapes around a nominal: a push of the pusher at the block
    (Push-T tasks) or the middle of the control range."""
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    nominal = (lo + hi) / 2
    if task_name.startswith("pusht"):
        def xy(joint):
            adr = model.jnt_qposadr[model.joint(joint + "_x").id]
            return np.asarray(qpos)[adr:adr + 2]  # the _x and _y slides, in that order

        d = xy("block") - xy("pusher")
        nominal = 0.5 * hi * d / np.linalg.norm(d)
    knots = jax.random.normal(jax.random.PRNGKey(2), (K, KNOTS, model.nu))
    held = np.asarray(knots)[:, np.minimum(np.arange(H) * KNOTS // H, KNOTS - 1)]
    u = np.clip(nominal + 0.3 * (hi - lo) / 2 * held, lo, hi)
    return jnp.asarray(u, jnp.float32)


def _totals(rollout, theta, qpos, qvel, u, params, jit):
    run = jax.jit(rollout.run) if jit else rollout.run
    running, terminal = run(rollout.prepare(theta), qpos, qvel, u, params)
    return np.asarray(running, np.float64).sum(-1) + np.asarray(terminal, np.float64)


def _agreement(task_name, config=None, qpos=None, **fused):
    """Totals ``(K, R)`` of the warp backend (``fused`` its ``WarpConfig`` fields, else
    "auto") and of MuJoCo C on the same planner-like tapes and domains."""
    from riskdr_backends.mujoco_backend import make_mujoco_rollout
    from riskdr_backends.warp_backend import WarpConfig, make_warp_rollout

    from riskdr_core.episode.core import theta_fields

    task = rd.load("tasks", task_name, **(config or {}))
    sampler = rd.load("samplers", task.default_sampler)
    model = task.make_model(0.01)
    fields = theta_fields(sampler, model)
    q0, v0 = jax.jit(task.initial_state)(jax.random.PRNGKey(0))
    if qpos is not None:
        q0, v0 = jnp.asarray(qpos, jnp.float32), jnp.zeros(model.nv, jnp.float32)
    u = _tapes(model, q0, task_name)
    theta = sampler.sample(jax.random.PRNGKey(3), model, R)
    Jw = {}
    for label, parts in fused.items():
        warp = make_warp_rollout(task, model, fields, WarpConfig(**parts))
        Jw[label] = _totals(warp, theta, q0, v0, u, task.params, True)
        Jw[label + " parts"] = {k: v for k, v in warp.describe().items() if k in FUSED}
        warp.release()
    Jc = _totals(make_mujoco_rollout(task, model, fields), theta, q0, v0, u, task.params,
                 False)
    return Jw, Jc


def _rel(a, b):
    """``|a - b| / max(|b|, 1e-3)``, elementwise, after checking both are finite."""
    assert a.shape == b.shape == (K, R)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    return np.abs(a - b) / np.maximum(np.abs(b), 1e-3)


def _check(Jw, Jc, rtol):
    rel = float(np.max(_rel(Jw, Jc)))
    assert rel < rtol, f"totals differ by {rel:.3g} (relative)"
    err = np.abs(Jw - Jc)
    # the tapes differ by more than the backends do, else the ranking says nothing
    assert np.all(np.ptp(Jc, axis=0) > 3 * err.max())
    tol = 2 * float(err.max())
    for name, jw, jc in (("domain", Jw, Jc), ("mean", Jw.mean(1, keepdims=True),
                                              Jc.mean(1, keepdims=True)),
                         ("max", Jw.max(1, keepdims=True), Jc.max(1, keepdims=True))):
        for r in range(jw.shape[1]):
            best_w, best_c = int(np.argmin(jw[:, r])), int(np.argmin(jc[:, r]))
            gap = np.sort(jc[:, r])[1] - jc[best_c, r]
            # the tape warp picks is MuJoCo C's best, or as good within the difference
            assert jc[best_w, r] - jc[best_c, r] <= tol, (name, r)
            if gap > tol:
                assert best_w == best_c, (name, r, best_w, best_c)
    return rel


@pytest.mark.parametrize("task_name", [t if t in FAST else pytest.param(
    t, marks=pytest.mark.slow) for t in CASES])
def test_fused_warp_agrees_with_mujoco_c_on_planner_tapes(task_name):
    config, qpos, rtol = CASES[task_name]
    Jw, Jc = _agreement(task_name, config, qpos, auto={})
    # "auto" runs the new path here: every fused part, none of MuJoCo Warp's in its place
    assert Jw["auto parts"] == dict.fromkeys(FUSED, True)
    _check(Jw["auto"], Jc, rtol)


# models where MuJoCo Warp itself departs from MuJoCo C on some of these tapes: (task, its
# config, qpos in contact or None, the WarpConfig fields of the fused run, the fused parts
# that run)
DEPARTING = {
    # "auto" keeps MuJoCo Warp's smooth stages and contact rows at nv = 15: forced on here
    "cube_rotate": ("cube_rotate", {}, None, dict.fromkeys(FUSED, True), FUSED),
    # the ledge example (a model file): "auto", every part but the position stage (sites)
    "mjcf_ledge": ("mjcf", "mjcf_ledge", [-0.15, 0.0, 0.0, -0.2202, 0.01], {},
                   ("fused_solver", "fused_contact", "fused_velocity", "fused_tail")),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", DEPARTING)
def test_fused_warp_departs_from_mujoco_c_only_as_mujoco_warp_does(case):
    """Where MuJoCo Warp (float32) departs from MuJoCo C on some tapes, the fused path
    gives MuJoCo Warp's totals and so the same departure. Observed: ``cube_rotate``
    (fingers' grasps bifurcate) fused against MuJoCo Warp 1.4e-5, against MuJoCo C 15 of
    48 totals by more than 1 %, one by 37 %, median 9.5e-4; the ledge (the book's slide
    off the ledge) 4.9e-6, and 6.7 % at most against MuJoCo C, median 4.8e-3, with
    another best tape in one domain of three (with or without the fused kernels)."""
    from mjcf_examples import task_config

    task_name, config, qpos, parts, running = DEPARTING[case]
    if isinstance(config, str):
        config = task_config(config)
    Jw, Jc = _agreement(task_name, config, qpos, fused=parts,
                        upstream=dict.fromkeys(FUSED, False))
    assert {k for k, v in Jw["fused parts"].items() if v is True} == set(running)
    assert all(v is not True for v in Jw["upstream parts"].values())
    assert np.max(_rel(Jw["fused"], Jw["upstream"])) < 1e-3
    rel = _rel(Jw["fused"], Jc)
    assert np.median(rel) < 1e-2 and np.mean(rel < 1e-2) > 0.6
    np.testing.assert_allclose(rel, _rel(Jw["upstream"], Jc), atol=1e-3)
