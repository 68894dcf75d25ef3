"""``riskdr serve``: the planner of a run config as a gRPC service (docs/robot.md)."""

from __future__ import annotations

import signal
import time
from typing import Annotated, Any

import typer

from riskdr_core.cli.run import (
    PLUGIN_FLAG_GROUPS,
    Algorithm,
    BackendOpt,
    ConfigArg,
    Domains,
    ForceMemory,
    Risk,
    Sampler,
    Samples,
    Seed,
    Set,
    Task,
    run_config,
)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""Signals that stop the server cleanly: Ctrl-C, and SIGTERM as a process manager sends it
(handled even where the server was started with SIGINT ignored, as a background job of a
non-interactive shell is)."""


def serve(
    config: ConfigArg = None,
    task: Task = None,
    sampler: Sampler = None,
    risk: Risk = None,
    algorithm: Algorithm = None,
    backend: BackendOpt = None,
    domains: Domains = None,
    samples: Samples = None,
    seed: Seed = None,
    force_memory: ForceMemory = False,
    overrides: Set = None,
    host: Annotated[str, typer.Option(help="Address to listen on (0.0.0.0: every "
                                           "interface; the service has no authentication).")
                    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(
        min=0, max=65535, help="Port (0: any free port; the address line names it).")] = 50051,
    rate: Annotated[float | None, typer.Option(
        help="Target replans per second (default: 1 / episode.replan_period).")] = None,
    deadline: Annotated[float, typer.Option(
        help="Seconds: a reply whose plan is older flags it stale.")] = 0.1,
    lease: Annotated[float, typer.Option(
        help="Seconds without a state after which the writer lease lapses.")] = 1.0,
    max_requests: Annotated[float, typer.Option(
        help="Requests per second and client (0: no limit; a writer streaming states at 1 kHz "
             "sends 1000).")] = 2000.0,
    report_every: Annotated[float, typer.Option(
        help="Seconds between status lines (achieved rate, latency, clients, faults).")
    ] = 5.0,
    print_proto: Annotated[bool, typer.Option(
        "--print-proto", help="Print the service's planner.proto and exit.")] = False,
    plugin_options: dict[Any, Any] | None = None,
) -> None:
    """Serve the planner of riskdr run's options over gRPC: it replans at a fixed rate from
    the latest state a writer sends and answers every client with the latest plan (knots,
    knot times, age). Prints its address, then the achieved replan rate; Ctrl-C stops it."""
    from riskdr_core.errors import ConfigError

    if print_proto:
        from importlib.resources import files

        typer.echo(files("riskdr_core.tools.serve").joinpath("planner.proto").read_text(),
                   nl=False)
        return
    if rate is not None and not rate > 0:
        raise ConfigError(f"--rate must be positive, got {rate}")
    if not report_every > 0:
        raise ConfigError(f"--report-every must be positive, got {report_every}")
    try:
        from riskdr_core.tools.serve.core import ServeLimits

        limits = ServeLimits(deadline=deadline, lease=lease, max_requests=max_requests)
    except ValueError as exc:
        raise ConfigError(f"--{str(exc).split()[0].replace('_', '-')}: {exc}") from None
    try:
        from riskdr_core.tools.serve.server import PlanServer
    except Exception as exc:  # grpc missing, or a protobuf runtime the generated code refuses
        raise ConfigError(f"riskdr serve needs grpcio>=1.85.1 and protobuf>=7.35.1,<8 "
                          f"({type(exc).__name__}: {exc}); pip install 'riskdr[serve]'"
                          ) from None
    resolved = run_config(config=config, task=task, sampler=sampler, risk=risk,
                          algorithm=algorithm, backend=backend, domains=domains,
                          samples=samples, seconds=None, seed=seed, overrides=overrides,
                          force_memory=force_memory, plugin_options=plugin_options)
    err = lambda line: typer.echo(line, err=True)  # noqa: E731
    server = PlanServer(resolved, host=host, port=port, limits=limits,
                        period=None if rate is None else 1.0 / rate, log=err)
    cfg, spec = resolved.config, resolved.planner_spec
    typer.echo(f"riskdr serve: compiling the planner (task {resolved.task.name}, risk "
               f"{cfg.risk.name}, R = {resolved.episode_spec.num_domains}, K = "
               f"{spec.num_samples}, backend {resolved.backend.name})")
    previous = {sig: signal.signal(sig, _interrupt) for sig in STOP_SIGNALS}
    try:
        server.start()
        typer.echo(f"riskdr serve: listening on {server.address} (riskdr.serve.v1.Planner; "
                   f"compiled in {server.compile_s:.1f} s; replan every "
                   f"{server.period * 1e3:.1f} ms, deadline {deadline * 1e3:g} ms; Ctrl-C "
                   "stops)")
        while True:
            time.sleep(report_every)
            typer.echo(server.status_line())
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    loop = server.loop
    done = f"{loop.replans} replans, {loop.failures} failed" if loop else "before serving"
    typer.echo(f"riskdr serve: stopped ({done})")


def register(app: typer.Typer) -> None:
    from riskdr_core.cli.plugin_flags import with_plugin_flags

    groups = [g for g, _ in PLUGIN_FLAG_GROUPS]
    app.command("serve", short_help="Serve the planner to a robot over gRPC.")(
        with_plugin_flags(groups, before="backend")(serve))
