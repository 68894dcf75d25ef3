"""``riskdr bench``: planner-step time against the physics floor, per backend and R."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def bench(
    backend: Annotated[list[str] | None, typer.Option(
        "--backend", help="Rollout backend (repeatable; default: mjx and mujoco, plus warp on "
        "a GPU with MuJoCo Warp installed).")] = None,
    domains: Annotated[list[int] | None, typer.Option(
        "--domains", "-R", help="R domains (repeatable; default: 1 4 16 32).")] = None,
    task: Annotated[str | None, typer.Option(
        help="Task to benchmark (riskdr.tasks; default pusht); its default sampler draws "
             "the domains.")] = None,
    config: Annotated[Path | None, typer.Option(
        "--config", help="A run or study file: bench its task, with the task's config "
        "(e.g. an mjcf model file and its cost; relative paths from the file's folder).")
    ] = None,
    samples: Annotated[int, typer.Option("--samples", "-K", min=1,
                                         help="K sampled tapes.")] = 128,
    repeats: Annotated[int, typer.Option(min=1, help="Timed replans per measurement.")] = 10,
    nthread: Annotated[int | None, typer.Option(
        min=0, help="Threads of the mujoco backend (default: all cores).")] = None,
    as_json: Annotated[bool, typer.Option(
        "--json", help="Print one JSON object per measurement per line.")] = False,
    option: Annotated[list[str] | None, typer.Option(
        "--option", help="A backend option, BACKEND.KEY=VALUE (repeatable), e.g. "
        "--option warp.graph=false or --option mujoco.chunk_size=8.")] = None,
    persistent_cache: Annotated[Path | None, typer.Option(
        "--persistent-cache", help="Use a JAX persistent compilation cache in DIR.")] = None,
    isolate: Annotated[bool, typer.Option(
        "--isolate/--in-process",
        help="Run each measurement in its own process (survives a hung runtime).")] = True,
    timeout: Annotated[float, typer.Option(
        min=1.0, help="Seconds per isolated measurement before it is killed.")] = 900.0,
    force_memory: Annotated[bool, typer.Option(
        "--force-memory", help="Measure even sizes whose memory estimate exceeds the "
                               "available memory.")] = False,
    shard_rollouts: Annotated[bool, typer.Option(
        "--shard-rollouts", help="Split each replan's K tapes (and the floor's) over all "
                                 "local devices (planner.shard_rollouts; jittable backends "
                                 "only).")] = False,
    horizon: Annotated[float, typer.Option(hidden=True, min=0.0)] = 0.5,
    knots: Annotated[int, typer.Option(hidden=True, min=1)] = 6,
    iterations: Annotated[int, typer.Option(hidden=True, min=1)] = 1,
) -> None:
    """Time one planner step (a task, default Push-T; predictive sampling, 0.5 s horizon,
    6 zero-order knots) against the raw batched physics of the same size (the physics
    floor)."""
    import contextlib
    import sys

    from riskdr_core.tools import bench as lib
    if isolate:  # this process only spawns the measurements
        from riskdr_core.experiment.memory import keep_jax_on_cpu

        keep_jax_on_cpu()
    if as_json and not isolate:  # keep stdout JSON: MJX prints import notes on stdout
        from riskdr_core.spc.mjx_import import import_mjx

        with contextlib.redirect_stdout(sys.stderr), contextlib.suppress(ImportError):
            import_mjx()
    if persistent_cache is not None:
        import jax

        persistent_cache.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(persistent_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    backends = list(backend or lib.default_backends())
    rs = list(domains or lib.DEFAULT_DOMAINS)
    if any(r < 0 for r in rs):
        raise typer.BadParameter("--domains must be >= 0")
    from riskdr_core.registry import names

    task, task_config = _task(task, config)
    if task not in names("tasks"):
        from riskdr_core.errors import PluginNotFoundError

        raise PluginNotFoundError(f"--task {task!r}: no such task; registered: "
                                  f"{', '.join(names('tasks'))}")
    _check_task(task, task_config)
    if shard_rollouts:
        if backend is None:  # the default list: its jittable backends
            backends = [b for b in backends if _jittable(b)]
        _check_jittable(backends)
    configs: dict[str, dict] = {"mujoco": {"nthread": nthread}} if nthread is not None else {}
    for opt in option or []:
        name, key, value = _option(opt)
        configs.setdefault(name, {})[key] = value
    _check_backends(backends, configs)
    _check_memory(backends, samples, rs, horizon, force_memory, task, task_config)
    rows = []
    for m in lib.run_bench(backends, samples, rs, repeats, horizon=horizon, knots=knots,
                           iterations=iterations, backend_configs=configs or None,
                           isolate=isolate, timeout=timeout, task=task,
                           task_config=task_config, shard_rollouts=shard_rollouts):
        if as_json:
            typer.echo(json.dumps(m))
        elif m.get("error"):
            typer.echo(f"{m['backend']} K={m['samples']} R={m['domains']}: "
                       f"failed: {m['error']}", err=True)
        else:
            typer.echo(f"{m['backend']} K={m['samples']} R={m['domains']}: "
                       f"{m['replan_ms_median']:.1f} ms/replan", err=True)
        rows.append(m)
    if not as_json:
        _table(rows)
    if any(m.get("error") for m in rows):
        raise typer.Exit(1)


def _task(task: str | None, config: Path | None) -> tuple[str, dict]:
    """The task's name and config: ``--task`` (default pusht, its default config), or the
    ``[task]`` table of the run or study file ``config`` (its path fields made absolute
    against the file's folder, as ``riskdr run`` and ``riskdr study`` read them)."""
    if config is None:
        return task or "pusht", {}
    from riskdr_core.errors import ConfigError
    from riskdr_core.experiment.config import read_file
    from riskdr_core.experiment.paths import resolve_paths

    data = read_file(str(config))
    table = data.get("task")
    if not isinstance(table, dict) or not isinstance(table.get("name"), str):
        raise ConfigError(f"--config {config}: no [task] table with a name (bench times "
                          "the task of a run or study file)")
    if task is not None and task != table["name"]:
        raise ConfigError(f"--task {task!r} and --config {config}'s task "
                          f"{table['name']!r} differ; give one of them")
    table = resolve_paths({"task": table}, config.parent)["task"]
    return table["name"], dict(table.get("config") or {})


def _check_task(task: str, config: dict) -> None:
    """The task's config validates against the task's own config model (one line)."""
    _check_config("tasks", task, config, "--config")


def _check_config(group: str, name: str, config: dict, flag: str) -> None:
    """``config`` validates against plugin ``name``'s config model; else one line, led by
    the command-line ``flag`` that gave it."""
    from pydantic import ValidationError

    from riskdr_core.errors import ConfigError
    from riskdr_core.registry import config_model, format_validation_error

    model = config_model(group, name)  # not found / not installed: one line
    try:
        model(**config)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(f"{group} plugin {name!r}", exc, model)
                          .replace("config for", f"{flag}: config for", 1)) from None


def _check_backends(backends: list[str], configs: dict[str, dict]) -> None:
    """Every backend measured is registered and installed, every ``--option`` names one of
    them and validates against its config (before any measurement starts)."""
    from riskdr_core.errors import ConfigError

    for name in configs:
        if name not in backends:
            raise ConfigError(f"--option {name}.*: backend {name!r} is not measured here "
                              f"(measured: {', '.join(backends)})")
    for name in backends:
        _check_config("backends", name, configs.get(name, {}), "--option")


def _check_memory(backends: list[str], samples: int, rs: list[int], horizon: float,
                  force: bool, task: str = "pusht", task_config: dict | None = None) -> None:
    """Refuse sizes whose memory estimate exceeds the available memory (before any run)."""
    from riskdr_core.experiment import memory
    from riskdr_core.experiment.config import validate_run

    for name in backends:
        for r in rs:
            cfg = validate_run({"backend": {"name": name}, "episode": {"domains": r},
                                "planner": {"samples": samples, "horizon": horizon},
                                "task": {"name": task, "config": dict(task_config or {})}})
            memory.check(memory.estimate(cfg), force=force,
                         what=f"bench {name} K={samples} R={r}")


def _jittable(name: str) -> bool:
    from riskdr_core.registry import load

    return bool(load("backends", name).jittable)


def _check_jittable(backends: list[str]) -> None:
    """Refuse ``--shard-rollouts`` with a host backend (before any run)."""
    from riskdr_core.errors import ConfigError

    for name in backends:
        if not _jittable(name):
            raise ConfigError(f"--shard-rollouts needs jittable backends (mjx, warp); "
                              f"backend {name!r} runs its rollouts on the host: drop "
                              f"--backend {name} or --shard-rollouts")


def _option(text: str) -> tuple[str, str, object]:
    """``BACKEND.KEY=VALUE`` → ``(backend, key, value)``; VALUE parsed like ``--set``'s."""
    from riskdr_core.experiment.config import parse_value

    head, sep, raw = text.partition("=")
    name, dot, key = head.partition(".")
    if not (sep and dot and name and key):
        raise typer.BadParameter(f"--option {text!r}: expected BACKEND.KEY=VALUE, e.g. "
                                 "warp.graph=false")
    return name.strip(), key.strip(), parse_value(raw.strip())


def _mem(m: dict) -> str:
    """Peak device memory cell: JAX's plus Warp's pool, MiB; '-' where not measured."""
    parts = [m.get(k) for k in ("jax_peak_mb", "warp_peak_mb")]
    if all(p is None for p in parts):
        return "-"
    return f"{sum(p or 0.0 for p in parts):.0f}"


def _table(rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="riskdr bench: one replan vs the physics floor")
    for col in ("backend", "K", "R", "replan ms", "p10-p90", "floor ms", "ratio", "steps/s",
                "compile s", "peak MiB"):
        t.add_column(col, justify="left" if col == "backend" else "right")
    for m in rows:
        if m.get("error"):
            t.add_row(m["backend"], str(m["samples"]), str(m["domains"]),
                      f"[red]{m['error'][:40]}[/red]", "", "", "", "", "", "")
            continue
        ratio = m["floor_ratio"]
        style = "green" if ratio <= 1.10 else "yellow"
        t.add_row(m["backend"], str(m["samples"]), str(m["domains"]),
                  f"{m['replan_ms_median']:.1f}",
                  f"{m['replan_ms_p10']:.1f}-{m['replan_ms_p90']:.1f}",
                  f"{m['floor_ms_median']:.1f}", f"[{style}]{ratio:.2f}[/{style}]",
                  f"{m['steps_per_s'] / 1e3:.0f}k", f"{m['compile_s']:.1f}", _mem(m))
    console = Console()
    if not console.is_terminal:  # piped or captured: 80 columns would cut the headers
        console = Console(width=max(console.width, 120))
    console.print(t)
    if rows:
        devices = sorted({m["device"] for m in rows})
        console.print("ratio = replan / physics floor (same K·R rollouts, no sampling or "
                      "costs); device: " + "; ".join(devices) + f" | jax {rows[0]['jax']}")


def register(app: typer.Typer) -> None:
    app.command("bench", short_help="Time a replan against the physics floor, per backend and R.")(
        bench)
