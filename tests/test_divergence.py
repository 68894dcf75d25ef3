"""A trial whose true-model physics diverges is never a success: real physics, every path.

The true model gets an absurd joint stiffness (1e12): MuJoCo C resets the data with an
instability warning (the block would land at the origin and look like a success), MJX
produces non-finite states. Either way the trial is ``diverged``, not a success, and its
metrics are NaN.
"""

from __future__ import annotations

import json
import math

import jax
import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

import riskdr_core as rd
from riskdr_core.cli.main import app
from riskdr_core.episode import metrics
from riskdr_core.episode.host import diverged_data

STIFF = "sampler.config.rules=[{field: jnt_stiffness, mode: set, low: 1.0e12, high: 1.0e12}]"


def _cfg(backend: str, **episode) -> object:
    return rd.validate_run({
        "backend": {"name": backend},
        "planner": {"samples": 4, "horizon": 0.1, "knots": 2},
        "episode": {"domains": 2, "seconds": 0.02, **episode},
        "sampler": {"name": "uniform", "config": {"rules": [
            {"field": "jnt_stiffness", "mode": "set", "low": 1.0e12, "high": 1.0e12}]}},
        "seed": 1})


def _assert_diverged(m: dict) -> None:
    assert m["diverged"] is True and m["success"] is False
    for key in ("time_avg_cost", "final_position_error", "final_orientation_error",
                "time_to_goal"):
        # NaN in memory; null in strict JSON files (riskdr writes no bare NaN)
        assert m[key] is None or math.isnan(m[key]), key


def test_mujoco_flags_its_reset_as_divergence():
    task = rd.load("tasks", "pusht")
    model = task.make_model(0.001)
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data)
    assert not diverged_data(data)
    model.jnt_stiffness[:] = 1e12
    data.qpos[:] = np.asarray(task.initial_state(jax.random.PRNGKey(0))[0])
    for _ in range(5):
        mujoco.mj_step(model, data)
    assert diverged_data(data)
    assert np.all(np.isfinite(data.qpos))  # reset: the state alone looks healthy


def test_run_cli_on_mujoco_reports_divergence_not_success(tmp_path):
    """The reported repro: ``riskdr run --backend mujoco`` with jnt_stiffness = 1e12."""
    res = CliRunner().invoke(app, [
        "run", "--no-video", "--backend", "mujoco", "--samples", "8", "--domains", "2",
        "--seconds", "0.1", "--set", "sampler.name=uniform", "--set", STIFF,
        "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "diverged" in res.output
    _assert_diverged(json.loads((tmp_path / "metrics.json").read_text()))


@pytest.mark.parametrize("backend", ["mujoco", pytest.param("mjx", marks=pytest.mark.slow)])
def test_episode_run_marks_the_trial_diverged(backend):
    episode = rd.build_episode(_cfg(backend))
    result = episode.compiled_run()(rd.seed_keys([1]), episode.planner.default_params())
    assert bool(np.asarray(result.records.diverged).any())
    (m,) = metrics.trial_metrics(result, episode.planner.task, episode.spec.replan_period)
    _assert_diverged(m)
    assert m["nonfinite_rollouts"] > 0  # the planner's domains are just as unstable


def test_healthy_trials_are_not_diverged():
    cfg = rd.validate_run({"backend": {"name": "mujoco"},
                           "planner": {"samples": 4, "horizon": 0.1, "knots": 2},
                           "episode": {"domains": 2, "seconds": 0.04}, "seed": 1})
    episode = rd.build_episode(cfg)
    result = episode.run(rd.seed_keys([1]), episode.planner.default_params())
    (m,) = metrics.trial_metrics(result, episode.planner.task, episode.spec.replan_period)
    assert m["diverged"] is False and math.isfinite(m["final_position_error"])
