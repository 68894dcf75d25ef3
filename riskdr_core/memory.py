"""A memory estimate of a run or study, made before anything is compiled or allocated.

The planner rolls out ``B = S · max(R, 1) · K`` (seed, domain, tape) worlds of ``H =
ceil(horizon / dt)`` steps per replan, where ``S`` is the number of seeds run in one call
(1 for ``riskdr run``; a study cell's seeds, or ``study.seed_batch``). The estimate is::

    bytes = BASE[backend] + B · (H · STEP[backend] · (nstate + nu) + WORLD[backend] · world)

* ``nstate`` is the size of MuJoCo's full physics state (``mj_stateSize``), ``nu`` the
  number of controls, ``world`` the bytes of one native ``MjData`` of the task's model
  (``MjData.nbuffer``): the per-world state every backend keeps;
* ``STEP`` (bytes per state number per step) and ``WORLD`` (multiples of ``world``) are
  per-backend constants fitted to the peak resident memory of real Push-T runs on a CPU
  (``/usr/bin/time -f %M riskdr run --no-video --seconds 0.04 --samples K --domains R``) at
  K·R from 16 to 131072, rounded up; ``BASE`` is the process with JAX and MuJoCo loaded
  (and, for the jitted backends, the compiler's peak).

Measured (Push-T, nstate + nu = 15, H = 50, one seed, 2-core CPU): ``mujoco`` 551 MiB at
K·R = 16, 809 MiB at 16384 and 2234 MiB at 131072 (18-22 bytes per world, step and state
number); ``mjx`` 1378 MiB at 16 and 1515 MiB at 16384 (8.6 kB per world). ``warp`` uses
``mjx``'s constants (its device buffers were not measured here).

The limit is the memory available now: ``MemAvailable`` of ``/proc/meminfo`` (else
``os.sysconf``), and for a GPU backend also the accelerator's free memory where JAX reports
it. A run over the limit is refused with both numbers; ``--force-memory`` (``riskdr run``,
``riskdr study``, ``riskdr bench``) runs it anyway.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

from riskdr_core.errors import ConfigError

MiB = 1 << 20
BASE: dict[str, int] = {"mujoco": 600 * MiB, "mjx": 1500 * MiB, "warp": 1500 * MiB}
"""Resident memory of a ``riskdr run`` process apart from the planner's batch."""

STEP: dict[str, float] = {"mujoco": 24.0, "mjx": 12.0, "warp": 12.0}
"""Bytes per (world, step, state number): the rollout's states and controls, float64 on the
host for ``mujoco`` plus the float32 copies its costs are evaluated on; the scanned costs and
controls of ``mjx`` / ``warp``."""

WORLD: dict[str, float] = {"mujoco": 0.0, "mjx": 0.5, "warp": 0.5}
"""Multiples of one ``MjData`` each world keeps alive (``mujoco`` reuses one per thread)."""

GPU_BACKENDS = ("mjx", "warp")


@dataclass(frozen=True)
class Estimate:
    """A memory estimate and what it was computed from."""

    bytes: int
    worlds: int  # B = S · max(R, 1) · K
    steps: int  # H
    backend: str

    def describe(self) -> str:
        return (f"about {self.bytes / 2**30:.1f} GiB ({self.worlds} worlds = seeds x domains "
                f"x samples, {self.steps} steps, backend {self.backend})")


def _dims(cfg: Any) -> tuple[int, int, int]:
    """``(nstate, nu, world bytes)`` of the task's planner model."""
    import mujoco

    from riskdr_core import build, registry

    task = registry.load("tasks", cfg.task.name, **cfg.task.config)
    model = build.check_task_model(task, cfg.planner.dt)
    nstate = int(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS.value))
    return nstate, int(model.nu), int(mujoco.MjData(model).nbuffer)


def estimate(cfg: Any, seeds_per_call: int = 1, dims: tuple[int, int, int] | None = None
             ) -> Estimate:
    """Estimate the peak memory of running ``cfg`` (a ``RunConfig``) ``seeds_per_call`` seeds
    at a time. ``dims`` (``(nstate, nu, world bytes)``) defaults to the task model's."""
    nstate, nu, world = dims if dims is not None else _dims(cfg)
    K, R = cfg.planner.samples, max(cfg.episode.domains, 1)
    H = max(1, math.ceil(cfg.planner.horizon / cfg.planner.dt - 1e-9))
    B = max(1, seeds_per_call) * R * K
    name = cfg.backend.name
    step, per_world = STEP.get(name, max(STEP.values())), WORLD.get(name, max(WORLD.values()))
    base = BASE.get(name, max(BASE.values()))
    total = base + B * (H * step * (nstate + nu) + per_world * world)
    return Estimate(int(total), B, H, name)


def host_available() -> int | None:
    """Bytes of host memory available now (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def device_available() -> int | None:
    """Free bytes of JAX's default accelerator where it reports them (None on a CPU)."""
    import jax

    try:
        dev = jax.devices()[0]
        if dev.platform == "cpu":
            return None
        stats = dev.memory_stats() or {}
    except Exception:  # a backend without memory_stats
        return None
    limit = stats.get("bytes_limit")
    return None if limit is None else int(limit) - int(stats.get("bytes_in_use", 0))


def limit(backend: str) -> tuple[int, str] | None:
    """``(bytes, where)``: the tighter of host and (for a GPU backend) device memory."""
    out: list[tuple[int, str]] = []
    host = host_available()
    if host is not None:
        out.append((host, "available host memory"))
    if backend in GPU_BACKENDS:
        dev = device_available()
        if dev is not None:
            out.append((dev, "free accelerator memory"))
    return min(out) if out else None


def check(est: Estimate, *, force: bool = False, what: str = "this run",
          hint: str = "--force-memory") -> None:
    """Raise :class:`ConfigError` when ``est`` exceeds the memory available (unless force)."""
    if force:
        return
    lim = limit(est.backend)
    if lim is None or est.bytes <= lim[0]:
        return
    raise ConfigError(f"{what} needs {est.describe()}, more than the {lim[1]} "
                      f"({lim[0] / 2**30:.1f} GiB); lower planner.samples / episode.domains"
                      f" (or study.seed_batch), or pass {hint} to run anyway")


def check_study(study: Any, *, force: bool = False) -> Estimate | None:
    """The largest cell estimate of a study (seeds per call = ``study.seed_batch`` or all
    seeds, times ``cells_per_call``); refused like :func:`check`."""
    from riskdr_core import grid

    spec = study.study
    per_call = (spec.seed_batch or len(study.seed_list())) * spec.cells_per_call
    dims: dict[str, tuple[int, int, int]] = {}
    worst: Estimate | None = None
    for cell in grid.expand(study):
        key = cell.config.task.model_dump_json() + str(cell.config.planner.dt)
        if key not in dims:
            dims[key] = _dims(cell.config)
        est = estimate(cell.config, min(per_call, len(study.seed_list())
                                        * spec.cells_per_call), dims[key])
        if worst is None or est.bytes > worst.bytes:
            worst = est
    if worst is not None:
        check(worst, force=force, what="the study's largest cell")
    return worst


def check_run(cfg: Any, *, force: bool = False, seeds_per_call: int = 1,
              what: str = "this run") -> Estimate:
    """Estimate ``cfg`` and refuse it if it cannot fit (see :func:`check`)."""
    est = estimate(cfg, seeds_per_call)
    check(est, force=force, what=what)
    return est
