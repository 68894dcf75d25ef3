"""The up-front memory estimate (riskdr_core.memory): formula, calibration, refusal."""

from __future__ import annotations

import pytest

from riskdr_core import memory
from riskdr_core.config import validate_run
from riskdr_core.errors import ConfigError

PUSHT = (13, 2, 8143)  # nstate, nu, MjData bytes of Push-T's planner model (dt = 0.01)
MiB = 1 << 20


def _cfg(backend, K, R, horizon=0.5):
    return validate_run({"backend": {"name": backend}, "episode": {"domains": R},
                         "planner": {"samples": K, "horizon": horizon}})


def test_dims_of_pusht():
    assert memory._dims(_cfg("mujoco", 4, 1)) == PUSHT


@pytest.mark.parametrize(("backend", "K", "R", "measured_mib"), [
    ("mujoco", 16, 1, 551), ("mujoco", 256, 64, 809), ("mujoco", 1024, 128, 2234),
    ("mjx", 16, 1, 1378), ("mjx", 256, 64, 1515)])
def test_estimate_covers_measured_peak_without_gross_overshoot(backend, K, R, measured_mib):
    """Peak RSS of `riskdr run --no-video --seconds 0.04` measured on a 2-core CPU."""
    est = memory.estimate(_cfg(backend, K, R), dims=PUSHT).bytes / MiB
    assert measured_mib <= est <= 1.6 * measured_mib


def test_estimate_scales_with_worlds_steps_and_seeds():
    base = memory.estimate(_cfg("mujoco", 64, 4), dims=PUSHT)
    assert base.worlds == 256 and base.steps == 50
    b = memory.BASE["mujoco"]
    for other in (memory.estimate(_cfg("mujoco", 128, 4), dims=PUSHT),
                  memory.estimate(_cfg("mujoco", 64, 8), dims=PUSHT),
                  memory.estimate(_cfg("mujoco", 64, 4), seeds_per_call=2, dims=PUSHT),
                  memory.estimate(_cfg("mujoco", 64, 4, horizon=1.0), dims=PUSHT)):
        assert other.bytes - b == pytest.approx(2 * (base.bytes - b), rel=1e-6)
    assert memory.estimate(_cfg("mujoco", 64, 0), dims=PUSHT).worlds == 64  # R=0: nominal


def test_refused_over_the_limit_unless_forced(monkeypatch):
    monkeypatch.setattr(memory, "host_available", lambda: 1 << 30)
    est = memory.estimate(_cfg("mujoco", 4096, 4096), dims=PUSHT)
    with pytest.raises(ConfigError, match=r"needs about .* GiB .* more than the available "
                                          r"host memory \(1.0 GiB\).*--force-memory"):
        memory.check(est)
    memory.check(est, force=True)
    memory.check(memory.estimate(_cfg("mujoco", 8, 1), dims=PUSHT))  # 0.6 GiB fits


def test_host_available_reads_meminfo():
    avail = memory.host_available()
    assert avail is None or avail > 0
