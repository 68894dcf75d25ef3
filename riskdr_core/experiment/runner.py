"""``riskdr run``: one closed-loop episode, replan by replan, into a run directory.

The run directory holds::

    config.json        resolved config (every default filled in) + plugin versions, and
                       the task's provenance if it declares one (its model file, sha256)
    trajectory.npz     per replan: time, qpos, ctrl, cost, ``<name>_error`` per declared
                       error (Task.error_specs), planner diagnostics
    metrics.json       trial metrics (riskdr_core.episode.metrics) and planning time per replan
    errors.png/.pdf    each of the task's declared errors over time
    episode.mp4        headless rendering (skipped with a one-line note if no GL)
    tuning.jsonl       with a tuner (riskdr view, --tuning): each change of a traced
                       param, one JSON object a line (riskdr_core.tools.tuning)
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from riskdr_core.episode import metrics
from riskdr_core.episode.core import EpisodeResult, StepRecord, final_errors
from riskdr_core.experiment import build
from riskdr_core.experiment.config import RunConfig
from riskdr_core.experiment.resolve import ResolvedRun, resolve
from riskdr_core.experiment.results import atomic_write_json, environment, prepare_out_dir
from riskdr_core.protocols import ErrorSpec
from riskdr_core.spc.planner import PlannerParams


@dataclass
class EpisodeRun:
    """What :func:`run_episode` returns."""

    config: RunConfig
    result: EpisodeResult
    metrics: dict[str, Any]
    planning_ms: np.ndarray  # (N,)
    compile_s: float
    out_dir: Path | None
    errors: tuple[ErrorSpec, ...] = ()  # the task's declared errors

    def final_errors_line(self) -> str:
        """``final <name> error <value> <unit>`` of each declared error, ``" | "``-joined."""
        return " | ".join(f"final {e.name} error {self.metrics[e.metric]:.3f}"
                          + (f" {e.unit}" if e.unit else "") for e in self.errors)


def _stack(records: list[StepRecord]) -> StepRecord:
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs])[None], *records)


def check_config(cfg: RunConfig) -> ResolvedRun:
    """Resolve ``cfg`` (:func:`~riskdr_core.experiment.resolve.resolve`: every plugin it
    names loaded once and checked) before any work starts; pass the result on as
    ``comps``."""
    return resolve(cfg)


ParamsHook = Callable[[int, float, PlannerParams], PlannerParams]
"""``hook(i, t, params) -> params``: the planner params for replan ``i`` (episode time ``t``
s), called before it; it must keep the pytree's structure, shapes and dtypes (else the
replan recompiles). :class:`riskdr_core.tools.tuning.Tuner` is one."""


def _counted_chunk(episode: Any, on_compile: Callable[[], None] | None) -> Any:
    """The replan period :func:`simulate` calls: ``episode.chunk`` jitted (jittable
    backends), with ``on_compile()`` called each time JAX traces it (a Python side effect
    runs only while tracing, so once per compile)."""
    if not episode.jittable:
        return episode.chunk
    if on_compile is None:
        return jax.jit(episode.chunk)

    def chunk(carry: Any, params: PlannerParams, setup: Any) -> Any:
        on_compile()
        return episode.chunk(carry, params, setup)

    return jax.jit(chunk)


def _params_gate(on_compile: Callable[[], None]) -> Callable[[PlannerParams], Any]:
    """A host episode's compile count: a jitted pass-through of the params, traced (and
    ``on_compile()`` called) whenever their structure, shapes or dtypes change, which is
    exactly when the jitted stages of the replan that take them retrace."""

    def gate(params: PlannerParams) -> PlannerParams:
        on_compile()
        return params

    return jax.jit(gate)


def simulate(cfg: RunConfig, progress: Callable[[int, int], None] | None = None,
             comps: ResolvedRun | None = None,
             on_replan: Callable[..., None] | None = None, *,
             params_hook: ParamsHook | None = None,
             on_compile: Callable[[], None] | None = None
             ) -> tuple[EpisodeResult, np.ndarray, float, Any]:
    """Run one seed replan by replan; returns (result, planning ms per replan, compile s, task).

    Jittable backends jit one replan period (planner step + execution) and loop in Python, so
    each replan can be timed; this gives the same trajectory as the fully scanned episode.
    ``on_replan(i, episode, carry, params, setup)``, if given, is called before replan ``i``
    (outside the timed calls; ``riskdr view`` records the planner's candidate tapes there).

    ``params_hook(i, t, params) -> params`` (:data:`ParamsHook`), if given, is called before
    replan ``i`` at episode time ``t = i * replan_period`` and before ``on_replan``, outside
    the timed calls (replan 0: before the first carry is made); its params are used from
    that replan on. ``on_compile()`` is called each time the replan is traced for
    compilation: the jitted period of a jittable backend; on a host backend a jitted
    pass-through of the params (:func:`_params_gate`). Without either the run is the same,
    to the bit, as without this machinery.
    """
    comps = comps or check_config(cfg)
    episode = build.build_episode(cfg, comps=comps)
    params = episode.planner.default_params()
    if params_hook is not None:
        params = params_hook(0, 0.0, params)
    key = jax.random.PRNGKey(cfg.seed)
    setup = episode.setup(key)
    carry = episode.init_carry(setup, params)
    mesh = None
    if episode.jittable:  # planner.shard_rollouts: inputs on every device of its mesh
        from riskdr_core.spc.sharding import replicate, rollout_mesh

        mesh = rollout_mesh(episode.planner.rollout)
        params, setup, carry = replicate((params, setup, carry), mesh)
    chunk = _counted_chunk(episode, on_compile)
    gate = _params_gate(on_compile) if on_compile and not episode.jittable else None
    n = episode.spec.num_replans
    period = episode.spec.replan_period

    def before(i: int, carry: Any, params: PlannerParams) -> PlannerParams:
        """The params of replan ``i`` (the hook's), then the viewer's hook."""
        if params_hook is not None and i > 0:
            new = params_hook(i, i * period, params)
            if new is not params and mesh is not None:
                new = replicate(new, mesh)
            params = new
        if on_replan:
            on_replan(i, episode, carry, params, setup)
        if gate is not None:  # as a jitted period counts: when replan i is about to run
            gate(params)
        return params

    params = before(0, carry, params)
    t0 = time.perf_counter()
    carry, rec = chunk(carry, params, setup)
    jax.block_until_ready(rec)
    compile_s = time.perf_counter() - t0
    records = [rec]
    times = [np.nan]
    if progress:
        progress(1, n)
    for i in range(1, n):
        params = before(i, carry, params)
        t = time.perf_counter()
        carry, rec = chunk(carry, params, setup)
        jax.block_until_ready(rec)
        times.append((time.perf_counter() - t) * 1e3)
        records.append(rec)
        if progress:
            progress(i + 1, n)
    stacked = _stack(records)
    final_qpos = np.asarray(episode.final_qpos(carry))[None]
    nv = int(np.shape(episode.executed_state(carry)[1])[-1])
    err = final_errors(episode.planner.task, final_qpos, nv)
    result = EpisodeResult(stacked, final_qpos, {k: np.asarray(v) for k, v in err.items()})
    return result, np.asarray(times), compile_s, comps.task


def run_episode(cfg: RunConfig, out_dir: str | Path | None = None, *, video: bool = True,
                progress: Callable[[int, int], None] | None = None,
                log: Callable[[str], None] = print,
                on_replan: Callable[..., None] | None = None,
                comps: ResolvedRun | None = None, params_hook: ParamsHook | None = None,
                on_compile: Callable[[], None] | None = None) -> EpisodeRun:
    """Run one episode and (if ``out_dir``) write the run directory (``on_replan``,
    ``params_hook``, ``on_compile``: see :func:`simulate`, e.g. ``**tuner.hooks()`` of a
    :class:`riskdr_core.tools.tuning.Tuner`; ``comps``: ``cfg`` already resolved by
    :func:`check_config`)."""
    comps = comps if comps is not None else check_config(cfg)
    out = prepare_out_dir(out_dir) if out_dir is not None else None
    result, planning_ms, compile_s, task = simulate(cfg, progress, comps, on_replan,
                                                    params_hook=params_hook,
                                                    on_compile=on_compile)
    period = cfg.episode.replan_period
    per_replan = float(np.nanmedian(planning_ms)) if len(planning_ms) > 1 else float("nan")
    m = metrics.trial_metrics(result, task, period, per_replan)[0]
    m["compile_s"] = compile_s
    m["replans"] = len(planning_ms)
    run = EpisodeRun(cfg, result, m, planning_ms, compile_s, out, task.error_specs)
    if out is not None:
        write_run_dir(run, task, video=video, log=log)
    return run


def write_run_dir(run: EpisodeRun, task: Any, *, video: bool = True,
                  log: Callable[[str], None] = print) -> None:
    """Write config, trajectory, metrics, the error plot and (optionally) the video."""
    from riskdr_core.experiment import plots
    out = run.out_dir
    assert out is not None
    cfg = run.config
    record = {"config": cfg.model_dump(mode="json"), "environment": environment()}
    if task.provenance:  # what the task was built from (e.g. its model file and sha256)
        record["provenance"] = dict(task.provenance)
    atomic_write_json(out / "config.json", record)
    r = run.result.records
    period = cfg.episode.replan_period
    n = np.asarray(r.cost).shape[1]
    traj = {"time": np.arange(n) * period, "qpos": np.asarray(r.qpos)[0],
            "ctrl": np.asarray(r.ctrl)[0], "cost": np.asarray(r.cost)[0],
            **{s.curve: np.asarray(r.errors[s.name])[0] for s in task.error_specs},
            "best_score": np.asarray(r.best_score)[0],
            "nonfinite": np.asarray(r.nonfinite)[0],
            "all_nonfinite": np.asarray(r.all_nonfinite)[0],
            "planning_ms": run.planning_ms, "final_qpos": np.asarray(run.result.final_qpos)[0]}
    tmp = out / "trajectory.tmp.npz"
    np.savez(tmp, **traj)
    tmp.replace(out / "trajectory.npz")
    atomic_write_json(out / "metrics.json", run.metrics)
    plots.error_plot(traj["time"], {s.name: traj[s.curve] for s in task.error_specs},
                     out / "errors", task.error_specs)
    if video:
        from riskdr_core.experiment import render
        fps = round(1.0 / period)
        msg = render.render_video(cfg.task.name, cfg.task.config, traj["qpos"],
                                  out / "episode.mp4", fps=fps)
        if msg:
            log(msg)


def load_config(path: str | None, overrides: list[str], flags: dict[str, Any]) -> RunConfig:
    """A :class:`RunConfig` from an optional file, CLI flags (non-None) and ``--set`` items.

    Relative paths in the plugins' path fields (:func:`riskdr_core.path_field`) are made
    absolute: the file's against its folder, the flags' and overrides' against the current
    directory (:func:`~riskdr_core.experiment.paths.resolve_paths`).
    """
    from riskdr_core.experiment.config import apply_overrides, read_file, validate_run
    from riskdr_core.experiment.paths import resolve_paths

    data: dict[str, Any] = read_file(path) if path else {}
    flag_items = [f"{k}={json.dumps(v) if not isinstance(v, str) else v}"
                  for k, v in flags.items() if v is not None]
    items = flag_items + list(overrides)
    if path:
        data = resolve_paths(data, Path(path).parent,
                             names_from=apply_overrides(data, items))
    data = apply_overrides(data, items)
    if items:
        data = resolve_paths(data, Path.cwd())
    return validate_run(data)
