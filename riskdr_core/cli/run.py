"""``riskdr run``: one closed-loop episode into a run directory."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

Set = Annotated[list[str] | None, typer.Option(
    "--set", help="Override any config field: --set risk.config.alpha=0.1 (repeatable).")]


ConfigArg = Annotated[Path | None, typer.Argument(help="TOML/YAML run config (optional).")]
Task = Annotated[str | None, typer.Option(help="Task plugin (riskdr.tasks).")]
Sampler = Annotated[str | None, typer.Option(help="Domain sampler (riskdr.samplers).")]
Risk = Annotated[str | None, typer.Option(help="Risk operator (riskdr.risk).")]
Alpha = Annotated[float | None, typer.Option(help="Risk alpha (var/cvar).")]
Tail = Annotated[str | None, typer.Option(help="Risk tail: upper or lower.")]
Algorithm = Annotated[str | None, typer.Option(help="SPC algorithm (riskdr.spc).")]
Sigma = Annotated[float | None, typer.Option(help="Sampling noise σ.")]
BackendOpt = Annotated[str | None, typer.Option(help="Rollout backend (riskdr.backends).")]
Domains = Annotated[int | None, typer.Option(help="R randomized domains (0 = nominal).")]
Samples = Annotated[int | None, typer.Option(help="K sampled tapes.")]
Seconds = Annotated[float | None, typer.Option(help="Simulated seconds.")]
Seed = Annotated[int | None, typer.Option(help="Trial seed (>= 1).")]
Video = Annotated[bool, typer.Option(help="Render episode.mp4 headless.")]


def run_config(config: Path | None, task: str | None, sampler: str | None, risk: str | None,
               alpha: float | None, tail: str | None, algorithm: str | None,
               sigma: float | None, backend: str | None, domains: int | None,
               samples: int | None, seconds: float | None, seed: int | None,
               overrides: list[str] | None) -> Any:
    """The checked :class:`~riskdr_core.config.RunConfig` of ``riskdr run``'s options."""
    from riskdr_core.runner import check_config, load_config

    flags = {"task.name": task, "sampler.name": sampler, "risk.name": risk,
             "risk.config.alpha": alpha, "risk.config.tail": tail,
             "algorithm.name": algorithm, "algorithm.config.sigma": sigma,
             "backend.name": backend, "episode.domains": domains,
             "planner.samples": samples, "episode.seconds": seconds, "seed": seed}
    cfg = load_config(str(config) if config else None, overrides or [], flags)
    check_config(cfg)  # bad names / configs fail here, before any output is written
    return cfg


def run(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(help="Run directory to write.")] = Path("runs/latest"),
    task: Task = None,
    sampler: Sampler = None,
    risk: Risk = None,
    alpha: Alpha = None,
    tail: Tail = None,
    algorithm: Algorithm = None,
    sigma: Sigma = None,
    backend: BackendOpt = None,
    domains: Domains = None,
    samples: Samples = None,
    seconds: Seconds = None,
    seed: Seed = None,
    video: Video = True,
    overrides: Set = None,
) -> None:
    """Run one episode from flags or a config file; writes config, trajectory, metrics,
    an error plot and a video to OUT."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from riskdr_core.results import prepare_out_dir
    from riskdr_core.runner import run_episode

    cfg = run_config(config, task, sampler, risk, alpha, tail, algorithm, sigma, backend,
                     domains, samples, seconds, seed, overrides)
    prepare_out_dir(out)
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total} replans"), TimeRemainingColumn(),
                  transient=False) as bar:
        job = bar.add_task("compiling + planning", total=None)

        def progress(i: int, n: int) -> None:
            bar.update(job, completed=i, total=n, description="planning")

        result = run_episode(cfg, out, video=video, progress=progress, log=bar.console.print)
    m = result.metrics
    typer.echo(f"time-averaged cost {m['time_avg_cost']:.4f} | final position error "
               f"{m['final_position_error']:.3f} m | orientation {m['final_orientation_error']:.3f}"
               f" rad | {m['planning_ms']:.1f} ms/replan | compile {m['compile_s']:.1f} s")
    typer.echo(f"wrote {out}")


def register(app: typer.Typer) -> None:
    app.command("run")(run)
