"""``riskdr view``: a local browser viewer of a closed-loop episode (live or replayed)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from riskdr_core.cli.run import (
    PLUGIN_FLAG_GROUPS,
    Algorithm,
    BackendOpt,
    ConfigArg,
    Domains,
    Force,
    ForceMemory,
    Risk,
    Sampler,
    Samples,
    Seconds,
    Seed,
    Set,
    Task,
    Tuning,
    Video,
    run_config,
)


def view(
    config: ConfigArg = None,
    out: Annotated[Path, typer.Option(
        help="Run directory to write (as riskdr run, plus traces.npz and tuning.jsonl).")
    ] = Path("runs/view"),
    task: Task = None,
    sampler: Sampler = None,
    risk: Risk = None,
    algorithm: Algorithm = None,
    backend: BackendOpt = None,
    domains: Domains = None,
    samples: Samples = None,
    seconds: Seconds = None,
    seed: Seed = None,
    video: Video = False,
    tuning: Tuning = None,
    force_memory: ForceMemory = False,
    force: Force = False,
    overrides: Set = None,
    replay: Annotated[Path | None, typer.Option(
        help="Replay a finished run directory instead of running an episode.")] = None,
    port: Annotated[int, typer.Option(
        min=0, max=65535, help="Port on 127.0.0.1 (0: any free port).")] = 8765,
    hold: Annotated[bool, typer.Option(
        help="Keep serving after the episode ends (or, with --replay, after it is "
             "served), until Ctrl-C.")] = True,
    plugin_options: dict[Any, Any] | None = None,
) -> None:
    """Serve a 3D browser viewer (viser) on 127.0.0.1 of an episode while it runs (riskdr
    run's options; its traced params tunable live) or of a finished run directory
    (--replay): the true model's scene, the K tapes' rollouts in each of the R domains
    coloured by cost, the chosen tape and its per-domain costs. Without viser (pip install
    "riskdr[view]") it says so in one line and serves the 2D page."""
    from riskdr_core.tools.viewer3d import viser_missing
    from riskdr_core.tools.viewer_episode import LiveEpisode
    from riskdr_core.tools.viewer_episode import replay as read_run

    missing = viser_missing()
    if missing:
        typer.echo(missing)
    if replay is not None:
        rec = read_run(replay)
        server = _serve(rec, port, None, fallback=bool(missing))
        typer.echo(f"viewer: {server.url} (replay of {replay}; Ctrl-C to stop)")
        _wait(server, hold)
        return
    resolved = run_config(config, task, sampler, risk, algorithm, backend, domains, samples,
                          seconds, seed, overrides, force_memory, plugin_options, out=out,
                          video=video, traces=True, force=force)
    cfg = resolved.config
    from riskdr_core.experiment.plugin_checks import plugin_names
    from riskdr_core.experiment.results import prepare_out_dir
    from riskdr_core.registry import as_plugin_error

    live = LiveEpisode(cfg, force=force or force_memory, comps=resolved, tuning=tuning)
    prepare_out_dir(out)  # after the checks (a bad --tuning file writes nothing)
    server = _serve(live.recording, port, live, fallback=bool(missing))
    typer.echo(f"viewer: {server.url} (live; Ctrl-C to stop)")
    try:
        run = live.run(out, video=video, log=typer.echo)
    except KeyboardInterrupt:
        server.stop()
        raise
    except Exception as exc:  # a plugin's own code failed: one line naming it
        server.stop()
        raise as_plugin_error(exc, plugin_names(live.cfg), "the episode") from exc
    m = run.metrics
    typer.echo(f"time-averaged cost {m['time_avg_cost']:.4f} | {run.final_errors_line()} | "
               f"compiled {live.compiles}× | wrote {out}")
    _wait(server, hold)


def _serve(recording: Any, port: int, live: Any, *, fallback: bool) -> Any:
    """The 3D viewer of ``recording`` (the 2D page with ``fallback``), started."""
    if fallback:
        from riskdr_core.tools.viewer import ViewerServer

        return ViewerServer(recording, port=port).start()
    from riskdr_core.tools.viewer3d import Viewer3D

    return Viewer3D(recording, port=port, live=live).start()


def _wait(server: object, hold: bool) -> None:
    try:
        while hold:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()  # type: ignore[attr-defined]


def register(app: typer.Typer) -> None:
    from riskdr_core.cli.plugin_flags import with_plugin_flags

    groups = [g for g, _ in PLUGIN_FLAG_GROUPS]
    app.command("view", short_help="Watch an episode's rollouts in every domain in a browser.")(
        with_plugin_flags(groups, before="backend")(view))
