"""``riskdr run``: one closed-loop episode into a run directory."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

Set = Annotated[list[str] | None, typer.Option(
    "--set", help="Override any config field: --set risk.config.alpha=0.1, --set "
                  "risk=cvar:alpha=0.2, with --algorithm mppi --set "
                  "'algorithm.config={temperature = 0.5}' (repeatable).")]
AUTO = " Default auto: mujoco on a CPU, warp on a GPU with MuJoCo Warp, else mjx."


def _plugin_help(what: str, group: str, example: str, extra: str = "") -> str:
    return (f"{what} (riskdr.{group}): NAME or NAME:KEY=VALUE,... "
            f"(e.g. {example}).{extra}")


# Option aliases shared by `riskdr run` and `riskdr view`.
ConfigArg = Annotated[Path | None, typer.Argument(help="TOML/YAML run config (optional).")]
Task = Annotated[str | None, typer.Option(help=_plugin_help("Task", "tasks", "pivot"))]
Sampler = Annotated[str | None, typer.Option(help=_plugin_help("Domain sampler", "samplers",
                                                                  "uniform"))]
Risk = Annotated[str | None, typer.Option(help=_plugin_help("Risk operator", "risk",
                                                               "cvar:alpha=0.2,tail=lower"))]
Alpha = Annotated[float | None, typer.Option(help="Risk alpha (var/cvar).")]
Tail = Annotated[str | None, typer.Option(help="Risk tail: upper or lower.")]
Algorithm = Annotated[str | None, typer.Option(help=_plugin_help("SPC algorithm", "spc",
                                                                    "mppi:temperature=0.5"))]
Sigma = Annotated[float | None, typer.Option(help="Sampling noise σ.")]
BackendOpt = Annotated[str | None, typer.Option(
    help=_plugin_help("Rollout backend", "backends", "mujoco:nthread=2", AUTO))]
Domains = Annotated[int | None, typer.Option(help="R randomized domains (0 = nominal).")]
Samples = Annotated[int | None, typer.Option(help="K sampled tapes.")]
Seconds = Annotated[float | None, typer.Option(help="Simulated seconds.")]
Seed = Annotated[int | None, typer.Option(help="Trial seed (1..2**32-1).")]
Video = Annotated[bool, typer.Option(help="Render episode.mp4 headless.")]
ForceMemory = Annotated[bool, typer.Option(
    "--force-memory", help="Run even if the memory estimate exceeds the available memory.")]


def _check_risk_flags(cfg: Any, **given: object) -> None:
    """``--alpha`` / ``--tail`` with a risk operator that has no such option: one line that
    names the operator and the ones that take it (not "unknown key" of a plugin never named).
    """
    from riskdr_core.errors import ConfigError
    from riskdr_core.registry import config_model, names

    flags = [k for k, v in given.items() if v is not None]
    if not flags:
        return
    fields = config_model("risk", cfg.risk.name).model_fields
    missing = [k for k in flags if k not in fields]
    if missing:
        takes = [n for n in names("risk")
                 if all(k in config_model("risk", n).model_fields for k in missing)]
        opts = "/".join(f"--{k}" for k in missing)
        example = f" (e.g. --risk {takes[0]})" if takes else ""
        raise ConfigError(f"{opts}: risk operator {cfg.risk.name!r} has no "
                          f"{' or '.join(missing)} option; operators that take it: "
                          f"{', '.join(takes) or 'none'}{example}")


def run_config(config: Path | None, task: str | None, sampler: str | None, risk: str | None,
               alpha: float | None, tail: str | None, algorithm: str | None,
               sigma: float | None, backend: str | None, domains: int | None,
               samples: int | None, seconds: float | None, seed: int | None,
               overrides: list[str] | None, force_memory: bool = False) -> Any:
    """The checked :class:`~riskdr_core.experiment.config.RunConfig` of ``riskdr run``'s options.

    Refuses (one line, exit 2) bad names and configs and a run whose memory estimate exceeds
    the available memory (unless ``force_memory``); prints the backend choice of ``auto``.
    """
    from riskdr_core.experiment import memory
    from riskdr_core.experiment.runner import check_config, load_config

    flags: dict[str, object] = {}
    for field, spec in (("task", task), ("sampler", sampler), ("risk", risk),
                        ("algorithm", algorithm), ("backend", backend)):
        flags.update(plugin_flags(field, spec))
    explicit = {"risk.config.alpha": alpha, "risk.config.tail": tail,
                "algorithm.config.sigma": sigma, "episode.domains": domains,
                "planner.samples": samples, "episode.seconds": seconds, "seed": seed}
    flags.update({k: v for k, v in explicit.items() if v is not None})
    cfg = load_config(str(config) if config else None, overrides or [], flags)
    _check_risk_flags(cfg, alpha=alpha, tail=tail)
    check_config(cfg)  # bad names / configs fail here, before any output is written
    memory.check_run(cfg, force=force_memory)
    note = cfg.backend_note()
    if note:  # information, not an error: stdout (stderr holds only the one error line)
        typer.echo(note)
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
    force_memory: ForceMemory = False,
    overrides: Set = None,
) -> None:
    """Run one episode from flags or a config file; writes config, trajectory, metrics,
    an error plot and a video to OUT."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from riskdr_core.experiment.results import prepare_out_dir
    from riskdr_core.experiment.runner import run_episode

    cfg = run_config(config, task, sampler, risk, alpha, tail, algorithm, sigma, backend,
                     domains, samples, seconds, seed, overrides, force_memory)
    prepare_out_dir(out)
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total} replans"), TimeRemainingColumn(),
                  transient=False) as bar:
        job = bar.add_task("compiling + planning", total=None)

        def progress(i: int, n: int) -> None:
            bar.update(job, completed=i, total=n, description="planning")

        result = run_episode(cfg, out, video=video, progress=progress, log=bar.console.print)
    m = result.metrics
    ms = m.get("planning_ms")
    # one replan only: it compiled, so there is no warm replan to time
    timing = (f"{ms:.1f} ms/replan" if ms is not None and math.isfinite(ms)
              else "ms/replan not timed (one replan)")
    typer.echo(f"time-averaged cost {m['time_avg_cost']:.4f} | final position error "
               f"{m['final_position_error']:.3f} m | orientation {m['final_orientation_error']:.3f}"
               f" rad | {timing} | compile {m['compile_s']:.1f} s")
    if m.get("diverged"):
        typer.echo("diverged: the true model's physics became unstable; the trial is a "
                   "failure and its metrics are NaN")
    elif m.get("failed"):
        typer.echo("failed: the task's failure test held (e.g. the object was dropped); the "
                   "trial is not a success")
    typer.echo(f"wrote {out}")


def plugin_flags(field: str, spec: str | None) -> dict[str, object]:
    """``--risk cvar:alpha=0.2`` -> ``{"risk.name": "cvar", "risk.config.alpha": 0.2}``."""
    if spec is None:
        return {}
    from riskdr_core.experiment.config import parse_plugin_spec

    ref = parse_plugin_spec(spec, f"--{field}")
    out: dict[str, object] = {f"{field}.name": ref["name"]}
    out.update({f"{field}.config.{k}": v for k, v in ref["config"].items()})
    return out


def register(app: typer.Typer) -> None:
    app.command("run")(run)
