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

Over ``D`` devices (jittable backends) each device holds a share of the worlds: with
``planner.shard_rollouts`` ``S · max(R, 1) · ceil(K / D)`` (the tapes split), otherwise a
study's seed split ``ceil(S / D) · max(R, 1) · K``. The device's free memory is compared
with one device's share (and ``BASE``), the host's with the whole run, since host devices
(``--xla_force_host_platform_device_count``) share the host's memory.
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

    bytes: int  # the whole run, all devices
    worlds: int  # B = S · max(R, 1) · K
    steps: int  # H
    backend: str
    devices: int = 1  # devices the worlds are split over
    device_bytes: int | None = None  # one device's share (None: all of ``bytes``)

    @property
    def per_device(self) -> int:
        """Bytes one device holds (``bytes`` on one device)."""
        return self.bytes if self.device_bytes is None else self.device_bytes

    def describe(self, per_device: bool = False) -> str:
        size = self.per_device if per_device else self.bytes
        split = f", {self.per_device / 2**30:.1f} GiB on each of {self.devices} devices" \
            if self.devices > 1 and not per_device else ""
        where = f" on one of {self.devices} devices" if per_device and self.devices > 1 else ""
        return (f"about {size / 2**30:.1f} GiB{where} ({self.worlds} worlds = seeds x "
                f"domains x samples, {self.steps} steps, backend {self.backend}{split})")


def _dims(cfg: Any, cache: Any = None, model: Any = None) -> tuple[int, int, int]:
    """``(nstate, nu, world bytes)`` of the task's planner model (``model``: the one already
    resolved; else ``cfg`` is resolved through ``cache``)."""
    import mujoco

    if model is None:
        from riskdr_core.experiment.resolve import resolve

        model = resolve(cfg, cache=cache).planner_model
    nstate = int(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS.value))
    return nstate, int(model.nu), int(mujoco.MjData(model).nbuffer)


def estimate(cfg: Any, seeds_per_call: int = 1, dims: tuple[int, int, int] | None = None,
             devices: int = 1) -> Estimate:
    """Estimate the peak memory of running ``cfg`` (a ``RunConfig``) ``seeds_per_call`` seeds
    at a time over ``devices`` devices (a study's seed split, or the tapes with
    ``planner.shard_rollouts``; host backends use one). ``dims`` (``(nstate, nu, world
    bytes)``) defaults to the task model's."""
    nstate, nu, world = dims if dims is not None else _dims(cfg)
    S, K, R = max(1, seeds_per_call), cfg.planner.samples, max(cfg.episode.domains, 1)
    H = max(1, math.ceil(cfg.planner.horizon / cfg.planner.dt - 1e-9))
    name = cfg.backend.name
    step, per_world = STEP.get(name, max(STEP.values())), WORLD.get(name, max(WORLD.values()))
    base = BASE.get(name, max(BASE.values()))
    D = max(1, int(devices)) if name in GPU_BACKENDS else 1
    one = H * step * (nstate + nu) + per_world * world  # bytes of one world
    B = S * R * K
    if D == 1:
        return Estimate(int(base + B * one), B, H, name)
    shard = S * R * -(-K // D) if cfg.planner.shard_rollouts \
        else -(-S // D) * R * K
    return Estimate(int(base + B * one), B, H, name, D, int(base + shard * one))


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
    """Free bytes of JAX's default accelerator where it reports them (None on a CPU).

    After :func:`keep_jax_on_cpu`: the free bytes of the GPU JAX would otherwise use, from
    ``nvidia-smi``, without starting JAX on it.
    """
    if _JAX_KEPT_ON_CPU:
        from riskdr_core.experiment.config import gpu_present

        return nvidia_free() if gpu_present() else None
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


_JAX_KEPT_ON_CPU = False  # set by keep_jax_on_cpu


def keep_jax_on_cpu() -> None:
    """Run this process's own JAX work on the CPU (call it before anything starts JAX).

    For a process that only drives others (``riskdr bench``'s isolated measurements, a
    study on an out-of-process executor): building a task already runs JAX, and JAX
    starting on a GPU preallocates most of its memory (75 % by default) for this process,
    leaving too little to the processes that compute (MuJoCo Warp's allocations then
    fail). Child processes keep the environment's platforms. The memory checks of this
    process then read the GPU's free memory from ``nvidia-smi`` (:func:`device_available`).
    """
    global _JAX_KEPT_ON_CPU
    import jax

    jax.config.update("jax_platforms", "cpu")
    _JAX_KEPT_ON_CPU = True


def nvidia_free() -> int | None:
    """Free bytes of the first NVIDIA GPU from ``nvidia-smi``, without starting JAX (None
    where there is no ``nvidia-smi`` or it fails)."""
    import shutil
    import subprocess

    exe = shutil.which("nvidia-smi")
    if exe is None:
        return None
    try:
        out = subprocess.run([exe, "--query-gpu=memory.free", "--format=csv,noheader,nounits"],
                             capture_output=True, text=True, timeout=20, check=True).stdout
        return int(out.split()[0]) * 2**20  # MiB
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return None


def limits(backend: str) -> list[tuple[int, str]]:
    """``[(bytes, where)]``: the host's available memory and, for a GPU backend, the
    accelerator's free memory (each where known)."""
    out: list[tuple[int, str]] = []
    host = host_available()
    if host is not None:
        out.append((host, "available host memory"))
    if backend in GPU_BACKENDS:
        dev = device_available()
        if dev is not None:
            out.append((dev, "free accelerator memory"))
    return out


def check(est: Estimate, *, force: bool = False, what: str = "this run",
          hint: str = "--force-memory") -> None:
    """Raise :class:`ConfigError` when ``est`` exceeds the memory available (unless force):
    the whole run against the host's memory, one device's share against the device's."""
    if force:
        return
    for avail, where in sorted(limits(est.backend)):
        device = where == "free accelerator memory"
        need = est.per_device if device else est.bytes
        if need > avail:
            raise ConfigError(
                f"{what} needs {est.describe(per_device=device)}, more than the {where} "
                f"({avail / 2**30:.1f} GiB); lower planner.samples / episode.domains"
                f" (or study.seed_batch), or pass {hint} to run anyway")


def check_study(study: Any, *, force: bool = False) -> Estimate | None:
    """The largest cell estimate of a study (seeds per call = ``study.seed_batch`` or all
    seeds, times ``cells_per_call``); refused like :func:`check`. ``study``: a
    :class:`~riskdr_core.experiment.grid.StudyPlan` (its cells resolved once) or a
    ``StudyConfig`` (planned here)."""
    from riskdr_core.experiment import grid
    plan = study if isinstance(study, grid.StudyPlan) else grid.plan_study(study)
    spec, seeds = plan.execution, plan.seeds
    per_call = (spec.seed_batch or len(seeds)) * spec.cells_per_call
    dims: dict[str, tuple[int, int, int]] = {}
    worst: Estimate | None = None
    for cell in plan.cells:
        key = cell.config.task.model_dump_json() + str(cell.config.planner.dt)
        if key not in dims:
            dims[key] = _dims(cell.config, plan.cache)
        est = estimate(cell.config, min(per_call, len(seeds) * spec.cells_per_call),
                       dims[key], devices=_device_count(cell.config, spec.devices))
        if worst is None or est.per_device > worst.per_device:
            worst = est
    if worst is not None:
        check(worst, force=force, what="the study's largest cell")
    return worst


def _device_count(cfg: Any, devices: int | None) -> int:
    """Local devices a run of ``cfg`` splits over: the first ``devices`` (None: all) for a
    jittable backend, one for a host backend (JAX is only imported for a GPU backend)."""
    if cfg.backend.name not in GPU_BACKENDS:
        return 1
    from riskdr_core.spc.sharding import local_devices

    return len(local_devices(devices))


def check_run(cfg: Any, *, force: bool = False, seeds_per_call: int = 1,
              what: str = "this run", resolved: Any = None) -> Estimate:
    """Estimate ``cfg`` and refuse it if it cannot fit (see :func:`check`). With
    ``planner.shard_rollouts`` the tapes are split over all local devices. ``resolved``:
    ``cfg``'s :class:`~riskdr_core.experiment.resolve.ResolvedRun`, if already made."""
    devices = _device_count(cfg, None) if cfg.planner.shard_rollouts else 1
    dims = _dims(cfg, model=resolved.planner_model) if resolved is not None else None
    est = estimate(cfg, seeds_per_call, dims, devices=devices)
    check(est, force=force, what=what)
    return est


_OOM_MARKS = ("resource_exhausted", "out of memory", "failed to allocate")
OOM_ADVICE = ("a study keeps its finished cells and resumes with smaller calls "
              "(--set study.cells_per_call=1, --set study.seed_batch=N); fewer tapes "
              "(planner.samples) or domains (episode.domains) need less; on a shared GPU, "
              "XLA_PYTHON_CLIENT_MEM_FRACTION bounds JAX's share")
"""What :func:`out_of_memory`'s one-line error advises."""


def out_of_memory(exc: BaseException) -> str | None:
    """The line of ``exc`` that says memory ran out (XLA's ``RESOURCE_EXHAUSTED``, a Warp
    allocation inside an FFI call, ``MemoryError``), at most 200 characters; None for any
    other error (which keeps its traceback)."""
    if isinstance(exc, MemoryError):
        return str(exc).strip() or "MemoryError"
    if not isinstance(exc, RuntimeError):
        return None
    for line in str(exc).splitlines():
        low = line.lower()
        if any(m in low for m in _OOM_MARKS):
            i = min(low.find(m) for m in _OOM_MARKS if m in low)
            part = line[i:].strip()
            return part[:200]
    return None
