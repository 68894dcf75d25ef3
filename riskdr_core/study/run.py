"""Running a study: resolve the config, expand and group the grid, run what is not finished.

:func:`run_study` writes ``study.json`` and ``environment.json``, skips the cells already
committed with the same config hash and seeds, hands the rest to an executor
(:mod:`riskdr_core.study.executor`; ``local`` runs them here compile group by compile group,
:mod:`riskdr_core.study.groups`), commits each cell as soon as it is finished
(:mod:`riskdr_core.study.store`) and writes the tables and figures at the end
(:mod:`riskdr_core.study.summary`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.config import ExecutionConfig, PluginRef
from riskdr_core.experiment.grid import (
    Cell,
    StudyConfig,
    StudyPlan,
    load_preset,
    load_study,
    plan_study,
)
from riskdr_core.experiment.plugin_checks import nonfinite_note
from riskdr_core.experiment.results import atomic_write_json, environment, prepare_out_dir
from riskdr_core.protocols import Executor
from riskdr_core.study.executor import CellResult, WorkUnit
from riskdr_core.study.groups import Group, group_cells
from riskdr_core.study.owner import check_owner, exclusive_lock
from riskdr_core.study.paired import reference_map
from riskdr_core.study.provenance import cell_provenance, check_provenance
from riskdr_core.study.store import (
    STUDY_FORMAT,
    cell_json,
    cell_task,
    clean_temp_files,
    code_version,
    collect,
    declared_errors,
    find_reusable,
    read_cell,
    stored_errors,
    write_cell,
)
from riskdr_core.study.summary import check_output_paths, write_outputs
from riskdr_core.study.tables import StudyResults
from riskdr_core.study.twins import one_domain_twins, twin_timing


@contextlib.contextmanager
def _progress(enabled: bool, total: int, log: Callable[[str], None]
              ) -> Iterator[tuple[Callable[..., None], Callable[[str], None]]]:
    if not enabled:
        yield (lambda **_: None), log
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                  MofNCompleteColumn(), TextColumn("cells"), TimeElapsedColumn(),
                  TextColumn("ETA"), TimeRemainingColumn()) as bar:
        job = bar.add_task("study", total=total)

        def update(**kw: Any) -> None:
            bar.update(job, **kw)

        yield update, bar.console.print


def _resolve(config: StudyConfig | str | Path | dict[str, Any]) -> StudyConfig:
    """A study config from a config, a file, a dict or a preset name (validated)."""
    if isinstance(config, StudyConfig):
        return config
    if isinstance(config, str) and not Path(config).suffix and not Path(config).exists():
        return load_preset(config)
    return load_study(config)


def _executor(executor: Executor | PluginRef | str) -> Executor:
    if isinstance(executor, Executor):
        return executor
    from riskdr_core import registry

    if isinstance(executor, PluginRef):
        return registry.load("executors", executor.name, **executor.config)
    return registry.load("executors", executor)


def study_record(study: StudyConfig, cells: list[Cell], groups: list[Group],
                 provenance: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """What ``study.json`` holds (``provenance``: cell id -> its task's, where declared)."""
    from riskdr_core import __version__

    prov = provenance or {}
    gid = {c.id: i for i, g in enumerate(groups) for c in g.cells}
    return {"format": STUDY_FORMAT, "riskdr_version": __version__,
            "config": study.file_dict(), "seeds": study.seed_list(),
            "axes": [{"path": p, "values": v} for p, v in study.axes()],
            "groups": [{"index": i, "cells": [c.id for c in g.cells],
                        "risk_bank": [r.model_dump(mode="json") for r in g.bank]}
                       for i, g in enumerate(groups)],
            "cells": [dict(c.as_dict(), group=gid[c.id],
                           risk_index=groups[gid[c.id]].risk_index[c.id],
                           **({"provenance": prov[c.id]} if c.id in prov else {}))
                      for c in cells]}


def _plan(out: Path, cells: list[Cell], seeds: list[int], code: dict[str, Any], *,
          force: bool, log: Callable[[str], None], reuse: list[Path] | None = None,
          tasks: dict[str, Any] | None = None
          ) -> tuple[dict[str, bool], list[str], list[str]]:
    """Which cells to run (cell id -> True), which are finished (skipped) and which were
    copied from the ``reuse`` directories (:func:`find_reusable`), with notes. A finished
    cell counts only if its errors are the ones its task declares now (``tasks`` caches
    the tasks built to ask, :func:`declared_errors`)."""
    tasks = {} if tasks is None else tasks
    cells_dir = out / "cells"
    ids = {c.id for c in cells}
    stale = sorted(p.stem for p in cells_dir.glob("*.json") if p.stem not in ids)
    if stale:
        log(f"note: ignoring {len(stale)} cell file(s) in {cells_dir} that are not part of "
            f"this study (another config): {', '.join(stale[:5])}"
            + (" ..." if len(stale) > 5 else ""))
    todo: dict[str, bool] = {}
    skipped: list[str] = []
    reused: list[str] = []
    other_code: list[str] = []
    for c in cells:
        if force:
            todo[c.id] = True
            continue
        errors = declared_errors(c, tasks)
        rec, why = read_cell(out, c, seeds, errors=errors)
        if rec is not None:
            skipped.append(c.id)
        elif reuse and (found := find_reusable(reuse, c, seeds, errors=errors)) is not None:
            src, rec = found
            timing = {**rec["timing"], "reused_from": str(src)}
            write_cell(out, c, seeds, rec["trials"], rec["curves"], timing,
                       rec.get("code") or None, stored_errors(rec))
            log(f"cell {c.id}: reused from {src} (the same config and seeds)")
            reused.append(c.id)
        if rec is not None:
            if rec.get("code") and rec["code"] != code:
                other_code.append(c.id)
            todo[c.id] = False
        else:
            todo[c.id] = True
            if why:
                log(f"note: recomputing cell {c.id}: {why}")
    if other_code:
        log(f"note: {len(other_code)} finished cell(s) were computed by other code (riskdr "
            "git revision or package versions differ); they are kept: use --force to "
            "recompute them")
    if skipped:
        log(f"resuming: {len(skipped)} of {len(cells)} cells already finished in {out}")
    return todo, skipped, reused


def _reuse_dirs(reuse: list[str | Path], out: Path) -> list[Path]:
    dirs: list[Path] = []
    for r in reuse:
        d = Path(r)
        if not (d / "cells").is_dir():
            raise ConfigError(f"reuse: {str(d)!r} is not a study results directory (it has no "
                              "cells/ folder)")
        if d.resolve() != out.resolve():
            dirs.append(d)
    return dirs


# Python functions that C code calls back (a garbage-collection callback of JAX's, Warp's
# XLA FFI callbacks): an exception raised in them does not reach the study. Python drops it
# with a traceback ("Exception ignored ..."), and through ctypes the C caller gets garbage
# (on a GPU, a Ctrl-C in Warp's FFI callback ended the process in "free(): invalid size").
_FOREIGN_CALLBACKS = frozenset({"_xla_gc_callback", "platform_callback", "ffi_callback"})


def _in_foreign_callback(frame: Any) -> bool:
    """Whether ``frame`` or a caller of it is one of :data:`_FOREIGN_CALLBACKS`."""
    while frame is not None:
        if frame.f_code.co_name in _FOREIGN_CALLBACKS:
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def _sigint_flag(flag: threading.Event) -> Iterator[None]:
    """While running, a Ctrl-C also sets ``flag`` before raising ``KeyboardInterrupt``.

    Inside a callback from C (:data:`_FOREIGN_CALLBACKS`) the handler raises nothing: it
    sets the flag, which stops the study once the running call's cells are committed, and
    says so. A second Ctrl-C there quits at once (exit status 130): finished cells are on
    disk already. Only installed over Python's own handler, in the main thread; restored
    after.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if not _in_foreign_callback(frame):
            flag.set()
            raise KeyboardInterrupt
        if flag.is_set():
            sys.stderr.write("interrupted: the finished cells are saved; run the same "
                             "command again to resume\n")
            sys.stderr.flush()
            os._exit(130)
        flag.set()
        sys.stderr.write("stopping once the running cells are saved (Ctrl-C again quits "
                         "now, keeping the finished cells)\n")
        sys.stderr.flush()

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def run_study(config: StudyPlan | StudyConfig | str | Path | dict[str, Any],
              out_dir: str | Path = "results/study", *, force: bool = False,
              progress: bool = False, log: Callable[[str], None] = print,
              on_cell: Callable[[Cell, dict[str, Any]], None] | None = None,
              figures: bool = True, executor: Executor | str | None = None,
              reuse: list[str | Path] | None = None,
              execution: ExecutionConfig | None = None) -> StudyResults:
    """Run (or resume) a study into ``out_dir``; returns its :class:`StudyResults`.

    Args:
      config: a :class:`~riskdr_core.experiment.grid.StudyPlan` (a study resolved once by
        :func:`~riskdr_core.experiment.grid.plan_study`), a
        :class:`~riskdr_core.experiment.grid.StudyConfig`, a study file path, a dict, or a
        preset name.
      out_dir: the results directory (created; an existing file there is an error).
      force: recompute every cell, even finished ones, and replace another study found in
        ``out_dir`` (without it, a directory holding another study is refused).
      progress: show a rich progress bar (with ETA) over cells.
      log: where notes go (skipped / recomputed cells, compile times). A Ctrl-C
        (``KeyboardInterrupt``, raised again) says on stderr how many cells are saved.
      on_cell: called as ``on_cell(cell, timing)`` after each *computed* cell is committed.
      figures: write figures (trials.csv, curves.npz and summary.md are always written).
      executor: where the cells run: an :class:`~riskdr_core.protocols.Executor`, or the
        name of an executor plugin (``riskdr.executors``: ``local``, ``ray``); default:
        ``study.executor`` (``local``: this process, group after group). Whatever runs the
        cells, this process commits each one (a duplicate result is dropped).
      execution: how the cells are batched and where they run
        (:class:`~riskdr_core.experiment.config.ExecutionConfig`; default: the plan's, else
        the study file's ``[study]`` keys). Not part of the study's identity.
      reuse: other results directories whose finished cells of the same resolved config
        and seeds are copied in instead of computed (another grid or study that shares
        cells with this one; their ``timing`` records ``reused_from``). Not with ``force``.

    Raises:
      ConfigError: invalid study config or executor, ``out_dir`` holds another study or
        is in use by another process, or a ``reuse`` entry is not a results directory
        (nothing runs).
      OutputError: an output path cannot be written (checked before anything runs; a
        write that fails at the end loses no committed cell).
      Exception: what a compile group raised while running (a plugin that breaks at run
        time, running out of memory), once the other groups have run (with the ``local``
        executor) and the finished cells' tables are written.
    """
    given = config if isinstance(config, StudyPlan) else None
    study = given.config if given is not None else _resolve(config)
    run_on = execution or (given.execution if given is not None else study.execution)
    exe = _executor(executor if executor is not None else run_on.executor)
    plan = given if given is not None else plan_study(study, run_on)  # every cell resolved
    cells = list(plan.cells)
    reference_map(study, cells)  # validate study.reference before anything runs
    groups = group_cells(cells)
    seeds = plan.seeds
    reuse_dirs = _reuse_dirs(reuse or [], Path(out_dir))  # before out_dir is made
    out = prepare_out_dir(out_dir)
    tasks: dict[str, Any] = {}  # the cells' tasks, built once: their declared errors
    names = list(dict.fromkeys(n for c in cells for n in declared_errors(c, tasks) or ()))
    check_output_paths(out, study.axes(), figures=figures, errors=names)
    with exclusive_lock(out):
        if check_owner(out, study, force=force, cells=cells, log=log):
            log(f"note: {out} held another study; replacing it (--force)")
        cells_dir = out / "cells"
        cells_dir.mkdir(exist_ok=True)
        clean_temp_files(cells_dir)
        prov = cell_provenance(cells, lambda c: cell_task(c, tasks))
        check_provenance(out, prov, lambda cid: cell_json(out, cid).is_file(), force=force)
        atomic_write_json(out / "study.json", study_record(study, cells, groups, prov))
        env = environment()
        code = code_version(env)
        atomic_write_json(out / "environment.json", env)

        todo, skipped, reused = _plan(out, cells, seeds, code, force=force, log=log,
                                      reuse=reuse_dirs, tasks=tasks)
        # a twin (R = 0 or 1) is written from its source's trials when both are to be computed
        by_id = {c.id: c for c in cells}
        twins_of: dict[str, list[Cell]] = {}
        for a, src in one_domain_twins(cells).items():
            if todo[a] and todo[src]:
                twins_of.setdefault(src, []).append(by_id[a])
        follows = {t.id for ts in twins_of.values() for t in ts}
        units = [WorkUnit(gi, g, run_cells, tuple(seeds), run_on.seed_batch,
                          run_on.cells_per_call, run_on.devices,
                          plan.cache.load("backends", g.cells[0].config.backend).jittable
                          and g.cells[0].config.episode.mode == "lockstep")
                 for gi, g in enumerate(groups)
                 if (run_cells := tuple(c for c in g.cells
                                        if todo[c.id] and c.id not in follows))]
        computed: list[str] = []
        committed: set[str] = set()
        ctrl_c = threading.Event()
        failure: Exception | None = None
        try:
            with _progress(progress, len(cells), log) as (update, say):
                update(completed=len(skipped) + len(reused), description="study")

                def commit(r: CellResult) -> bool:
                    c, timing = r.cell, r.timing
                    if c.id in committed or not todo.get(c.id, False):
                        return False  # a duplicate (a retried unit) or not asked for
                    write_cell(out, c, seeds, r.trials, r.curves, timing, code,
                               r.errors or None)
                    committed.add(c.id)
                    computed.append(c.id)
                    g = groups[r.group_index]
                    jit = bool(timing.get("includes_jit"))
                    if timing.get("compile_s") or jit:
                        say(f"group {r.group_index + 1}/{len(groups)} ({len(g.cells)} cells, "
                            f"risk bank {[b.name for b in g.bank]}): "
                            + (f"built in {timing['compile_s']:.1f} s; its JIT compilation "
                               "runs in its first cell and is counted in that cell's time "
                               "(marked † in summary.md)" if jit else
                               f"compiled in {timing['compile_s']:.1f} s"))
                    update(advance=1, description=c.name)
                    say(f"cell {c.id}: {timing['wall_s']:.1f} s"
                        + (" including JIT compilation" if jit else "")
                        + f", {timing['planning_ms']:.1f} ms/replan for {len(seeds)} seeds")
                    if warning := nonfinite_note(c.config, r.trials, timing.get("num_replans", 0)):
                        say(f"cell {c.id}: {warning}")
                    if on_cell is not None:
                        on_cell(c, timing)
                    for t in twins_of.get(c.id, []):
                        t_timing = twin_timing(timing, c)
                        write_cell(out, t, seeds, r.trials, r.curves, t_timing, code,
                                   r.errors or None)
                        committed.add(t.id)
                        computed.append(t.id)
                        update(advance=1, description=t.name)
                        say(f"cell {t.id}: the trials of {c.id} (at R = "
                            f"{c.config.episode.domains}, one domain, {t.config.risk.name} "
                            f"and {c.config.risk.name} score alike)")
                        if on_cell is not None:
                            on_cell(t, t_timing)
                    if ctrl_c.is_set():  # a Ctrl-C that Python swallowed (e.g. in a GC
                        raise KeyboardInterrupt  # callback) still stops after this cell
                    return True

                if units:
                    with _sigint_flag(ctrl_c):
                        exe.run(units, commit, say)
        except KeyboardInterrupt:  # on stderr: stdout may be a pipe or a log file
            sys.stderr.write(f"interrupted: {len(skipped) + len(reused) + len(computed)} of "
                             f"{len(cells)} cells are saved in {out}; run the same command "
                             "again to resume\n")
            sys.stderr.flush()
            raise
        except Exception as exc:  # a failed group: the tables of the finished cells first
            failure = exc
        results = collect(out, study, cells, seeds)
        results.computed, results.skipped, results.reused = computed, skipped, reused
        try:
            write_outputs(results, figures=figures)
        finally:
            if failure is not None:  # raised by a group, once the finished cells are tabulated
                log(f"{len(results.missing)} of {len(cells)} cells are not finished (the "
                    f"failure below); the finished ones are saved and tabulated in {out}")
                raise failure
        return results
