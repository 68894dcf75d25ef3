"""``riskdr study``, ``riskdr plot`` and ``riskdr landscape``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.workload import OUTPUT_BOUND, TIME_BOUND_S, duration

Set = Annotated[list[str] | None, typer.Option(
    "--set", metavar="PATH=VALUE",
    help="Override a field: --set risk.config.alpha=0.1 (base config), "
         "--set study.seeds=3, --set 'study.grid.risk.name=[mean,max]' (repeatable).")]


def study(
    config: Annotated[Path | None, typer.Argument(
        help="Study file (TOML/YAML): a run config plus a [study] table.")] = None,
    preset: Annotated[str | None, typer.Option(
        help="Run a shipped preset instead of a file (see --list-presets).")] = None,
    out: Annotated[Path | None, typer.Option(
        help="Results directory (default: results/<preset or file name>).")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Recompute every cell, even finished ones; replace another study "
                        "found in OUT.")] = False,
    list_presets: Annotated[bool, typer.Option(
        "--list-presets", help="List the shipped presets and exit.")] = False,
    figures: Annotated[bool, typer.Option(help="Write figures at the end.")] = True,
    report: Annotated[bool, typer.Option(
        help="Write report.html at the end (riskdr report).")] = True,
    progress: Annotated[bool, typer.Option(help="Show a progress bar with ETA.")] = True,
    cpu_devices: Annotated[int | None, typer.Option(
        min=1, help="Split each cell's seeds over N CPU devices (XLA host devices; about 2x "
                    "faster on a 2-core CPU; results then match one device only to float "
                    "round-off). Default: XLA_FLAGS as set.")] = None,
    executor: Annotated[str | None, typer.Option(
        help="Where the cells run: an executor plugin (riskdr.executors): local (this "
             "process) or ray (Ray actors, one GPU or CPU each), as NAME or "
             "NAME:KEY=VALUE,... Default: study.executor (local).")] = None,
    reuse: Annotated[list[Path] | None, typer.Option(
        metavar="DIR",
        help="Another study's results directory (repeatable): its finished cells of the "
             "same resolved config and seeds are copied in instead of computed.")] = None,
    force_memory: Annotated[bool, typer.Option(
        "--force-memory", help="Run even if the memory estimate of a cell exceeds the "
                               "available memory.")] = False,
    force_size: Annotated[bool, typer.Option(
        "--force-size", help=f"Run even if the study's estimated wall time (over "
                             f"{duration(TIME_BOUND_S)}) or output (over "
                             f"{OUTPUT_BOUND / 2**30:g} GiB or the free disk space) is past "
                             "its bound; unlike --force, recomputes nothing.")] = False,
    overrides: Set = None,
    plugin_options: dict[Any, Any] | None = None,
) -> None:
    """Run a grid of configs x seeds (resumable: re-run the same command to continue).

    Writes study.json, environment.json, cells/, trials.csv, paired.csv, curves.npz,
    summary.md and figures (fig2a_cost, fig2b_<name>_error per declared error,
    cost_vs_<param>) to OUT.
    OUT belongs to one study: another study there is refused without --force, unless it
    grows the recorded one (same seeds, all its cells kept); a study that is running holds
    a lock on it.
    """
    from riskdr_core.experiment import grid
    if list_presets:
        presets = grid.list_presets()
        width = max((len(name) for name, _ in presets), default=0)
        for name, desc in presets:
            typer.echo(f"{name:{width}s}  {desc}")
        return
    if (config is None) == (preset is None):
        raise ConfigError("give a study file or --preset NAME (not both); "
                          "see riskdr study --list-presets")
    if preset is not None:
        cfg = grid.load_preset(preset, overrides or [])
        name = preset
    else:
        assert config is not None
        cfg = grid.load_study(config, overrides or [])
        name = config.stem
    out_dir = out or Path("results") / name
    if cpu_devices is not None:  # before anything starts JAX (the memory check does)
        _set_cpu_devices(cpu_devices)
    from riskdr_core import registry
    from riskdr_core.experiment import memory

    execution = _execution(cfg, executor, plugin_options or {})
    exe = registry.load("executors", execution.executor.name, **execution.executor.config)
    if not exe.in_process:  # the workers compute: keep this driver off their GPUs
        memory.keep_jax_on_cpu()
    plan = grid.plan_study(cfg, execution)  # every cell resolved, once
    memory.check_study(plan, force=force_memory)
    from riskdr_core.experiment import workload

    workload.check(workload.study_workload(plan), out_dir, force=force_size, what="the study",
                   hint="--force-size",
                   lower="study.seeds, episode.seconds or the grid's K and R")
    note = cfg.backend_note()
    if note:  # information, not an error: stdout (stderr holds only the one error line)
        typer.echo(note)

    import time

    from riskdr_core.study import run_study

    t0 = time.perf_counter()
    res = run_study(plan, out_dir, force=force, progress=progress, log=typer.echo,
                    figures=figures, executor=exe, reuse=reuse)
    typer.echo(f"{counts_line(res)}; {time.perf_counter() - t0:.1f} s")
    typer.echo(f"wrote {out_dir} (summary.md, trials.csv, paired.csv"
               + (", figures)" if figures else ")"))
    if report:
        from riskdr_core.tools.report import write_report

        typer.echo(f"wrote {write_report(out_dir, log=typer.echo)}")


def _execution(cfg: Any, executor: str | None, options: dict[Any, Any]) -> Any:
    """The study's :class:`~riskdr_core.experiment.config.ExecutionConfig` with ``--executor``
    and the executor plugin's own flags (``--workers``, ...) applied over its file's keys."""
    from riskdr_core.cli.plugin_flags import check_flags
    from riskdr_core.validation import PluginRef, parse_plugin_spec

    execution = cfg.execution
    ref = execution.executor
    if executor is not None:
        given = PluginRef.model_validate(parse_plugin_spec(executor, "--executor"))
        ref = given if given.name != ref.name else PluginRef(
            name=ref.name, config={**ref.config, **given.config})
    config = {**ref.config, **check_flags(options, "executors", ref.name)}
    return execution.model_copy(update={"executor": PluginRef(name=ref.name, config=config)})


def _set_cpu_devices(n: int) -> None:
    """Ask XLA for ``n`` host devices; only works before JAX starts its backends."""
    import os
    import re

    flags = re.sub(r"--xla_force_host_platform_device_count=\S+", "",
                   os.environ.get("XLA_FLAGS", "")).strip()
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    import jax

    cpus = jax.local_devices(backend="cpu")
    if len(cpus) != n:
        typer.echo(f"note: --cpu-devices {n} had no effect (JAX already started with "
                   f"{len(cpus)} CPU device(s))", err=True)


def plot(
    results: Annotated[Path, typer.Argument(help="A study results directory.")],
) -> None:
    """Regenerate a study's figures, summary.md, trials.csv, paired.csv and curves.npz from
    its cells."""
    from riskdr_core.study import load_results, write_outputs

    res = load_results(results)
    if res.missing:
        typer.echo(f"note: {len(res.missing)} of {len(res.cells)} cells are not finished; "
                   "figures show the finished ones")
    paths = write_outputs(res)
    typer.echo(f"wrote {len(paths)} files to {results}")


def landscape(
    risk: Annotated[list[str] | None, typer.Option(
        "--risk", help="Risk operator, repeatable; options as name:key=value,... "
                       "(e.g. --risk cvar:alpha=0.2,tail=lower). Default: mean, max, min.")
    ] = None,
    deltas: Annotated[str, typer.Option(
        help="Comma-separated perturbation magnitudes δ (one row each).")] = "0.1,0.3,0.5",
    domains: Annotated[int, typer.Option(help="R shifted domains.")] = 16,
    seed: Annotated[int, typer.Option(help="Seed of the shifts ε ~ U(-δ, δ).")] = 0,
    num_u: Annotated[int, typer.Option(help="Grid points of u.")] = 801,
    out: Annotated[Path, typer.Option(help="Output directory.")] = Path("results/landscape"),
) -> None:
    """Fig. 3: a two-minimum cost J(u), R shifted domains and their risk aggregates.

    Writes landscape.png/pdf, landscape.csv, landscape.npz and landscape.json to OUT.
    """
    from riskdr_core.tools.landscape import landscape as make
    from riskdr_core.tools.landscape import write_landscape

    try:
        ds = [float(x) for x in deltas.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"--deltas {deltas!r}: give comma-separated numbers, e.g. "
                          "0.1,0.3,0.5") from None
    res = make(risks=risk or ["mean", "max", "min"], deltas=ds, domains=domains, seed=seed,
               num_u=num_u)
    write_landscape(res, out)
    for name, w in res.basin_width.items():
        typer.echo(f"{name:>16s}: narrow-well basin width "
                   + ", ".join(f"δ={d:g}: {x:.3f}" for d, x in zip(res.deltas, w, strict=True))
                   + f" (nominal {res.base_basin_width:.3f})")
    typer.echo(f"wrote {out}")


def register(app: typer.Typer) -> None:
    from riskdr_core.cli.plugin_flags import with_plugin_flags

    app.command("study", short_help="Run a resumable grid of cells x seeds.")(
        with_plugin_flags(["executors"], before="reuse")(study))
    app.command("plot", short_help="Redraw a study's figures and tables from its cells.")(plot)
    app.command("landscape", short_help="Fig. 3: risk operators on a 1-D cost landscape.")(
        landscape)


def counts_line(res: Any) -> str:
    """``"1 cell(s) computed, 2 written from a twin's trials, 0 already finished, 3 in all"``
    for a :class:`~riskdr_core.study.StudyResults` (twins: cells written from another
    cell's trials, ``timing.same_as``)."""
    twins = [c for c in res.computed if (res.timing.get(c) or {}).get("same_as")]
    return (f"{len(res.computed) - len(twins)} cell(s) computed, "
            + (f"{len(twins)} written from a twin's trials, " if twins else "")
            + f"{len(res.skipped)} already finished, "
            + (f"{len(res.reused)} reused, " if res.reused else "")
            + f"{len(res.cells)} in all")
