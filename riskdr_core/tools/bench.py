"""Planner-step benchmark: one replan against the raw physics of the same size.

Workload (defaults = the paper's Push-T setup): predictive sampling, ``K = 128`` tapes,
0.5 s horizon (``H = 50`` planner steps of 10 ms), 6 zero-order knots, ``R`` domains drawn
by the task's sampler, from a fixed state (seed 1's initial state and domains).

Per measurement (one backend, ``K``, ``R``):

* ``compile_s``: the first replan call (tracing + compilation + one run);
* ``replan_ms_*``: median / p10 / p90 wall time of one planner step (jitted
  ``planner.step`` for jittable backends; jitted propose → host rollout → jitted update for
  host backends), fresh sampling key each call;
* ``floor_ms_median``: the **physics floor**: the same ``K·R`` rollouts of ``H`` steps with
  no sampling and no costs: the rollout's own ``physics``
  (:attr:`riskdr_core.Rollout.physics`; MJX: a jitted ``vmap`` over domains × tapes of a
  ``lax.scan`` of ``mjx.step``; MuJoCo: one ``mujoco.rollout`` call; Warp: the same FFI
  call); a backend without one is its own floor (``run``, costs included);
* ``floor_ratio = replan / floor`` (1 = no planning overhead; per iteration when
  ``iterations > 1``), the median over the timed repeats of the ratio of each replan to the
  floor call right after it, which cancels most of a shared machine's load changes;
* ``steps_per_s = K·R·H / replan``;
* ``devices``: the devices one replan runs on; with ``shard_rollouts`` (jittable backends,
  ``planner.shard_rollouts``) the replan's ``K`` tapes, and the floor's, are split over all
  local devices (``devices`` limits them to the first N), otherwise one device;
* ``jax_peak_mb`` / ``warp_peak_mb``: peak device memory of the measuring process (MiB):
  JAX's allocator's ``peak_bytes_in_use`` (not its preallocated pool) and Warp's CUDA
  memory pool (the ``warp`` backend's model, data and buffers live there, outside JAX);
  ``None`` where the platform keeps no such statistic (JAX on CPU; Warp not run on CUDA).

Replan and floor calls alternate, so both see the same machine load, and the floor of each
call steps exactly the tapes that replan sampled (same contacts, same physics work).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.experiment.config import gpu_present
from riskdr_core.spc.planner import iteration_keys

DEFAULT_DOMAINS: tuple[int, ...] = (1, 4, 16, 32)
DEFAULT_BACKENDS: tuple[str, ...] = ("mjx", "mujoco")
"""Backends measured by default; :func:`default_backends` adds ``warp`` on a GPU."""


def default_backends() -> tuple[str, ...]:
    """:data:`DEFAULT_BACKENDS`, plus ``warp`` where MuJoCo Warp is installed and a CUDA
    GPU is present (on CPU Warp's kernels run serially: correct, but no benchmark)."""
    import importlib.util

    has_warp = importlib.util.find_spec("mujoco_warp") is not None
    return (*DEFAULT_BACKENDS, "warp") if has_warp and gpu_present() else DEFAULT_BACKENDS


def cpu_name() -> str:
    """The CPU's model name and core count, e.g. ``"AMD EPYC 9B14 (2 cores)"``."""
    name = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    name = name or platform.processor() or platform.machine()
    return f"{name} ({os.cpu_count()} cores)"


def peak_memory_mb() -> dict[str, float | None]:
    """Peak device memory of this process so far, MiB (see the module docstring):
    ``{"jax_peak_mb": ..., "warp_peak_mb": ...}``, each ``None`` where not measured."""
    import sys

    out: dict[str, float | None] = {"jax_peak_mb": None, "warp_peak_mb": None}
    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # some platforms raise instead of returning None
        stats = {}
    if "peak_bytes_in_use" in stats:
        out["jax_peak_mb"] = stats["peak_bytes_in_use"] / 2**20
    wp = sys.modules.get("warp")  # only if the backend imported it: never import it here
    if wp is not None:
        try:
            if wp.is_cuda_available() and wp.is_mempool_enabled("cuda:0"):
                out["warp_peak_mb"] = wp.get_mempool_used_mem_high("cuda:0") / 2**20
        except Exception:  # Warp builds without these queries
            pass
    return out


def _percentiles(times_s: Sequence[float]) -> tuple[float, float, float]:
    t = np.asarray(times_s, float) * 1e3
    return float(np.median(t)), float(np.percentile(t, 10)), float(np.percentile(t, 90))


def workload(backend: str, samples: int, domains: int, horizon: float, knots: int,
             backend_config: dict[str, Any] | None, iterations: int,
             task: str = "pusht", shard_rollouts: bool = False,
             devices: int | None = None, task_config: dict[str, Any] | None = None
             ) -> dict[str, Any]:
    """The benchmark's planner, seed 1's state and domains, params and plan key (a dict).

    ``task`` is a registered task name (with ``task_config``, its plugin config; default:
    the task's defaults); its default sampler draws the domains;
    ``shard_rollouts`` splits the tapes over the first ``devices`` local devices.
    """
    from riskdr_core.episode.core import seed_setup, theta_fields
    from riskdr_core.experiment import build
    from riskdr_core.experiment.config import validate_run
    from riskdr_core.experiment.resolve import resolve

    cfg = validate_run({
        "task": {"name": task, "config": dict(task_config or {})},
        "backend": {"name": backend, "config": dict(backend_config or {})},
        "algorithm": {"name": "predictive_sampling", "config": {"sigma": 0.4}},
        "planner": {"samples": samples, "horizon": horizon, "knots": knots,
                    "interpolation": "zero", "iterations": iterations,
                    "shard_rollouts": shard_rollouts},
        "episode": {"domains": domains}, "seed": 1})
    comps = resolve(cfg)
    planner, mj_model = build.build_planner(cfg, comps.risks, comps, devices)
    # seed 1's initial state, domains and plan key: the episodes' seed tree
    fields = theta_fields(comps.sampler, mj_model)
    setup = seed_setup(planner, comps.sampler, comps.episode_spec, mj_model, fields,
                       jax.random.PRNGKey(1))
    qpos, qvel, theta, k_plan = setup.qpos0, setup.qvel0, setup.theta_domains, setup.plan_key
    params = planner.default_params()
    return {"cfg": cfg, "planner": planner, "mj_model": mj_model, "qpos": qpos,
            "qvel": qvel, "theta": theta, "params": params, "key": k_plan}


def call_keys(key: jax.Array, n: int) -> list[jax.Array]:
    """One sampling key per call, made before timing (fresh samples, no key op timed)."""
    return list(jax.random.split(key, n))


def replan_tapes(planner: Any, state: Any, params: Any, keys: list[jax.Array]
                 ) -> list[jax.Array]:
    """The controls ``(K, H, nu)`` that the first iteration of replan ``i`` rolls out
    (:func:`jitted_replan`'s first iteration key of ``keys[i]``): the floor of call ``i``
    steps exactly these tapes, so both see the same contacts."""
    iters = planner.spec.iterations
    propose = jax.jit(lambda s, p, k: planner.propose(s, p, iteration_keys(k, iters)[0]))
    return [jax.block_until_ready(propose(state, params, k)[1]) for k in keys]


def jitted_replan(planner: Any) -> Callable[..., Any]:
    """``replan(state, params, models, qpos, qvel, key)``: one jitted :meth:`Planner.step`
    of a jittable backend's rollout, ``key`` split into the iteration keys."""
    iters = planner.spec.iterations

    def one_replan(state: Any, params: Any, models: Any, qpos: Any, qvel: Any, key: Any
                   ) -> Any:
        return planner.step(state, params, planner.evaluator(models, qpos, qvel, params),
                            iteration_keys(key, iters))

    return jax.jit(one_replan)


def _device(mesh: Any) -> str:
    dev = jax.devices()[0]
    device = f"{dev.platform}: {cpu_name()}" if dev.platform == "cpu" else \
        f"{dev.platform}: {dev.device_kind}"
    if mesh is not None:
        device += f", tapes split over {mesh.size} devices"
    return device


def _jit_calls(w: dict[str, Any]) -> tuple[Callable[[int], Any], Callable[[int], Any], str]:
    """A jittable backend: the jitted replan, and its rollout's ``physics`` as the floor
    (a backend without one is its own floor: ``run``, costs included)."""
    from riskdr_core.spc.sharding import replicate

    planner = w["planner"]
    rollout = planner.rollout
    models = rollout.prepare(w["theta"])
    params = w["params"]
    state = planner.init(params)
    qpos, qvel = jnp.asarray(w["qpos"]), jnp.asarray(w["qvel"])
    keys = w["keys"]
    # every input replicated over the mesh the tapes are split over (if sharded)
    models, params, state, qpos, qvel, keys = replicate(
        (models, params, state, qpos, qvel, keys), rollout.mesh)

    step = jitted_replan(planner)

    def replan(i: int) -> Any:
        return jax.block_until_ready(step(state, params, models, qpos, qvel, keys[i]))

    tapes = replan_tapes(planner, state, params, keys)
    if rollout.physics is not None:
        bare = jax.jit(rollout.physics)

        def floor(i: int) -> Any:
            return jax.block_until_ready(bare(models, qpos, qvel, tapes[i]))
    else:
        run = jax.jit(rollout.run)

        def floor(i: int) -> Any:
            return jax.block_until_ready(run(models, qpos, qvel, tapes[i], params.task))

    return replan, floor, _device(rollout.mesh)


def _host_calls(w: dict[str, Any]) -> tuple[Callable[[int], Any], Callable[[int], Any], str]:
    """A host backend: the replan with jitted stages, and its stepper's ``physics`` as the
    floor (without one, ``run`` is)."""
    from riskdr_core.episode.host import host_plan_step

    planner = w["planner"]
    rollout = planner.rollout
    models = rollout.prepare(w["theta"])
    params = w["params"]
    state = planner.init(params)
    qpos = np.asarray(w["qpos"], np.float64)
    qvel = np.asarray(w["qvel"], np.float64)

    keys = w["keys"]

    iters = [iteration_keys(k, planner.spec.iterations) for k in keys]

    def replan(i: int) -> Any:
        return jax.block_until_ready(host_plan_step(planner, state, params, models, qpos,
                                                    qvel, iters[i]))

    tapes = replan_tapes(planner, state, params, keys)
    run, physics = rollout.run, rollout.physics
    if physics is None:  # a third-party host backend: its run is the floor
        def floor(i: int) -> Any:
            return jax.block_until_ready(run(models, qpos, qvel, tapes[i], params.task))
    else:
        from riskdr_core.spc.rollout import full_state

        init = full_state(w["mj_model"], qpos, qvel)[None]
        ctrls = [np.asarray(u, np.float64)[None] for u in tapes]

        def floor(i: int) -> Any:
            return physics([models], init, ctrls[i])

    threads = rollout.threads
    device = f"cpu: {cpu_name()}" + (f", {threads} threads" if threads is not None else "")
    return replan, floor, device


def measure(backend: str, samples: int = 128, domains: int = 4, repeats: int = 10, *,
            horizon: float = 0.5, knots: int = 6, iterations: int = 1,
            backend_config: dict[str, Any] | None = None, task: str = "pusht",
            shard_rollouts: bool = False, devices: int | None = None,
            task_config: dict[str, Any] | None = None) -> dict[str, Any]:
    """One measurement (see the module docstring); returns a JSON-ready dict."""
    from riskdr_core.spc.sharding import rollout_mesh

    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    w = workload(backend, samples, domains, horizon, knots, backend_config, iterations, task,
                 shard_rollouts, devices, task_config)
    w["keys"] = call_keys(w["key"], repeats + 2)
    planner = w["planner"]
    jittable = planner.rollout.jittable
    mesh = rollout_mesh(planner.rollout)
    replan, floor, device = (_jit_calls if jittable else _host_calls)(w)
    t0 = time.perf_counter()
    replan(0)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    floor(0)
    floor_compile_s = time.perf_counter() - t0
    replan(1)  # one warm call each before timing
    floor(1)
    rt, ft = [], []
    for i in range(repeats):
        t0 = time.perf_counter()
        replan(2 + i)
        rt.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        floor(2 + i)  # the same tapes as that replan
        ft.append(time.perf_counter() - t0)
    med, p10, p90 = _percentiles(rt)
    fmed, fp10, fp90 = _percentiles(ft)
    R = max(domains, 1)
    H = planner.spec.num_steps
    steps = samples * R * H * planner.spec.iterations
    return {
        "task": task, **({"task_config": dict(task_config)} if task_config else {}),
        "backend": backend, "samples": samples, "domains": domains, "horizon_steps": H,
        "knots": knots, "iterations": planner.spec.iterations, "repeats": repeats,
        "replan_ms_median": med, "replan_ms_p10": p10, "replan_ms_p90": p90,
        "compile_s": compile_s, "steps_per_s": steps / (med * 1e-3),
        "floor_ms_median": fmed, "floor_ms_p10": fp10, "floor_ms_p90": fp90,
        "floor_compile_s": floor_compile_s,
        # pairs of adjacent calls see the same machine load: the median of their ratios
        "floor_ratio": float(np.median(np.asarray(rt) / np.asarray(ft)))
        / planner.spec.iterations,
        "device": device, "shard_rollouts": shard_rollouts,
        "devices": [str(d) for d in (mesh.devices.flat if mesh is not None
                                     else jax.devices()[:1])],
        **peak_memory_mb(),
        "jax": jax.__version__, "backend_config": dict(backend_config or {}),
        "backend_choices": (planner.rollout.choices() if planner.rollout.describe
                            else {}),
    }


_MARK = "@@riskdr-bench@@"
_CHILD = ("import json, sys\n"
          "from riskdr_core.tools.bench import measure\n"
          "kw = json.loads(sys.argv[1])\n"
          f"print({_MARK!r} + json.dumps(measure(**kw)), flush=True)\n")


def failed(backend: str, samples: int, domains: int, error: str) -> dict[str, Any]:
    """The row of a measurement that did not finish: timings ``None`` plus ``error``."""
    row: dict[str, Any] = {"backend": backend, "samples": samples, "domains": domains}
    for k in ("replan_ms_median", "replan_ms_p10", "replan_ms_p90", "compile_s",
              "steps_per_s", "floor_ms_median", "floor_ms_p10", "floor_ms_p90",
              "floor_ratio", "jax_peak_mb", "warp_peak_mb"):
        row[k] = None
    # the parent process never starts JAX's backend (see gpu_present): name the host only
    where = "a CUDA GPU host" if gpu_present() else "cpu"
    row.update(device=f"{where}: {cpu_name()}", jax=jax.__version__, error=error)
    return row


def measure_isolated(timeout: float | None = None, **kwargs: Any) -> dict[str, Any]:
    """:func:`measure` in a fresh Python process, killed after ``timeout`` seconds.

    Isolates compiles and memory between measurements and survives a hung runtime (e.g.
    :data:`~riskdr_core.spc.rollout.LAPACK_MIN_WORK`); a measurement that fails or times out
    gives :func:`failed`.
    """
    import json
    import subprocess
    import sys

    env = os.environ.copy()
    cache = jax.config.jax_compilation_cache_dir
    if cache:  # the parent's --persistent-cache
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(
            jax.config.jax_persistent_cache_min_compile_time_secs)
    who = (kwargs["backend"], kwargs.get("samples", 128), kwargs.get("domains", 4))
    try:
        proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(kwargs)],
                              capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return failed(*who, f"timed out after {timeout:g} s")
    for line in proc.stdout.splitlines():
        if line.startswith(_MARK):
            return json.loads(line[len(_MARK):])
    tail = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
    return failed(*who, tail)


def run_bench(backends: Sequence[str] | None = None, samples: int = 128,
              domains: Sequence[int] = DEFAULT_DOMAINS, repeats: int = 10, *,
              horizon: float = 0.5, knots: int = 6, iterations: int = 1,
              backend_configs: dict[str, dict[str, Any]] | None = None,
              isolate: bool = False, timeout: float | None = None, task: str = "pusht",
              shard_rollouts: bool = False, devices: int | None = None,
              task_config: dict[str, Any] | None = None) -> Iterator[dict[str, Any]]:
    """Measure every (backend, R) pair; yields one dict per measurement as it completes.

    ``isolate`` runs each measurement in its own process (:func:`measure_isolated`, with
    ``timeout`` seconds each); ``shard_rollouts`` / ``devices`` as in :func:`measure`.
    """
    for b in (default_backends() if backends is None else backends):
        for r in domains:
            kw = dict(backend=b, samples=samples, domains=r, repeats=repeats,
                      horizon=horizon, knots=knots, iterations=iterations,
                      backend_config=(backend_configs or {}).get(b), task=task,
                      task_config=task_config, shard_rollouts=shard_rollouts,
                      devices=devices)
            yield measure_isolated(timeout, **kw) if isolate else measure(**kw)


__all__ = [
    "DEFAULT_BACKENDS",
    "DEFAULT_DOMAINS",
    "cpu_name",
    "default_backends",
    "failed",
    "jitted_replan",
    "measure",
    "measure_isolated",
    "peak_memory_mb",
    "run_bench",
]
