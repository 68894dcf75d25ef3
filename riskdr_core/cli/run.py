"""``riskdr run``: one closed-loop episode into a run directory."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from riskdr_core.experiment.workload import OUTPUT_BOUND, TIME_BOUND_S, duration

Set = Annotated[list[str] | None, typer.Option(
    "--set", metavar="PATH=VALUE",
    help="Override any config field: --set risk.config.alpha=0.1, --set "
                  "risk=cvar:alpha=0.2, with --algorithm mppi --set "
                  "'algorithm.config={temperature = 0.5}' (repeatable).")]
AUTO = " Default auto: mujoco on a CPU, warp on a GPU with MuJoCo Warp, else mjx."


def _plugin_help(what: str, group: str, example: str, extra: str = "") -> str:
    return (f"{what} (riskdr.{group}): NAME or NAME:KEY=VALUE,... "
            f"(e.g. {example}).{extra}")


def run_defaults() -> dict[str, object]:
    """riskdr's defaults of the fields the flags of ``riskdr run`` set (they apply where
    neither a flag nor the config file sets the field), read from the config models."""
    from riskdr_core.episode.config import EpisodeConfig
    from riskdr_core.experiment.config import RunConfig
    from riskdr_core.spc.config import PlannerConfig

    run, ep = RunConfig.model_fields, EpisodeConfig.model_fields
    out: dict[str, object] = {k: run[k].get_default(call_default_factory=True).name
                              for k in ("task", "risk", "algorithm")}
    return out | {"sampler": "the task's own", "domains": ep["domains"].default,
                  "samples": PlannerConfig.model_fields["samples"].default,
                  "seconds": ep["seconds"].default, "seed": run["seed"].default}


_DEFAULTS = run_defaults()


def _default(field: str) -> str:
    return f"  [default: {_DEFAULTS[field]}]"


# Option aliases shared by `riskdr run` and `riskdr view`.
ConfigArg = Annotated[Path | None, typer.Argument(help="TOML/YAML run config (optional).")]
Task = Annotated[str | None, typer.Option(help=_plugin_help("Task", "tasks", "pivot")
                                          + _default("task"))]
Sampler = Annotated[str | None, typer.Option(help=_plugin_help("Domain sampler", "samplers",
                                                                  "uniform")
                                             + _default("sampler"))]
Risk = Annotated[str | None, typer.Option(help=_plugin_help("Risk operator", "risk",
                                                               "cvar:alpha=0.2,tail=lower")
                                          + _default("risk"))]
Algorithm = Annotated[str | None, typer.Option(help=_plugin_help("SPC algorithm", "spc",
                                                                    "mppi:temperature=0.5")
                                               + _default("algorithm"))]
BackendOpt = Annotated[str | None, typer.Option(
    help=_plugin_help("Rollout backend", "backends", "mujoco:nthread=2", AUTO))]
Domains = Annotated[int | None, typer.Option(help="R randomized domains (0 = nominal)."
                                             + _default("domains"))]
Samples = Annotated[int | None, typer.Option(help="K sampled tapes." + _default("samples"))]
Seconds = Annotated[float | None, typer.Option(help="Simulated seconds."
                                               + _default("seconds"))]
Seed = Annotated[int | None, typer.Option(help="Trial seed (1..2**32-1)." + _default("seed"))]
Video = Annotated[bool, typer.Option(help="Render episode.mp4 headless.")]
Realtime = Annotated[bool, typer.Option(
    "--realtime", help="Real-time episode: the plant runs on while the planner computes "
                       "(episode.mode=realtime; docs/robot.md#real-time-episodes).")]
Latency = Annotated[str | None, typer.Option(
    metavar="SECONDS|measured",
    help="With --realtime: each replan's latency, `measured` (the default: wall time) or "
         "simulated seconds (episode.latency).")]
Tuning = Annotated[Path | None, typer.Option(
    metavar="FILE",
    help="Re-run applying the traced-param changes recorded in FILE (a run directory's "
         "tuning.jsonl, from live tuning in riskdr view) at the same replans; the run "
         "writes its own tuning.jsonl (docs/report.md#live-tuning).")]
ForceMemory = Annotated[bool, typer.Option(
    "--force-memory", help="Run even if the memory estimate exceeds the available memory.")]
Force = Annotated[bool, typer.Option(
    "--force", help=f"Run even past the up-front estimates: a wall time over "
                    f"{duration(TIME_BOUND_S)}, an output over {OUTPUT_BOUND / 2**30:g} GiB or "
                    "the free disk space, and the memory estimate.")]


PLUGIN_FLAG_GROUPS = (("risk", "risk"), ("spc", "algorithm"))
"""Groups whose built-in plugins' declared flags (``--alpha``, ``--tail``, ``--sigma``:
:mod:`riskdr_core.cli.plugin_flags`) ``riskdr run`` and ``riskdr view`` take, and the config
field of each."""


def run_config(config: Path | None, task: str | None, sampler: str | None, risk: str | None,
               algorithm: str | None, backend: str | None, domains: int | None,
               samples: int | None, seconds: float | None, seed: int | None,
               overrides: list[str] | None, force_memory: bool = False,
               plugin_options: dict[Any, Any] | None = None, *, out: Path | None = None,
               video: bool = True, traces: bool = False, force: bool = False,
               realtime: bool = False, latency: str | None = None) -> Any:
    """The :class:`~riskdr_core.experiment.resolve.ResolvedRun` of ``riskdr run``'s options
    (its ``config`` is the run config), resolved once.

    Refuses (one line, exit 2) bad names and configs, a plugin flag the chosen plugin does
    not take, a run whose memory estimate exceeds the available memory (unless
    ``force_memory`` or ``force``) and, for an episode written to ``out`` (with ``video``;
    ``traces``: ``riskdr view``'s), one whose estimated wall time or output size is past
    its bound (:mod:`riskdr_core.experiment.workload`; unless ``force``); prints the
    backend choice of ``auto``.
    """
    from riskdr_core.cli.plugin_flags import check_flags
    from riskdr_core.experiment import memory
    from riskdr_core.experiment.runner import check_config, load_config

    options = plugin_options or {}
    flags: dict[str, object] = {}
    for field, spec in (("task", task), ("sampler", sampler), ("risk", risk),
                        ("algorithm", algorithm), ("backend", backend)):
        flags.update(plugin_flags(field, spec))
    fields = dict(PLUGIN_FLAG_GROUPS)
    flags.update({f"{fields[f.group]}.config.{f.field}": v for f, v in options.items()})
    explicit = {"episode.domains": domains, "planner.samples": samples,
                "episode.seconds": seconds, "seed": seed}
    flags.update({k: v for k, v in explicit.items() if v is not None})
    if realtime:
        flags["episode.mode"] = "realtime"
    if latency is not None:
        from riskdr_core.validation import parse_value

        flags["episode.latency"] = parse_value(latency)
    cfg = load_config(str(config) if config else None, overrides or [], flags)
    for group, field in PLUGIN_FLAG_GROUPS:  # --alpha with `mean`: one line, not a key error
        check_flags(options, group, getattr(cfg, field).name)
    resolved = check_config(cfg)  # bad names / configs fail here, before any output
    memory.check_run(cfg, force=force_memory or force, resolved=resolved)
    if out is not None:  # an episode of episode.seconds, written to out
        from riskdr_core.experiment import workload

        workload.check(workload.run_workload(resolved, video=video, traces=traces), out,
                       force=force, lower="episode.seconds (--seconds), planner.samples or "
                                         "episode.domains")
    note = cfg.backend_note()
    if note:  # information, not an error: stdout (stderr holds only the one error line)
        typer.echo(note)
    return resolved


def tuner_for(resolved: Any, tuning: Path | None, out: Path | None) -> Any:
    """The :class:`~riskdr_core.tools.tuning.Tuner` replaying ``--tuning FILE`` (None
    without it), its log in ``out``; the file is checked now, before any output (one line,
    exit 2: missing, not JSON lines, an unknown path, a value out of bounds, a replan past
    the episode)."""
    if tuning is None:
        return None
    from riskdr_core.tools.tuning import run_tuner

    return run_tuner(resolved, replay=tuning, out=out)


def run(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(help="Run directory to write.")] = Path("runs/latest"),
    task: Task = None,
    sampler: Sampler = None,
    risk: Risk = None,
    algorithm: Algorithm = None,
    backend: BackendOpt = None,
    domains: Domains = None,
    samples: Samples = None,
    seconds: Seconds = None,
    seed: Seed = None,
    video: Video = True,
    realtime: Realtime = False,
    latency: Latency = None,
    tuning: Tuning = None,
    force_memory: ForceMemory = False,
    force: Force = False,
    overrides: Set = None,
    plugin_options: dict[Any, Any] | None = None,
) -> None:
    """Run one episode from flags or a config file; writes config, trajectory, metrics,
    an error plot and a video to OUT.

    A flag overrides the config file; a default shown applies where neither sets the
    field."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from riskdr_core.experiment.plugin_checks import nonfinite_note, plugin_names
    from riskdr_core.experiment.results import prepare_out_dir
    from riskdr_core.experiment.runner import run_episode
    from riskdr_core.registry import as_plugin_error

    resolved = run_config(config, task, sampler, risk, algorithm, backend, domains, samples,
                          seconds, seed, overrides, force_memory, plugin_options, out=out,
                          video=video, force=force, realtime=realtime, latency=latency)
    cfg = resolved.config
    tuner = tuner_for(resolved, tuning, out)
    prepare_out_dir(out)
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total} replans"), TimeRemainingColumn(),
                  transient=False) as bar:
        total = resolved.episode_spec.num_replans
        job = bar.add_task("compiling + planning", total=total)
        done = [0]

        def progress(i: int, n: int) -> None:
            done[0] = i
            bar.update(job, completed=i, total=n, description="planning")

        try:
            result = run_episode(cfg, out, video=video, progress=progress,
                                 log=bar.console.print, comps=resolved,
                                 **(tuner.hooks() if tuner is not None else {}))
        except KeyboardInterrupt:  # on stderr, like the study's: stdout may be a pipe
            bar.stop()
            typer.echo(f"interrupted: {done[0]} of {total} replans done; nothing is written "
                       f"to {out} (a run directory is written when its episode ends)",
                       err=True)
            raise
        except Exception as exc:  # a plugin's own code failed: one line naming it
            raise as_plugin_error(exc, plugin_names(cfg), "the episode") from exc
    m = result.metrics
    ms = m.get("planning_ms")
    # one replan only: it compiled, so there is no warm replan to time
    timing = (f"{ms:.1f} ms/replan" if ms is not None and math.isfinite(ms)
              else "ms/replan not timed (one replan)")
    typer.echo(f"time-averaged cost {m['time_avg_cost']:.4f} | {result.final_errors_line()} | "
               f"{timing} | compile {m['compile_s']:.1f} s")
    if tuner is not None:
        n = len(tuner.changes)
        typer.echo(f"tuning: {n} change{'s' if n != 1 else ''} from {tuning} applied; "
                   f"compiled {tuner.compiles}×")
    if "replan_hz" in m:
        typer.echo(f"realtime: {m['replan_hz']:.1f} Hz achieved | latency median "
                   f"{m['latency_ms_median']:.1f} ms, p95 {m['latency_ms_p95']:.1f} ms, max "
                   f"{m['latency_ms_max']:.1f} ms | {m['missed_deadlines']} missed deadlines")
    if m.get("diverged"):
        typer.echo("diverged: the true model's physics became unstable; the trial is a "
                   "failure and its metrics are NaN")
    elif m.get("failed"):
        typer.echo("failed: the task's failure test held (e.g. the object was dropped); the "
                   "trial is not a success")
    if warning := nonfinite_note(cfg, [m], m["replans"]):
        typer.echo(warning)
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
    from riskdr_core.cli.plugin_flags import with_plugin_flags

    groups = [g for g, _ in PLUGIN_FLAG_GROUPS]
    app.command("run", short_help="Run one closed-loop episode into a run directory.")(
        with_plugin_flags(groups, before="backend")(run))
