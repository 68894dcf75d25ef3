"""Realtime episodes (``episode.mode = "realtime"``): the timing model, observers, the
plant's own physics options and their one-line errors.

Real physics on the native ``mujoco`` backend at small sizes: Push-T, K = 64, R = 2, a few
ticks. The lock-step episode of the same config is the reference.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from riskdr_core.episode import metrics
from riskdr_core.episode.core import seed_keys
from riskdr_core.experiment.build import build_episode
from riskdr_core.experiment.config import validate_run
from riskdr_core.experiment.grid import config_hash

BASE = {"task": {"name": "pusht"}, "backend": {"name": "mujoco"},
        "planner": {"samples": 64},
        "episode": {"domains": 2, "seconds": 0.2}}
SEEDS = [1]
FIELDS = ("cost", "qpos", "ctrl", "best_score", "nonfinite", "diverged")


def config(**episode):
    d = copy.deepcopy(BASE)
    d["episode"].update(episode)
    return validate_run(d)


def run(cfg):
    ep = build_episode(cfg)
    result = ep.run(seed_keys(SEEDS), ep.planner.default_params())
    return ep, result


@pytest.fixture(scope="module")
def lockstep():
    return run(config())


def records(result, field):
    return np.asarray(getattr(result.records, field))


def test_latency_zero_is_lockstep_to_the_bit(lockstep):
    _, ref = lockstep
    ep, rt = run(config(mode="realtime", latency=0.0))
    assert type(ep).__name__ == "RealtimeEpisode"
    assert np.abs(records(ref, "ctrl")).max() > 0.1  # the planner acts: a real comparison
    for f in FIELDS:
        np.testing.assert_array_equal(records(rt, f), records(ref, f), err_msg=f)
    np.testing.assert_array_equal(np.asarray(rt.final_qpos), np.asarray(ref.final_qpos))
    m = metrics.trial_metrics(rt, ep.planner.task, 0.02)
    assert [r["replan_hz"] for r in m] == [50.0]
    assert all(r["missed_deadlines"] == 0 and r["latency_ms_max"] == 0.0 for r in m)
    # lock-step results carry no realtime metrics
    assert "replan_hz" not in metrics.trial_metrics(ref, ep.planner.task, 0.02)[0]


def test_latency_past_the_period_misses_deadlines(lockstep):
    _, ref = lockstep
    ep, rt = run(config(mode="realtime", latency=0.03))  # 1.5 periods
    replanned = records(rt, "replanned")
    # ticks 0, 2, 4, ... replan; each replan misses its deadline, so the next tick is busy
    np.testing.assert_array_equal(replanned[0], np.arange(10) % 2 == 0)
    lat = records(rt, "latency")
    assert np.allclose(lat[replanned], 0.03) and np.isnan(lat[~replanned]).all()
    m = metrics.trial_metrics(rt, ep.planner.task, 0.02)[0]
    assert m["replan_hz"] == pytest.approx(25.0)
    assert m["missed_deadlines"] == 5
    assert m["latency_ms_median"] == pytest.approx(30.0, abs=1e-3)
    # the first plan applies from t = 30 ms: the first 1.5 periods run the nominal tape
    ctrl = records(rt, "ctrl")
    assert np.all(ctrl[:, :2] == ctrl[:, :1] * 0)
    assert not np.array_equal(records(rt, "qpos"), records(ref, "qpos"))


def test_latency_within_the_period_keeps_the_rate():
    ep, rt = run(config(mode="realtime", latency=0.005, latency_jitter=0.004))
    m = metrics.trial_metrics(rt, ep.planner.task, 0.02)
    assert all(r["replan_hz"] == 50.0 and r["missed_deadlines"] == 0 for r in m)
    lat = records(rt, "latency")
    assert (lat >= 0.005 - 1e-7).all() and (lat <= 0.009 + 1e-7).all()
    assert np.unique(lat).size > 1  # sampled
    _, again = run(config(mode="realtime", latency=0.005, latency_jitter=0.004))
    np.testing.assert_array_equal(records(again, "latency"), lat)  # seeded: reproducible
    np.testing.assert_array_equal(records(again, "qpos"), records(rt, "qpos"))


def test_measured_latency_is_wall_time():
    ep, rt = run(config(mode="realtime", seconds=0.06))
    lat = records(rt, "latency")
    done = lat[records(rt, "replanned")]
    assert done.size >= 1 and (done > 0).all() and np.isfinite(done).all()
    m = metrics.trial_metrics(rt, ep.planner.task, 0.02)[0]
    assert m["latency_ms_max"] >= m["latency_ms_p95"] >= m["latency_ms_median"] > 0
    assert m["replan_hz"] == pytest.approx(done.size / 0.06)
    # a busy tick follows each replan slower than the period
    assert m["missed_deadlines"] == int((done > 0.02).sum())


def test_the_planner_sees_only_the_observation(lockstep):
    _, ref = lockstep
    # a zero delay and zero noise observe the plant exactly
    _, same = run(config(mode="realtime", latency=0.0,
                         observers=["delay:seconds=0.0", "gaussian"]))
    for f in FIELDS:
        np.testing.assert_array_equal(records(same, f), records(ref, f), err_msg=f)
    # a delayed sensor changes the plans, not the recorded (plant) state at t = 0
    _, late = run(config(mode="realtime", latency=0.0, observers=["delay:seconds=0.05"]))
    assert not np.array_equal(records(late, "ctrl"), records(ref, "ctrl"))
    np.testing.assert_array_equal(records(late, "qpos")[:, 0], records(ref, "qpos")[:, 0])
    # noise is seeded by the trial seed
    noisy = config(mode="realtime", latency=0.0, observers=["gaussian:qpos_std=0.01"])
    _, a = run(noisy)
    _, b = run(noisy)
    np.testing.assert_array_equal(records(a, "ctrl"), records(b, "ctrl"))
    assert not np.array_equal(records(a, "ctrl"), records(ref, "ctrl"))


def test_true_model_options_reach_the_plant_only():
    from riskdr_core.experiment.resolve import resolve

    cfg = config(true_model={"iterations": 7, "cone": "elliptic", "integrator": "RK4"})
    res = resolve(cfg)
    m = res.exec_model()
    assert (m.opt.iterations, m.opt.cone, m.opt.integrator) == (7, 1, 1)
    assert res.planner_model.opt.iterations != 7 or res.planner_model.opt.cone != 1


def test_new_options_at_their_defaults_keep_cell_hashes():
    plain = config()
    explicit = config(mode="lockstep", latency="measured", latency_jitter=0.0, observers=[],
                      true_model={})
    assert config_hash(plain) == config_hash(explicit)
    assert config_hash(config(mode="realtime")) != config_hash(plain)


@pytest.mark.parametrize("sets, words", [
    (["episode.latency=0.01"], ["episode.latency", "realtime"]),
    (["episode.observers=[\"gaussian\"]"], ["episode.observers", "realtime"]),
    (["episode.mode=realtime", "episode.latency=-0.1"], ["episode.latency", ">= 0"]),
    (["episode.mode=realtime", "episode.latency_jitter=0.1"], ["latency_jitter", "simulated"]),
    (["episode.mode=fast"], ["episode.mode", "lockstep", "realtime"]),
    (["episode.mode=realtime", "episode.latency=soon"], ["episode.latency", "measured"]),
    (["episode.true_model.cone=round"], ["true_model.cone", "elliptic"]),
    (["episode.true_model.iterations=0"], ["true_model.iterations"]),
    (["episode.true_model.integrator=leapfrog"], ["true_model.integrator", "RK4"]),
    (["episode.mode=realtime", "episode.observers=[\"nosuch\"]"], ["nosuch", "observers"]),
    (["episode.mode=realtime", "episode.observers=[\"delay:seconds=-1\"]"],
     ["seconds", "delay"]),
    (["episode.mode=realtime", "episode.observers=[\"gaussian:std=1\"]"], ["std", "qpos_std"]),
])
def test_bad_realtime_options_get_one_line(cli_main, tmp_path, sets, words):
    argv = ["run", "--backend", "mujoco", "--seconds", "0.02", "--no-video",
            "--out", str(tmp_path / "r")]
    for s in sets:
        argv += ["--set", s]
    code, out, err = cli_main(argv)
    assert code == 2, (out, err)
    line = err.strip()
    assert "\n" not in line and "Traceback" not in line, err
    for w in words:
        assert w in line, (w, line)
    assert not (tmp_path / "r").exists()


def test_riskdr_run_realtime_writes_latency_metrics(cli_main, tmp_path):
    out = tmp_path / "rt"
    code, stdout, err = cli_main(["run", "--backend", "mujoco", "--samples", "16",
                                  "--domains", "2", "--seconds", "0.08", "--no-video",
                                  "--realtime", "--latency", "0.03", "--out", str(out)])
    assert code == 0, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["replan_hz"] == pytest.approx(1 / 0.04)
    assert m["missed_deadlines"] == 2 and m["latency_ms_max"] == pytest.approx(30.0)
    assert "realtime: 25.0 Hz achieved" in stdout
    saved = json.loads((out / "config.json").read_text())["config"]
    assert saved["episode"]["mode"] == "realtime"


EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "realtime_cpu_study.toml"


@pytest.mark.parametrize("source", ["example", "preset"])
def test_the_realtime_studies_pair_against_lockstep_timing(source):
    from riskdr_core.experiment.grid import load_preset, load_study, plan_study

    study = load_study(EXAMPLE) if source == "example" else load_preset("paper-realtime")
    axes = dict(study.axes())
    assert axes["episode.latency"][0] == 0.0 and len(axes["episode.latency"]) == 3
    plan = plan_study(study)
    cfgs = [c.config for c in plan.cells]
    assert {c.episode.mode for c in cfgs} == {"realtime"}
    assert {c.episode.true_model.iterations for c in cfgs} == {10}
    assert study.study.reference == {"episode.latency": 0.0}


@pytest.mark.slow
def test_the_realtime_example_runs_and_its_claims_read_per_latency(cli_main, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "rt"
    code, _, err = cli_main(["study", str(EXAMPLE), "--out", str(out), "--no-progress",
                             "--set", "study.seeds=2", "--set", "episode.seconds=0.1",
                             "--set", "planner.samples=8",
                             "--set", "study.grid.episode.domains=[0, 2]",
                             "--set", "study.figure_domains=[0, 2]"])
    assert code == 0, err
    trials = (out / "trials.csv").read_text().splitlines()
    assert trials[0].endswith("replan_hz,latency_ms_median,latency_ms_p95,latency_ms_max,"
                              "missed_deadlines")
    assert "Real time" in (out / "summary.md").read_text()
    claims = subprocess.run([sys.executable, str(EXAMPLE.parent / "paper_claims.py"),
                             str(out), "--where", "episode.latency=0.03"],
                            capture_output=True, text=True, timeout=600)
    assert claims.returncode == 0, claims.stderr
    assert "## The claims" in claims.stdout
