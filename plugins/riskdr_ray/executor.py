"""The ``ray`` executor (entry point ``riskdr.executors: ray``).

The driver (the process that calls :func:`riskdr_core.run_study`) starts ``workers`` Ray
actors (one GPU each where the cluster has GPUs, else one CPU each) and hands them the
study's calls (:meth:`riskdr_core.WorkUnit.calls`: the cells of one compile group that one
call runs) one at a time. An actor is a long-lived process: it keeps the compiled episodes
of the groups it ran in its in-process cache, so the driver gives each actor more calls of
the group it ran last, and moves it to another group (compiling that one) only when its
own group has none left. Results come back to the driver, which commits each cell into the
results directory: workers need no shared filesystem.

Faults: a call whose actor dies (its process killed, its node lost) is resubmitted to a
fresh actor, up to ``max_retries`` times; the driver commits each cell once and drops a
duplicate result. An exception raised by the call itself (a bad config) is raised in the
driver as is, and nothing more is submitted.
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from pydantic import Field

import riskdr_core as rd
from riskdr_ray import watchdog

INSTALL_HINT = 'executor "ray" needs Ray: pip install "riskdr[ray]"'


class RayConfig(rd.PluginConfig):
    """Options of the ``ray`` executor (each is also a ``riskdr study`` flag, its
    ``json_schema_extra["cli"]``)."""

    address: str | None = Field(
        None, description="Ray cluster to join ('auto', 'HOST:6379' or 'ray://HOST:10001'); "
                          "default: RAY_ADDRESS if set, else a new local cluster",
        json_schema_extra={"cli": "--ray-address"})
    workers: int | None = Field(
        None, ge=1, description="worker actors (default: as many as the cluster's GPUs "
                                "allow, else one per CPU; never more than calls to run)",
        json_schema_extra={"cli": "--workers"})
    gpus_per_worker: float | None = Field(
        None, ge=0, description="GPUs per worker (default: 1 where the cluster has GPUs, "
                                "else 0); 0.5 puts two workers on each GPU",
        json_schema_extra={"cli": "--gpus-per-worker"})
    cpus_per_worker: float = Field(1.0, gt=0, description="CPUs reserved per worker",
                                   json_schema_extra={"cli": "--cpus-per-worker"})
    max_retries: int = Field(
        3, ge=0, description="resubmissions of a call whose worker died",
        json_schema_extra={"cli": "--max-retries"})


class CellWorker:
    """A Ray actor that runs calls of a study in its own process (compiled episodes stay
    warm across the calls it gets)."""

    def __init__(self, env: dict[str, str]):
        os.environ.update(env)  # before JAX starts its backends in this process
        if "JAX_COMPILATION_CACHE_DIR" in env:
            import jax

            jax.config.update("jax_compilation_cache_dir", env["JAX_COMPILATION_CACHE_DIR"])
            jax.config.update("jax_persistent_cache_min_compile_time_secs",
                              float(env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

    def pid(self) -> int:
        return os.getpid()

    def run(self, unit: rd.WorkUnit) -> list[rd.CellResult]:
        return list(rd.run_unit(unit))


def _worker_env(gpus: float) -> dict[str, str]:
    import jax

    env = {}
    cache = jax.config.jax_compilation_cache_dir
    if cache:  # the driver's persistent compilation cache (a shared path on a cluster)
        env["JAX_COMPILATION_CACHE_DIR"] = cache
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(
            jax.config.jax_persistent_cache_min_compile_time_secs)
    if os.environ.get("XLA_FLAGS"):  # e.g. host devices: the same partitioning as locally
        env["XLA_FLAGS"] = os.environ["XLA_FLAGS"]
    if 0 < gpus < 1:  # several workers share a GPU: JAX must not take 75 % of it each
        env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{0.9 * gpus:.3f}"
    return env


def _make_run(cfg: RayConfig) -> Callable[..., None]:
    def run(units: Sequence[rd.WorkUnit], commit: Callable[[rd.CellResult], bool],
            log: Callable[[str], None]) -> None:
        import ray
        from ray import exceptions as rex

        started = not ray.is_initialized()
        guard = None
        if started:
            t0 = time.time()
            ray.init(address=cfg.address, log_to_driver=False, logging_level="WARNING",
                     configure_logging=False)
            # a local cluster started here (processes of this driver's): it ends with the
            # driver, even a killed one (a cluster joined at an address has none)
            guard = watchdog.start(watchdog.new_children(t0))
        actors: list[Any] = []
        try:
            queues: dict[int, deque[tuple[rd.WorkUnit, int]]] = {
                u.group_index: deque((c, 0) for c in u.calls()) for u in units}
            total = sum(len(q) for q in queues.values())
            res = ray.cluster_resources()
            gpus = cfg.gpus_per_worker
            if gpus is None:
                gpus = 1.0 if res.get("GPU", 0) > 0 else 0.0
            n = cfg.workers or max(1, int(res.get("GPU", 0) / gpus) if gpus else
                                   int(res.get("CPU", 1) / cfg.cpus_per_worker))
            n = min(n, total)
            remote = ray.remote(CellWorker).options(
                num_cpus=cfg.cpus_per_worker, num_gpus=gpus, max_restarts=0,
                max_task_retries=0)
            env = _worker_env(gpus)

            def spawn() -> Any:
                return remote.remote(env)

            actors = [spawn() for _ in range(n)]
            log(f"ray: {n} worker(s) ({gpus:g} GPU, {cfg.cpus_per_worker:g} CPU each) for "
                f"{total} call(s) in {len(queues)} group(s)")
            affinity: dict[int, int | None] = dict.fromkeys(range(n))  # last group run
            on_group: dict[int, int] = dict.fromkeys(queues, 0)  # calls in flight
            inflight: dict[Any, tuple[int, int, rd.WorkUnit, int]] = {}
            busy: set[int] = set()

            def pick(w: int) -> int | None:
                g = affinity[w]
                if g is not None and queues[g]:
                    return g  # its compiled episode is warm
                left = [h for h in queues if queues[h]]
                warm = {affinity[v] for v in range(n) if v != w}
                cold = [h for h in left if on_group[h] == 0 and h not in warm]
                if cold:
                    return cold[0]
                # join a group that others run only where calls wait for them (a second
                # compile of the group pays off only then), or where its workers are idle
                wait = [h for h in left if len(queues[h]) > on_group[h]
                        or not any(affinity[v] == h and v in busy for v in range(n))]
                return max(wait, key=lambda h: len(queues[h])) if wait else None

            def submit_idle() -> None:
                for w in range(n):
                    if w in busy:
                        continue
                    g = pick(w)
                    if g is None:
                        continue
                    unit, tries = queues[g].popleft()
                    affinity[w] = g
                    on_group[g] += 1
                    busy.add(w)
                    inflight[actors[w].run.remote(unit)] = (w, g, unit, tries)

            submit_idle()
            while inflight:
                (ref,), _ = ray.wait(list(inflight), num_returns=1)
                w, g, unit, tries = inflight.pop(ref)
                busy.discard(w)
                on_group[g] -= 1
                try:
                    results = ray.get(ref)
                except rex.RayActorError as exc:
                    ids = ", ".join(c.id for c in unit.cells)
                    if tries >= cfg.max_retries:
                        raise rd.RiskdrError(
                            f"ray: the worker running cell(s) {ids} died {tries + 1} times "
                            f"({type(exc).__name__}); giving up (max_retries="
                            f"{cfg.max_retries}); finished cells are saved") from None
                    log(f"note: ray worker {w} died running cell(s) {ids} "
                        f"({type(exc).__name__}); resubmitting to a new worker")
                    queues[g].appendleft((unit, tries + 1))
                    ray.kill(actors[w], no_restart=True)
                    actors[w] = spawn()
                    affinity[w] = None
                    submit_idle()
                    continue
                except rex.RayTaskError as exc:  # the call raised: re-raise its own error
                    cause = exc.cause
                    raise (cause if isinstance(cause, BaseException) else exc) from None
                for r in results:
                    commit(r)  # False (dropped) for a cell committed before
                submit_idle()
            left = sum(len(q) for q in queues.values())
            if left:  # never expected: every queued call has a worker that will take it
                raise rd.RiskdrError(f"ray: {left} call(s) were never run")
        finally:
            for a in actors:
                ray.kill(a, no_restart=True)
            if started:
                ray.shutdown()
            watchdog.stop(guard)  # ends what ray.shutdown left of the local cluster

    return run


@rd.plugin(RayConfig, summary="Run the study's calls on Ray actors (GPUs, machines)")
def ray(config: RayConfig) -> rd.Executor:
    """Run the study's calls on Ray actors, one GPU (or CPU) each."""
    try:
        import ray as _ray  # noqa: F401
    except ImportError:
        raise rd.ConfigError(INSTALL_HINT) from None
    return rd.Executor(name="ray", run=_make_run(config),
                       summary="Ray actors, one GPU or CPU each", in_process=False)
