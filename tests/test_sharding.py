"""``study.devices``: a call's seeds split over local devices with ``jax.sharding``.

Runs in a subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (XLA reads
it when JAX starts its backends, so never in this process): one tiny MJX cell (K=8, R=2,
0.2 s episode, 2 seeds) on one device and split over two; results agree to float round-off.
Two MJX compiles (~30 s each on a CPU), hence slow.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

CHILD = r"""
import json, sys
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[2] or None)
from riskdr_core import study as S
assert len(jax.local_devices()) == 2, jax.local_devices()
d = {"backend": {"name": "mjx"}, "planner": {"samples": 8, "horizon": 0.1},
     "episode": {"seconds": 0.2, "domains": 2}, "study": {"seeds": 2}}
out = {}
for n in (1, 2):
    d["study"]["devices"] = n
    res = S.run_study(d, f"{sys.argv[1]}/d{n}", log=lambda m: None, figures=False)
    (cell,) = res.cells
    out[n] = {"trials": res.trials, "devices": res.timing[cell.id]["devices"],
              "cost": res.curves[cell.id]["cost"].tolist()}
print("RESULT" + json.dumps(out))
"""


@pytest.mark.slow
def test_two_host_devices_agree_with_one(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    cache = jax.config.jax_compilation_cache_dir or ""
    r = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path), cache], env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.split("RESULT", 1)[1])
    one, two = out["1"], out["2"]
    assert len(one["devices"]) == 1 and len(two["devices"]) == 2
    np.testing.assert_allclose(two["cost"], one["cost"], rtol=1e-4, atol=1e-6)
    for a, b in zip(one["trials"], two["trials"], strict=True):
        assert a["seed"] == b["seed"]
        for k in ("time_avg_cost", "final_position_error", "final_orientation_error"):
            assert b[k] == pytest.approx(a[k], rel=1e-4, abs=1e-6), k
