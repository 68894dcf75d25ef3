"""The up-front memory estimate (riskdr_core.experiment.memory): formula, calibration, refusal."""

from __future__ import annotations

import pytest

from riskdr_core.errors import ConfigError
from riskdr_core.experiment import memory
from riskdr_core.experiment.config import validate_run

# nstate, nu, MjData bytes of the planner model (dt = 0.01). The calibration runs below were
# measured on the model that is now `pusht_floor`.
PUSHT = (13, 2, 8143)
PAPER_PUSHT = (11, 2, 7439)
MiB = 1 << 20


def _cfg(backend, K, R, horizon=0.5, task="pusht_floor"):
    return validate_run({"backend": {"name": backend}, "episode": {"domains": R},
                         "planner": {"samples": K, "horizon": horizon},
                         "task": {"name": task}})


def test_dims_of_pusht():
    assert memory._dims(_cfg("mujoco", 4, 1)) == PUSHT
    assert memory._dims(_cfg("mujoco", 4, 1, task="pusht")) == PAPER_PUSHT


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


def _sharded(backend, K, R):
    return validate_run({"backend": {"name": backend}, "episode": {"domains": R},
                         "planner": {"samples": K, "shard_rollouts": True},
                         "task": {"name": "pusht_floor"}})


def test_devices_hold_a_share_of_the_worlds():
    b = memory.BASE["mjx"]
    one = memory.estimate(_cfg("mjx", 64, 4), seeds_per_call=3, dims=PUSHT)
    per_world = (one.bytes - b) / one.worlds
    assert one.devices == 1 and one.per_device == one.bytes
    # seed split: ceil(3 / 2) = 2 of the 3 seeds on a device; the whole run is unchanged
    split = memory.estimate(_cfg("mjx", 64, 4), seeds_per_call=3, dims=PUSHT, devices=2)
    assert split.bytes == one.bytes and split.devices == 2
    assert split.per_device - b == pytest.approx(2 * 4 * 64 * per_world, rel=1e-6)
    # shard_rollouts: the tapes split, K = 63 padded to 64 -> 32 a device, all 3 seeds
    tapes = memory.estimate(_sharded("mjx", 63, 4), seeds_per_call=3, dims=PUSHT, devices=2)
    assert tapes.per_device - b == pytest.approx(3 * 4 * 32 * per_world, rel=1e-6)
    assert "on each of 2 devices" in tapes.describe()
    # a host backend runs on one device whatever is asked
    host = memory.estimate(_cfg("mujoco", 64, 4), dims=PUSHT, devices=4)
    assert host.devices == 1 and host.per_device == host.bytes


def test_device_share_against_device_memory_whole_run_against_host(monkeypatch):
    est = memory.estimate(_sharded("mjx", 4096, 64), dims=PUSHT, devices=4)
    gib = 1 << 30
    monkeypatch.setattr(memory, "device_available", lambda: est.per_device + gib)
    monkeypatch.setattr(memory, "host_available", lambda: est.bytes + gib)
    memory.check(est)  # each device holds its share; the host holds everything
    monkeypatch.setattr(memory, "device_available", lambda: est.per_device - gib)
    with pytest.raises(ConfigError, match=r"GiB on one of 4 devices .* more than the free "
                                          r"accelerator memory"):
        memory.check(est)
    monkeypatch.setattr(memory, "device_available", lambda: est.per_device + gib)
    monkeypatch.setattr(memory, "host_available", lambda: est.bytes - gib)
    with pytest.raises(ConfigError, match=r"on each of 4 devices.*available host memory"):
        memory.check(est)


def test_host_available_reads_meminfo():
    avail = memory.host_available()
    assert avail is None or avail > 0
