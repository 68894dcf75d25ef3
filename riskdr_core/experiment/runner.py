"""``riskdr run``: one closed-loop episode, replan by replan, into a run directory.

The run directory holds::

    config.json        resolved config (every default filled in) + plugin versions, and
                       the task's provenance if it declares one (its model file, sha256)
    trajectory.npz     per replan: time, qpos, ctrl, cost, ``<name>_error`` per declared
                       error (Task.error_specs), planner diagnostics
    metrics.json       trial metrics (riskdr_core.episode.metrics) and planning time per replan
    errors.png/.pdf    each of the task's declared errors over time
    episode.mp4        headless rendering (skipped with a one-line note if no GL)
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


def simulate(cfg: RunConfig, progress: Callable[[int, int], None] | None = None,
             comps: ResolvedRun | None = None,
             on_replan: Callable[..., None] | None = None
             ) -> tuple[EpisodeResult, np.ndarray, float, Any]:
    """Run one seed replan by replan; returns (result, planning ms per replan, compile s, task).

    Jittable backends jit one replan period (planner step + execution) and loop in Python, so
    each replan can be timed; this gives the same trajectory as the fully scanned episode.
    ``on_replan(i, episode, carry, params, setup)``, if given, is called before replan ``i``
    (outside the timed calls; ``riskdr view`` records the planner's candidate tapes there).
    """
    comps = comps or check_config(cfg)
    episode = build.build_episode(cfg, comps=comps)
    params = episode.planner.default_params()
    key = jax.random.PRNGKey(cfg.seed)
    setup = episode.setup(key)
    carry = episode.init_carry(setup, params)
    if episode.jittable:  # planner.shard_rollouts: inputs on every device of its mesh
        from riskdr_core.spc.sharding import replicate, rollout_mesh

        mesh = rollout_mesh(episode.planner.rollout)
        params, setup, carry = replicate((params, setup, carry), mesh)
    chunk = jax.jit(episode.chunk) if episode.jittable else episode.chunk
    n = episode.spec.num_replans
    if on_replan:
        on_replan(0, episode, carry, params, setup)
    t0 = time.perf_counter()
    carry, rec = chunk(carry, params, setup)
    jax.block_until_ready(rec)
    compile_s = time.perf_counter() - t0
    records = [rec]
    times = [np.nan]
    if progress:
        progress(1, n)
    for i in range(1, n):
        if on_replan:
            on_replan(i, episode, carry, params, setup)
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
                comps: ResolvedRun | None = None) -> EpisodeRun:
    """Run one episode and (if ``out_dir``) write the run directory (``on_replan``: see
    :func:`simulate`; ``comps``: ``cfg`` already resolved by :func:`check_config`)."""
    comps = comps if comps is not None else check_config(cfg)
    out = prepare_out_dir(out_dir) if out_dir is not None else None
    result, planning_ms, compile_s, task = simulate(cfg, progress, comps, on_replan)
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
