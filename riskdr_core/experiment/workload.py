"""An up-front estimate of a run's or a study's wall time and output size, made before
anything is compiled (beside the memory estimate of :mod:`riskdr_core.experiment.memory`).

**Time.** The planner's rollouts dominate. Each replan of a call of ``S`` seeds rolls out
``worlds = S · max(R, 1) · K`` (seed, domain, tape) worlds ``H = ceil(horizon / dt)``
planner steps, ``iterations`` times, then steps the true model ``exec_steps =
replan_period / exec_dt`` times per seed; an episode has ``N = seconds / replan_period``
replans. With the constants (:class:`Cost`) of the backend on its device::

    seconds = compile · groups + Σ_calls N · (iterations · (floor + worlds · H · step)
                                             + S · exec_steps · step)

``step`` is the time of one world-step at large batches; for ``mujoco`` it is core-seconds,
shared by the cores this process may use. ``floor`` is what a replan costs whatever its
size (the host loop's jitted stages, a GPU's launch latency). The constants were measured
on Push-T (:data:`COSTS` says where); the other tasks' steps take up to 1.6× as long on
``mujoco`` and 5× on ``mjx`` on a CPU, so the estimate is a rough one, made to catch sizes
that are off by orders of magnitude (``--seconds 10000000``: over a year).

**Output size.** What the run writes, from the files' own layout:

* ``riskdr run``: ``trajectory.npz`` (per replan: ``time`` and ``planning_ms`` float64;
  ``qpos (nq)``, ``ctrl (nu)``, ``cost``, one value per declared error, ``best_score``,
  ``nonfinite`` 4 bytes each; ``all_nonfinite`` one byte), the vector ``errors.pdf`` (one
  point per replan and error) and ``episode.mp4`` (one frame per replan);
* ``riskdr view``: the same plus ``traces.npz``, per replan ``positions (K, R, H + 1,
  nsite, 3)`` float16, ``costs (K, R)``, ``scores (K,)`` float32 (before compression);
* ``riskdr study``: per cell its curves ``time (N,)`` and ``cost``, ``<name>_error (S,
  N)`` float64, twice (``cells/<id>.npz`` and ``curves.npz``), its trials' rows, and the
  vector Fig. 2b (one point per replan, error and cell).

**Bounds.** :func:`check` refuses an estimate over :data:`TIME_BOUND_S` (a day) or an output
over :data:`OUTPUT_BOUND` or over the free space where it goes, with one line naming the
estimate, the bound and the flag that runs it anyway (``riskdr run --force``, ``riskdr
study --force-size``). No shipped preset or example comes near either
(``tests/test_workload.py``).
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError
from riskdr_core.user_paths import path_kind

GiB = 1 << 30
TIME_BOUND_S = 24 * 3600.0
"""Runs estimated to take longer are refused without the force flag."""

OUTPUT_BOUND = 10 * GiB
"""Runs estimated to write more are refused without the force flag."""


@dataclass(frozen=True)
class Cost:
    """Seconds a backend spends on one kind of device (see the module docstring)."""

    step: float  # one world, one planner step, at large batches
    floor: float  # one planner iteration of one call, whatever its size
    compile: float  # one compile group
    per_core: bool = False  # ``step`` is core-seconds, shared by the usable cores


COSTS: dict[tuple[str, str], Cost] = {
    # docs/performance.md, "Every task" (2-core AMD EPYC, 2026-12-21): pusht, K = 128, R = 4,
    # 252k steps/s on both cores (7.9 core-µs a step); the host loop's replan costs 3-5 ms
    # over its physics (riskdr 0.3, same page); compiles in 0.5-1.6 s.
    ("mujoco", "cpu"): Cost(step=7.9e-6, floor=4e-3, compile=1.0, per_core=True),
    # same table: pusht, 108-118k steps/s (one XLA CPU device); compiles in 14.5-52.7 s.
    ("mjx", "cpu"): Cost(step=9.0e-6, floor=1e-3, compile=20.0),
    # "Every task on one H200": pusht, 18.1 ms a replan at 2,048 worlds and 27.5 ms at
    # 8,192 (50 steps): 3.1e-8 s a step over a 15 ms intercept.
    ("mjx", "gpu"): Cost(step=3.1e-8, floor=15e-3, compile=20.0),
    # "The paper preset" (one H100): 37-38M steps/s from 245,760 worlds on, 26 ms a replan
    # of 2,560 worlds; compiles in 14.7-21.8 s.
    ("warp", "gpu"): Cost(step=2.6e-8, floor=20e-3, compile=20.0),
}

# Bytes of the files, per replan unless said otherwise (the module docstring; measured on
# `riskdr run` of pusht at 10 and 100 replans: trajectory.npz 65 B, errors.pdf 17.7 B for
# its two errors, episode.mp4 140 B a frame at 320 x 240, the rest about 50 kB).
PDF_POINT = 9
VIDEO_FRAME = 1024  # 7x the Push-T frames measured: room for busier scenes
RUN_FIXED = 128 << 10  # config.json, metrics.json, errors.png, the files' headers
TRIAL_ROW = 1024  # one trial in cells/<id>.json, trials.csv and trials.parquet
STUDY_FIXED = 4 << 20  # study.json, summary.md, paired.csv, the figures' PNGs, report.html


@dataclass(frozen=True)
class Workload:
    """An estimate of a run's wall time and of the bytes it writes."""

    seconds: float
    bytes: int
    detail: str  # what the estimate counted, for the message


def duration(seconds: float) -> str:
    """``"42 s"``, ``"3.5 min"``, ``"24 h"``, ``"31 days"``, ``"1.2e+04 years"``."""
    for unit, size, least in (("years", 365 * 86400.0, 2), ("days", 86400.0, 2),
                              ("h", 3600.0, 1), ("min", 60.0, 1)):
        if seconds >= least * size:
            value = seconds / size
            return f"{value:.2g} {unit}" if value >= 1e4 else f"{value:.3g} {unit}"
    return f"{seconds:.0f} s"


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def backend_cost(name: str, jittable: bool) -> Cost:
    """The :class:`Cost` of backend ``name`` where this process runs it: ``warp`` on a GPU,
    a jittable backend on JAX's device (another jittable backend as ``mjx``), a host
    backend as ``mujoco``."""
    if not jittable:
        return COSTS.get((name, "cpu"), COSTS["mujoco", "cpu"])
    if name == "warp":
        return COSTS["warp", "gpu"]
    from riskdr_core.experiment import memory

    device = "gpu" if memory.device_available() is not None else "cpu"  # None: a CPU
    return COSTS.get((name, device), COSTS["mjx", device])


def _steps(cfg: Any) -> int:
    """``H``: planner steps over the horizon."""
    return max(1, math.ceil(cfg.planner.horizon / cfg.planner.dt - 1e-9))


def _seconds(cost: Cost, cfg: Any, seeds: int, calls: float) -> float:
    """Wall seconds of ``seeds`` trials of ``cfg`` (a ``RunConfig``) run in ``calls`` calls,
    without compiling (``calls`` may be a fraction: cells that share a call)."""
    from riskdr_core.episode.core import EpisodeSpec

    spec = EpisodeSpec.from_config(cfg.episode)
    K, R, iters = cfg.planner.samples, max(cfg.episode.domains, 1), cfg.planner.iterations
    step = cost.step / usable_cores() if cost.per_core else cost.step
    steps = seeds * (iters * R * K * _steps(cfg) + spec.exec_steps)  # per replan, all calls
    return spec.num_replans * (iters * cost.floor * calls + steps * step)


def _dims(resolved: Any) -> tuple[int, int, int, int]:
    """``(nq, nu, declared errors, trace sites)`` of a resolved run's planner model (trace
    sites as ``riskdr view`` resolves them: the task's, else every body but the world)."""
    m, task = resolved.planner_model, resolved.task
    return (int(m.nq), int(m.nu), len(task.error_specs),
            len(task.trace_sites) or int(m.nbody) - 1)


def run_workload(resolved: Any, *, video: bool = True, traces: bool = False) -> Workload:
    """The estimate of ``riskdr run`` of a resolved run (a
    :class:`~riskdr_core.experiment.resolve.ResolvedRun`); ``traces``: of ``riskdr view``,
    which also rolls each replan's tapes out again in native MuJoCo and writes them."""
    from riskdr_core.episode.core import EpisodeSpec

    cfg = resolved.config
    cost = backend_cost(cfg.backend.name, resolved.backend.jittable)
    seconds = cost.compile + _seconds(cost, cfg, 1, 1)
    nq, nu, errors, sites = _dims(resolved)
    N = EpisodeSpec.from_config(cfg.episode).num_replans
    per_replan = 8 + 8 + 4 * (nq + nu + 1 + errors + 1 + 1) + 1 + PDF_POINT * errors
    if video:
        per_replan += VIDEO_FRAME
    if traces:
        K, R = cfg.planner.samples, max(cfg.episode.domains, 1)
        per_replan += K * R * ((_steps(cfg) + 1) * sites * 3 * 2 + 4) + 4 * K + 4
        seconds += _seconds(COSTS["mujoco", "cpu"], cfg, 1, 1)  # the tracer's rollouts
    return Workload(seconds, RUN_FIXED + N * per_replan,
                    f"{N} replans of K = {cfg.planner.samples} tapes in "
                    f"R = {cfg.episode.domains} domains, backend {cfg.backend.name}")


def study_workload(plan: Any) -> Workload:
    """The estimate of a whole study (a :class:`~riskdr_core.experiment.grid.StudyPlan`:
    every cell of its grid, finished or not)."""
    from riskdr_core.episode.core import EpisodeSpec
    from riskdr_core.experiment.build import static_key
    from riskdr_core.experiment.resolve import resolve

    spec, S = plan.execution, len(plan.seeds)
    batch = spec.seed_batch or S
    seconds, size, groups = 0.0, STUDY_FIXED, {}
    known: dict[str, tuple[Cost, bool, int]] = {}  # by task, timestep and backend
    for cell in plan.cells:
        cfg = cell.config
        key = f"{cfg.task.model_dump_json()} {cfg.planner.dt} {cfg.backend.model_dump_json()}"
        if key not in known:
            resolved = resolve(cfg, cache=plan.cache)
            jittable = resolved.backend.jittable
            known[key] = (backend_cost(cfg.backend.name, jittable), jittable,
                          _dims(resolved)[2])
        cost, jittable, errors = known[key]
        groups[static_key(cfg)] = cost.compile
        per_call = spec.cells_per_call if jittable else 1
        seconds += _seconds(cost, cfg, S, math.ceil(S / batch) / per_call)
        N = EpisodeSpec.from_config(cfg.episode).num_replans
        curves = 8 * N + 8 * (1 + errors) * S * N
        size += 2 * curves + TRIAL_ROW * S + PDF_POINT * 3 * (1 + errors) * N
    seconds += sum(groups.values())
    return Workload(seconds, size, f"{len(plan.cells)} cells x {S} seeds, "
                                   f"{len(groups)} compile group(s)")


def _nearest_existing(out: str | Path) -> Path:
    """``out`` if it exists, else its nearest existing parent (where it would be made)."""
    p = Path(out).absolute()
    while path_kind(p, "output directory") == "missing" and p != p.parent:
        p = p.parent
    return p


def free_space(out: str | Path) -> int | None:
    """Free bytes of the filesystem ``out`` is (or would be) on; None if unknown."""
    try:
        return shutil.disk_usage(_nearest_existing(out)).free
    except OSError:
        return None


def _unwritable(out: str | Path) -> str | None:
    """Why nothing can be written at ``out`` (its nearest existing folder refuses a new
    file: a read-only or virtual filesystem, no permission); None if it can be."""
    import tempfile

    p = _nearest_existing(out)
    try:
        with tempfile.TemporaryFile(dir=p):
            return None
    except OSError as exc:
        return f"a new file in {str(p)!r} fails: {exc.strerror or type(exc).__name__}"


def check(est: Workload, out: str | Path, *, force: bool = False, what: str = "this run",
          hint: str = "--force", lower: str = "episode.seconds") -> None:
    """Raise :class:`ConfigError` (one line) when ``est`` takes longer than
    :data:`TIME_BOUND_S` or writes more than :data:`OUTPUT_BOUND` or the free space at
    ``out`` (unless ``force``); ``lower`` names what to lower."""
    if force:
        return
    if est.seconds > TIME_BOUND_S:
        raise ConfigError(
            f"{what} would take about {duration(est.seconds)} ({est.detail}), more than the "
            f"bound of {duration(TIME_BOUND_S)}; lower {lower}, or pass {hint} to run it "
            "anyway")
    free = free_space(out)
    for bound, where in ((OUTPUT_BOUND, "the bound of"),
                         (free, f"the free space at {str(out)!r},")):
        if bound is not None and est.bytes > bound:
            if bound is free and (why := _unwritable(out)) is not None:
                raise ConfigError(f"cannot write at {str(out)!r}: {why}")  # not a full disk
            raise ConfigError(
                f"{what} would write about {est.bytes / GiB:.1f} GiB ({est.detail}), more "
                f"than {where} {bound / GiB:.1f} GiB; lower {lower}, or pass {hint} to run "
                "it anyway")


__all__ = ["COSTS", "OUTPUT_BOUND", "TIME_BOUND_S", "Cost", "Workload", "backend_cost",
           "check", "duration", "free_space", "run_workload", "study_workload",
           "usable_cores"]
