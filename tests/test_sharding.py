"""``study.devices``: a call's seeds (or, with ``planner.shard_rollouts``, each replan's
tapes) split over local devices with ``jax.sharding``.

Runs in a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (XLA reads
it when JAX starts its backends, so never in this process): one tiny MJX cell (K=8, R=2,
0.2 s episode, 2 seeds) on one device, with its seeds split over two and with its tapes
split over two; results agree to float round-off. Three MJX compiles (~30 s each on a
CPU), hence slow.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

CHILD = r"""
import json, sys
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[1] or None)
from riskdr_core import study as S
assert len(jax.local_devices()) == 2, jax.local_devices()
d = {"backend": {"name": "mjx"}, "planner": {"samples": 8, "horizon": 0.1},
     "episode": {"seconds": 0.2, "domains": 2}, "study": {"seeds": 2}}
out = {}
for name, n, shard in (("one", 1, False), ("seeds", 2, False), ("rollouts", 2, True)):
    d["study"]["devices"] = n
    d["planner"]["shard_rollouts"] = shard
    res = S.run_study(d, f"{sys.argv[2]}/{name}", log=lambda m: None, figures=False)
    (cell,) = res.cells
    t = res.timing[cell.id]
    out[name] = {"trials": res.trials, "devices": t["devices"], "split": t["split"],
                 "cost": res.curves[cell.id]["cost"].tolist()}
print("RESULT" + json.dumps(out))
"""


@pytest.mark.slow
def test_two_host_devices_agree_with_one(tmp_path, two_host_devices):
    out = two_host_devices(CHILD, tmp_path)
    one = out["one"]
    assert len(one["devices"]) == 1 and one["split"] is None
    assert out["seeds"]["split"] == "seeds" and out["rollouts"]["split"] == "rollouts"
    for two in (out["seeds"], out["rollouts"]):
        assert len(two["devices"]) == 2
        np.testing.assert_allclose(two["cost"], one["cost"], rtol=1e-4, atol=1e-6)
        for a, b in zip(one["trials"], two["trials"], strict=True):
            assert a["seed"] == b["seed"]
            for k in ("time_avg_cost", "final_position_error", "final_orientation_error"):
                assert b[k] == pytest.approx(a[k], rel=1e-4, abs=1e-6), k


@pytest.mark.slow
def test_cli_cpu_devices_splits_the_seeds_of_a_jittable_backend(tmp_path):
    """``riskdr study --cpu-devices 2`` sets XLA's host devices before anything starts JAX
    (the up-front memory check of a GPU-capable backend queries the devices)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "riskdr_core.cli.main", "study", "--preset", "quick",
           "--cpu-devices", "2", "--out", str(out), "--no-report", "--no-figures",
           "--no-progress", "--set", "backend.name=mjx", "--set", "study.seeds=2",
           "--set", "episode.seconds=0.04", "--set", "planner.samples=8",
           "--set", "planner.horizon=0.1",
           "--set", 'study.grid={"episode.domains": [2], "risk.name": ["mean"]}',
           "--set", "study.figure_domains=[2]"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "had no effect" not in r.stderr
    (cell,) = (out / "cells").glob("*.json")
    timing = json.loads(cell.read_text())["timing"]
    assert len(timing["devices"]) == 2 and timing["split"] == "seeds"
