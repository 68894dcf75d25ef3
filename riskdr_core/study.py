"""Studies: a grid of run configs × S seeds, resumable, into one results directory.

``run_study(config, out_dir)`` expands the grid (:mod:`riskdr_core.grid`), groups cells that
can share one compiled episode (:func:`riskdr_core.build.static_key`: same static sizes,
any risk operator via the planner's risk bank, any float options of the algorithm / task),
compiles one episode per group and runs each cell's seeds in one ``vmap``-ed call, cell after
cell. Each finished cell is committed at once, atomically::

    RESULTS/
      study.json          resolved study config, the expanded cells, groups and risk banks
      environment.json    versions, devices, git revision
      cells/<id>.npz      per-step curves of a cell (cost, position / orientation error)
      cells/<id>.json     the cell's resolved config, hash, seeds, per-trial metrics and
                          timing; written last (write-then-rename): a cell counts as finished
                          only when this file exists and matches its .npz (sha256)
      trials.csv          one row per cell × seed (plus trials.parquet if pyarrow is present)
      curves.npz          per-step curves of every cell: "<id>/time", "<id>/position_error"...
      summary.md          mean ± SE per cell
      fig2a_cost.png/pdf, fig2b_position_error.png/pdf, cost_vs_<param>.png/pdf

Re-running the same command resumes: finished cells whose config hash and seeds match are
skipped; a cell file made with other seeds or another config is never mixed in (it is
recomputed, with a note). ``force=True`` recomputes every cell. A killed run (SIGINT,
SIGKILL) loses at most the cell in progress.

Timing: ``planning_ms`` is the wall time of a cell's run divided by its number of replans,
with the ``S`` seeds batched in one call (it includes the execution steps on the true model
and excludes compilation); ``planning_ms_per_seed`` divides it by ``S`` further.

Devices: with several local devices (GPUs, or CPU devices from
``XLA_FLAGS=--xla_force_host_platform_device_count=2``, about 2x faster on a 2-core CPU) the
seeds of each call are split over them. Results then agree with a one-device run only to
float round-off (XLA compiles the partitioned program differently), so each cell records
its devices in ``timing``.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.config import PluginRef, RunConfig
from riskdr_core.errors import ConfigError
from riskdr_core.grid import (
    DOMAINS_AXIS,
    Cell,
    StudyConfig,
    expand,
    load_preset,
    load_study,
    plugin_field,
)
from riskdr_core.results import atomic_write_json, atomic_write_text, environment, prepare_out_dir

__all__ = [
    "Cell",
    "Group",
    "StudyConfig",
    "StudyResults",
    "group_cells",
    "load_preset",
    "load_results",
    "load_study",
    "run_study",
    "summarize",
    "write_outputs",
]

CELL_FORMAT = "riskdr-study-cell/1"
STUDY_FORMAT = "riskdr-study/1"
CURVES = ("cost", "position_error", "orientation_error")
METRICS = ("time_avg_cost", "final_position_error", "final_orientation_error",
           "time_to_goal", "success", "planning_ms", "planning_ms_per_seed", "nonfinite")


# ------------------------------------------------------------------------------ grouping
@dataclass(frozen=True)
class Group:
    """Cells that share one compiled episode.

    Attributes:
      key: :func:`riskdr_core.build.static_key` of its cells.
      cells: in grid order.
      bank: the risk bank (one plugin ref per distinct risk static key, in the order of
        first appearance among *all* cells of the group, so a resumed run compiles the
        same bank).
      risk_index: cell id -> index of its risk operator in ``bank``.
    """

    key: str
    cells: tuple[Cell, ...]
    bank: tuple[PluginRef, ...]
    risk_index: dict[str, int] = field(hash=False)


def group_cells(cells: list[Cell]) -> list[Group]:
    """Group cells by static key (first appearance order)."""
    from riskdr_core import build

    by_key: dict[str, list[Cell]] = {}
    for c in cells:
        by_key.setdefault(build.static_key(c.config), []).append(c)
    groups = []
    for key, members in by_key.items():
        bank_keys: list[str] = []
        bank: list[PluginRef] = []
        index: dict[str, int] = {}
        for c in members:
            rk = build.risk_static_key(c.config.risk)
            if rk not in bank_keys:
                bank_keys.append(rk)
                bank.append(c.config.risk)
            index[c.id] = bank_keys.index(rk)
        groups.append(Group(key, tuple(members), tuple(bank), index))
    return groups


# ------------------------------------------------------------------------------ results
@dataclass
class StudyResults:
    """A study's results (from :func:`run_study` or :func:`load_results`).

    Attributes:
      out_dir: the results directory.
      config: the study config.
      cells: every cell of the grid, in grid order.
      trials: one row per finished cell × seed, as in ``trials.csv``: ``cell``, one column
        per grid axis (its path), ``seed`` and the metrics (``time_avg_cost``,
        ``final_position_error``, ``final_orientation_error``, ``time_to_goal``, ``success``,
        ``planning_ms``, ``planning_ms_per_seed``, ``nonfinite``).
      curves: cell id -> ``{"time": (N,), "cost" | "position_error" | "orientation_error":
        (S, N)}``.
      timing: cell id -> ``{wall_s, compile_s, num_replans, planning_ms, ...}``.
      computed / skipped / missing: cell ids computed by this call, found finished, and
        not finished (a study interrupted or still running).
    """

    out_dir: Path
    config: StudyConfig
    cells: list[Cell]
    trials: list[dict[str, Any]]
    curves: dict[str, dict[str, np.ndarray]]
    timing: dict[str, dict[str, Any]]
    computed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return not self.missing

    @property
    def axes(self) -> list[tuple[str, list[Any]]]:
        return self.config.axes()

    def cell(self, **labels: Any) -> Cell:
        """The cell with these grid labels, keyed by last path component: ``cell(domains=
        'R4', name='max')``; full paths work through a dict: ``cell(**{'risk.name': 'max'})``."""
        for c in self.cells:
            if all(_match(c, k, v) for k, v in labels.items()):
                return c
        raise KeyError(f"no cell with {labels}")

    def cell_trials(self, cell_id: str) -> list[dict[str, Any]]:
        return [t for t in self.trials if t["cell"] == cell_id]

    def summary(self) -> list[dict[str, Any]]:
        return summarize(self)


def _match(cell: Cell, key: str, value: Any) -> bool:
    for path, label in cell.labels.items():
        if path == key or path.rsplit(".", 1)[-1] == key:
            return value in (label, cell.values[path])
    return False


# ------------------------------------------------------------------------------ cell files
def _cell_json(out: Path, cell_id: str) -> Path:
    return out / "cells" / f"{cell_id}.json"


def _cell_npz(out: Path, cell_id: str) -> Path:
    return out / "cells" / f"{cell_id}.npz"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic_write_npz(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Write-then-rename an .npz; returns its sha256."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    tmp = path.parent / f".{path.name}.{os.getpid()}.tmp"
    try:
        with tmp.open("wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return hashlib.sha256(data).hexdigest()


def code_version(env: dict[str, Any]) -> dict[str, Any]:
    """The parts of :func:`~riskdr_core.results.environment` that can change results."""
    return {"git_revision": env.get("git_revision"), "versions": env.get("versions", {})}


def write_cell(out: Path, cell: Cell, seeds: list[int], trials: list[dict[str, Any]],
               curves: dict[str, np.ndarray], timing: dict[str, Any],
               code: dict[str, Any] | None = None) -> None:
    """Commit one finished cell: its .npz first, then its .json (the commit marker).

    ``code`` (:func:`code_version`) records which code computed the cell.
    """
    npz = _cell_npz(out, cell.id)
    digest = _atomic_write_npz(npz, curves)
    atomic_write_json(_cell_json(out, cell.id), {
        "format": CELL_FORMAT, "id": cell.id, "config_hash": cell.hash, "seeds": seeds,
        "values": cell.values, "labels": cell.labels,
        "config": cell.config.model_dump(mode="json"), "trials": trials, "timing": timing,
        "curves_file": npz.name, "curves_sha256": digest, "code": code or {},
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")})


def read_cell(out: Path, cell: Cell, seeds: list[int]
              ) -> tuple[dict[str, Any] | None, str | None]:
    """A finished cell's record (with its curves under ``"curves"``), or ``(None, why)``.

    ``why`` is None when there is no cell file at all, else the reason it is not trusted.
    """
    path = _cell_json(out, cell.id)
    if not path.is_file():
        return None, None
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return None, f"unreadable cell file ({type(exc).__name__})"
    if not isinstance(rec, dict) or rec.get("format") != CELL_FORMAT:
        return None, "unknown cell file format"
    if rec.get("config_hash") != cell.hash or rec.get("id") != cell.id:
        return None, "it was made with another config (hash mismatch)"
    if rec.get("seeds") != seeds:
        return None, f"it was made with seeds {rec.get('seeds')} (now {seeds})"
    npz = _cell_npz(out, cell.id)
    if not npz.is_file() or _sha256(npz) != rec.get("curves_sha256"):
        return None, "its curves file is missing or does not match"
    try:
        with np.load(npz) as z:
            curves = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError) as exc:
        return None, f"unreadable curves file ({type(exc).__name__})"
    if any(k not in curves or curves[k].shape[0] != len(seeds) for k in CURVES):
        return None, "its curves file lacks curves for every seed"
    if len(rec.get("trials", [])) != len(seeds):
        return None, "it lacks trials for every seed"
    rec["curves"] = curves
    return rec, None


def _clean_temp_files(cells_dir: Path) -> None:
    for p in cells_dir.glob(".*.tmp"):
        with contextlib.suppress(OSError):
            p.unlink()


# ------------------------------------------------------------------------------ running
def _cast(tree: Any) -> Any:
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tree)


def cell_planner_params(planner: Any, cell: Cell, risk_index: int) -> Any:
    """The :class:`~riskdr_core.planner.PlannerParams` of one cell: its risk operator's
    params at ``risk_index`` and its own SPC and task float params."""
    from riskdr_core import build, registry

    cfg = cell.config
    params = build.cell_params(planner, build.load_risk(cfg.risk), risk_index)
    spc = registry.load("spc", cfg.algorithm.name, **cfg.algorithm.config)
    task = registry.load("tasks", cfg.task.name, **cfg.task.config)
    return params._replace(spc=_cast(spc.params), task=_cast(task.params))


_COMPILED: OrderedDict[tuple[Any, ...], tuple[Any, Any, Any, float]] = OrderedDict()
_COMPILED_MAX = 4


def clear_compiled() -> None:
    """Drop the in-process cache of compiled episodes."""
    _COMPILED.clear()


class _GroupRunner:
    """Builds (once) and runs the episode of one group.

    With several local devices (GPUs, or CPU devices made with
    ``XLA_FLAGS=--xla_force_host_platform_device_count=N``) the seeds of each call are
    split over them (padded to a multiple of the device count). With ``cells_per_call > 1``
    (jittable backends) several cells of the group run in one call
    (:meth:`~riskdr_core.episode.Episode.run_cells`, the last call padded by repeating a
    cell); each cell's ``wall_s`` is then the call's wall time divided by its cells.

    Compiled episodes are kept in a small in-process cache keyed by the group's static key,
    its risk bank, the seed batch size, cells per call and the device count, so calling
    :func:`run_study` again in the same process (a changed float option, ``force=True``)
    does not recompile.
    """

    def __init__(self, group: Group, seeds: list[int], seed_batch: int | None,
                 cells_per_call: int = 1):
        import jax

        from riskdr_core import build

        self.group = group
        self.seeds = seeds
        self.batch = min(seed_batch or len(seeds), len(seeds))
        self.cpc = max(1, min(cells_per_call, len(group.cells)))
        self.devices = jax.local_devices()
        self.cache_key = (group.key, tuple(build.risk_static_key(r) for r in group.bank),
                          self.batch, self.cpc, len(self.devices))
        self.sharded = False
        self.stacked = False
        self.episode: Any = None
        self.fn: Callable[..., Any] | None = None
        self.compile_s = 0.0
        self.task: Any = None
        if self.cache_key in _COMPILED:
            _COMPILED.move_to_end(self.cache_key)
            self.episode, self.fn, self.task, self.sharded, self.stacked = (
                _COMPILED[self.cache_key])

    @property
    def call_size(self) -> int:
        """Seeds per call: the batch, padded to a multiple of the devices when sharded."""
        n = len(self.devices)
        return -(-self.batch // n) * n if self.sharded else self.batch

    def _keys(self, seeds: list[int]) -> Any:
        """Keys of ``seeds`` padded to :attr:`call_size` (repeating the last seed), split
        over the local devices along the seed axis when there are several."""
        import jax

        from riskdr_core.episode import seed_keys

        padded = seeds + [seeds[-1]] * (self.call_size - len(seeds))
        keys = seed_keys(padded)
        if self.sharded:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.array(self.devices), ("seeds",))
            keys = jax.device_put(keys, NamedSharding(mesh, PartitionSpec("seeds")))
        return keys

    def _params(self, planner: Any, cells: list[Cell]) -> Any:
        import jax
        import jax.numpy as jnp

        ps = [cell_planner_params(planner, c, self.group.risk_index[c.id]) for c in cells]
        if not self.stacked:
            return ps[0]
        ps += [ps[-1]] * (self.cpc - len(ps))
        return jax.tree.map(lambda *xs: jnp.stack(xs), *ps)

    def _build(self, cells: list[Cell]) -> None:
        from riskdr_core import build

        cfg = self.group.cells[0].config
        comps = build.load_components(cfg)
        risks = tuple(build.load_risk(r) for r in self.group.bank)
        t0 = time.perf_counter()
        if comps.backend.jittable:
            self.episode = build.build_episode(cfg, risks=risks, comps=comps)
            self.sharded = len(self.devices) > 1
            self.stacked = self.cpc > 1
            params = self._params(self.episode.planner, cells)
            keys = self._keys(self.seeds[:self.batch])
            import jax

            run = jax.jit(self.episode.run_cells) if self.stacked else self.episode.compiled_run()
            self.fn = run.lower(keys, params).compile()
        else:
            try:
                from riskdr_core.host_episode import build_host_episode
            except ImportError as exc:
                raise ConfigError(f"backend {cfg.backend.name!r} runs on the host, but "
                                  f"riskdr_core.host_episode is unavailable: {exc}") from None
            self.episode = build_host_episode(cfg, comps=comps, risks=risks)
            self.fn = self.episode.run
        self.compile_s = time.perf_counter() - t0
        self.task = comps.task
        _COMPILED[self.cache_key] = (self.episode, self.fn, self.task, self.sharded,
                                     self.stacked)
        while len(_COMPILED) > _COMPILED_MAX:
            _COMPILED.popitem(last=False)

    @property
    def cells_per_call(self) -> int:
        """Cells per call: ``cells_per_call`` when stacked, else 1 (known after building)."""
        return self.cpc if self.stacked or self.fn is None else 1

    def run(self, cell: Cell) -> tuple[list[dict[str, Any]], dict[str, np.ndarray],
                                        dict[str, Any]]:
        """Run one cell: (trials, curves, timing)."""
        return self.run_many([cell])[0]

    def run_many(self, cells: list[Cell]
                 ) -> list[tuple[list[dict[str, Any]], dict[str, np.ndarray], dict[str, Any]]]:
        """Run the first cells of ``cells``: all of them in one call per seed batch when
        stacked (at most ``cells_per_call``), else the first one only; returns one
        ``(trials, curves, timing)`` per cell run."""
        import jax

        from riskdr_core import metrics

        compile_s = 0.0
        if self.fn is None:
            self._build(cells)
            compile_s = self.compile_s
        if not self.stacked:
            cells = cells[:1]
        params = self._params(self.episode.planner, cells)
        S, b = len(self.seeds), self.batch
        axis = 1 if self.stacked else 0  # the seed axis of the results
        parts = []
        t0 = time.perf_counter()
        for start in range(0, S, b):
            chunk = self.seeds[start:start + b]
            res = jax.block_until_ready(self.fn(self._keys(chunk), params))
            idx = (slice(None),) * axis + (slice(0, len(chunk)),)
            parts.append(jax.tree.map(lambda x, i=idx: np.asarray(x)[i], res))
        wall = (time.perf_counter() - t0) / len(cells)
        result = (parts[0] if len(parts) == 1 else
                  jax.tree.map(lambda *xs: np.concatenate(xs, axis=axis), *parts))
        out = []
        for i, cell in enumerate(cells):
            res_i = jax.tree.map(lambda x, i=i: x[i], result) if self.stacked else result
            period = cell.config.episode.replan_period
            n = int(np.asarray(res_i.records.cost).shape[1])
            planning_ms = wall * 1e3 / n
            trials = metrics.trial_metrics(res_i, self.task, period, planning_ms)
            for seed, t in zip(self.seeds, trials, strict=True):
                t["seed"] = seed
                t["planning_ms_per_seed"] = planning_ms / S
            curves = {k: np.asarray(v, np.float64) for k, v in metrics.curves(res_i).items()}
            curves["time"] = np.arange(n) * period
            timing = {"wall_s": wall, "compile_s": compile_s if i == 0 else 0.0,
                      "num_replans": n, "num_seeds": S, "seed_batch": b,
                      "seeds_per_call": self.call_size,
                      "cells_per_call": self.cpc if self.stacked else 1,
                      "planning_ms": planning_ms, "planning_ms_per_seed": planning_ms / S,
                      "devices": [str(d) for d in (self.devices if self.sharded
                                                   else self.devices[:1])]}
            out.append((trials, curves, timing))
        return out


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
    if isinstance(config, StudyConfig):
        return config
    if isinstance(config, str) and not Path(config).suffix and not Path(config).exists():
        return load_preset(config)
    return load_study(config)


def study_record(study: StudyConfig, cells: list[Cell], groups: list[Group]
                 ) -> dict[str, Any]:
    """What ``study.json`` holds."""
    from riskdr_core import __version__

    gid = {c.id: i for i, g in enumerate(groups) for c in g.cells}
    return {"format": STUDY_FORMAT, "riskdr_version": __version__,
            "config": study.file_dict(), "seeds": study.seed_list(),
            "axes": [{"path": p, "values": v} for p, v in study.axes()],
            "groups": [{"index": i, "cells": [c.id for c in g.cells],
                        "risk_bank": [r.model_dump(mode="json") for r in g.bank]}
                       for i, g in enumerate(groups)],
            "cells": [dict(c.as_dict(), group=gid[c.id],
                           risk_index=groups[gid[c.id]].risk_index[c.id]) for c in cells]}


def run_study(config: StudyConfig | str | Path | dict[str, Any],
              out_dir: str | Path = "results/study", *, force: bool = False,
              progress: bool = False, log: Callable[[str], None] = print,
              on_cell: Callable[[Cell, dict[str, Any]], None] | None = None,
              figures: bool = True) -> StudyResults:
    """Run (or resume) a study into ``out_dir``; returns its :class:`StudyResults`.

    Args:
      config: a :class:`~riskdr_core.grid.StudyConfig`, a study file path, a dict, or a
        preset name.
      out_dir: the results directory (created; an existing file there is an error).
      force: recompute every cell, even finished ones.
      progress: show a rich progress bar (with ETA) over cells.
      log: where notes go (skipped / recomputed cells, compile times).
      on_cell: called as ``on_cell(cell, timing)`` after each *computed* cell is committed.
      figures: write figures (trials.csv, curves.npz and summary.md are always written).

    Raises:
      ConfigError: invalid study config or results directory (nothing runs).
    """
    study = _resolve(config)
    cells = expand(study)
    groups = group_cells(cells)
    seeds = study.seed_list()
    out = prepare_out_dir(out_dir)
    cells_dir = out / "cells"
    cells_dir.mkdir(exist_ok=True)
    _clean_temp_files(cells_dir)
    atomic_write_json(out / "study.json", study_record(study, cells, groups))
    env = environment()
    code = code_version(env)
    atomic_write_json(out / "environment.json", env)

    ids = {c.id for c in cells}
    stale = sorted(p.stem for p in cells_dir.glob("*.json") if p.stem not in ids)
    if stale:
        log(f"note: ignoring {len(stale)} cell file(s) in {cells_dir} that are not part of "
            f"this study (another config): {', '.join(stale[:5])}"
            + (" ..." if len(stale) > 5 else ""))
    todo: dict[str, bool] = {}
    skipped: list[str] = []
    other_code: list[str] = []
    for c in cells:
        if force:
            todo[c.id] = True
            continue
        rec, why = read_cell(out, c, seeds)
        if rec is not None:
            skipped.append(c.id)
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
    computed: list[str] = []
    try:
        with _progress(progress, len(cells), log) as (update, say):
            update(completed=len(skipped), description="study")
            for gi, g in enumerate(groups):
                pending = [c for c in g.cells if todo[c.id]]
                if not pending:
                    continue
                runner = _GroupRunner(g, seeds, study.study.seed_batch,
                                      study.study.cells_per_call)
                while pending:
                    batch = pending[:runner.cells_per_call]
                    update(description=(f"compiling group {gi + 1}/{len(groups)}"
                                        if runner.fn is None else batch[0].name))
                    done = runner.run_many(batch)  # the first len(done) cells of batch
                    pending = pending[len(done):]
                    for c, (trials, curves, timing) in zip(batch, done, strict=False):
                        if timing["compile_s"]:
                            say(f"group {gi + 1}/{len(groups)} ({len(g.cells)} cells, risk "
                                f"bank {[r.name for r in g.bank]}): compiled in "
                                f"{timing['compile_s']:.1f} s")
                        write_cell(out, c, seeds, trials, curves, timing, code)
                        computed.append(c.id)
                        update(advance=1, description=c.name)
                        say(f"cell {c.id}: {timing['wall_s']:.1f} s, "
                            f"{timing['planning_ms']:.1f} ms/replan for {len(seeds)} seeds")
                        if on_cell is not None:
                            on_cell(c, timing)
    except KeyboardInterrupt:
        log(f"interrupted: {len(skipped) + len(computed)} of {len(cells)} cells are saved in "
            f"{out}; run the same command again to resume")
        raise
    results = _collect(out, study, cells, seeds)
    results.computed, results.skipped = computed, skipped
    write_outputs(results, figures=figures)
    return results


# ------------------------------------------------------------------------------ loading
def _row_value(path: str, value: Any, label: str) -> Any:
    if plugin_field(path):
        return label
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return json.dumps(value, sort_keys=True)


def _collect(out: Path, study: StudyConfig, cells: list[Cell], seeds: list[int]
             ) -> StudyResults:
    trials: list[dict[str, Any]] = []
    curves: dict[str, dict[str, np.ndarray]] = {}
    timing: dict[str, dict[str, Any]] = {}
    missing: list[str] = []
    for c in cells:
        rec, _ = read_cell(out, c, seeds)
        if rec is None:
            missing.append(c.id)
            continue
        curves[c.id] = rec["curves"]
        timing[c.id] = rec.get("timing", {})
        for t in rec["trials"]:
            row: dict[str, Any] = {"cell": c.id}
            for path, v in c.values.items():
                row[path] = _row_value(path, v, c.labels[path])
            row["seed"] = t["seed"]
            for m in METRICS:
                key = "nonfinite_rollouts" if m == "nonfinite" else m
                row[m] = t.get(key, float("nan"))
            trials.append(row)
    return StudyResults(out, study, cells, trials, curves, timing, missing=missing)


def load_results(path: str | Path) -> StudyResults:
    """Load a study results directory (finished cells; the rest is listed in ``missing``).

    Raises:
      ConfigError: ``path`` is not a directory or holds no valid ``study.json``.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"results path {str(p)!r} is a file, not a study results directory")
    if not p.is_dir():
        raise ConfigError(f"results directory {str(p)!r} does not exist")
    sj = p / "study.json"
    if not sj.is_file():
        raise ConfigError(f"{str(p)!r} is not a study results directory (no study.json)")
    try:
        rec = json.loads(sj.read_text())
    except ValueError as exc:
        raise ConfigError(f"{str(sj)!r} is malformed: {exc}") from None
    if not isinstance(rec, dict) or rec.get("format") != STUDY_FORMAT:
        raise ConfigError(f"{str(sj)!r} is not a riskdr study record")
    study = load_study(rec["config"])
    cells = [Cell(id=c["id"], name=c["name"], hash=c["hash"], values=c["values"],
                  labels=c["labels"], config=RunConfig.model_validate(c["config"]))
             for c in rec["cells"]]
    return _collect(p, study, cells, list(rec["seeds"]))


# ------------------------------------------------------------------------------ statistics
def _mean_se(values: Any) -> tuple[float, float]:
    from riskdr_core.metrics import mean_se

    return mean_se(values)


def summarize(results: StudyResults) -> list[dict[str, Any]]:
    """Per finished cell: grid labels, ``n`` and ``(mean, se)`` of each metric.

    ``success`` is the success rate (mean of 0/1 over seeds, SE with ddof = 1);
    ``time_to_goal`` averages the trials that reached the goal only.
    """
    out = []
    for c in results.cells:
        rows = results.cell_trials(c.id)
        if not rows:
            continue
        d: dict[str, Any] = {"cell": c.id, "labels": dict(c.labels),
                             "values": {p: _row_value(p, v, c.labels[p])
                                        for p, v in c.values.items()}, "n": len(rows)}
        for m in ("time_avg_cost", "final_position_error", "final_orientation_error",
                  "time_to_goal", "planning_ms", "planning_ms_per_seed", "nonfinite"):
            d[m] = _mean_se([r[m] for r in rows])
        d["success"] = _mean_se([1.0 if r["success"] else 0.0 for r in rows])
        d["successes"] = sum(bool(r["success"]) for r in rows)
        out.append(d)
    return out


def _fmt(ms: tuple[float, float], digits: int = 4) -> str:
    m, se = ms
    if not math.isfinite(m):
        return "—"
    return f"{m:.{digits}g} ± {se:.2g}"


def summary_markdown(results: StudyResults) -> str:
    """The ``summary.md`` table: mean ± SE per cell."""
    st = results.config.study
    seeds = results.config.seed_list()
    axes = [p for p, _ in results.axes]
    lines = ["# Study summary", ""]
    if st.description:
        lines += [st.description, ""]
    lines += [f"- cells: {len(results.cells)} ({len(results.cells) - len(results.missing)} "
              f"finished), seeds per cell: S = {len(seeds)}",
              f"- grid: {', '.join(f'`{p}` ({len(v)})' for p, v in results.axes) or 'none'}",
              "- mean ± standard error over seeds; time to goal over successful trials only; "
              "ms/replan: wall time per replan with all S seeds batched (excl. compile)", ""]
    head = ["cell", *axes, "time-avg cost", "final pos. err [m]", "final ori. err [rad]",
            "success", "time to goal [s]", "ms/replan"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join("---" for _ in head) + "|")
    for d in summarize(results):
        rate = d["success"][0]
        row = [f"`{d['cell']}`", *[str(d["values"][p]) for p in axes], _fmt(d["time_avg_cost"]),
               _fmt(d["final_position_error"], 3), _fmt(d["final_orientation_error"], 3),
               f"{rate:.0%} ({d['successes']}/{d['n']})", _fmt(d["time_to_goal"], 3),
               f"{d['planning_ms'][0]:.1f}"]
        lines.append("| " + " | ".join(row) + " |")
    if results.missing:
        lines += ["", f"Not finished: {len(results.missing)} cell(s): "
                  + ", ".join(f"`{m}`" for m in results.missing)]
    return "\n".join(lines) + "\n"


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def trials_csv(results: StudyResults) -> str:
    cols = ["cell", *[p for p, _ in results.axes], "seed", *METRICS]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in results.trials:
        w.writerow([_csv_value(r.get(c, "")) for c in cols])
    return buf.getvalue()


def write_outputs(results: StudyResults, *, figures: bool = True) -> list[Path]:
    """Write trials.csv (+ .parquet with pyarrow), curves.npz, summary.md and figures."""
    out = results.out_dir
    written = [out / "trials.csv", out / "curves.npz", out / "summary.md"]
    atomic_write_text(out / "trials.csv", trials_csv(results))
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        cols = ["cell", *[p for p, _ in results.axes], "seed", *METRICS]
        table = pa.table({c: [r.get(c) for r in results.trials] for c in cols})
        tmp = out / f".trials.parquet.{os.getpid()}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, out / "trials.parquet")
        written.append(out / "trials.parquet")
    arrays: dict[str, np.ndarray] = {"cell_ids": np.array(list(results.curves), dtype=str)}
    for cid, cv in results.curves.items():
        for k, v in cv.items():
            arrays[f"{cid}/{k}"] = v
    _atomic_write_npz(out / "curves.npz", arrays)
    atomic_write_text(out / "summary.md", summary_markdown(results))
    if figures:
        written += make_figures(results)
    return written


# ------------------------------------------------------------------------------ figures
_RISK_NAMES = {"mean": "mean (average)", "max": "max (pessimistic)",
               "min": "min (optimistic)"}


def _display(path: str, label: str) -> str:
    if path in ("risk.name", "risk"):
        return _RISK_NAMES.get(label, label)
    return label


def _series_label(cell: Cell, paths: list[str]) -> str:
    return ", ".join(_display(p, cell.labels[p]) for p in paths) or "all"


def _tick(cell: Cell, path: str) -> str:
    v = cell.values[path]
    if isinstance(v, int | float) and not isinstance(v, bool):
        return f"{v:g}"
    return _display(path, cell.labels[path])


def _x_axis(results: StudyResults) -> str | None:
    paths = [p for p, _ in results.axes]
    if DOMAINS_AXIS in paths:
        return DOMAINS_AXIS
    return paths[0] if paths else None


def _axis_title(path: str) -> str:
    return {"episode.domains": "randomized domains R", "risk.name": "risk operator",
            "planner.samples": "samples K"}.get(path, path)


def _numeric_axes(results: StudyResults) -> list[str]:
    out = []
    for path, values in results.axes:
        if path == DOMAINS_AXIS or len(values) < 2 or plugin_field(path):
            continue
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            out.append(path)
    return out


def default_figure_domains(values: list[int]) -> list[int]:
    """Up to three R values for fig2b: the smallest, a middle one and the largest."""
    v = sorted(set(values))
    if len(v) <= 3:
        return v
    return [v[0], v[len(v) // 2], v[-1]]


def make_figures(results: StudyResults) -> list[Path]:
    """fig2a_cost, fig2b_position_error and cost_vs_<param> (PNG + PDF), from results."""
    from riskdr_core import plots

    out = results.out_dir
    stats = {d["cell"]: d for d in summarize(results)}
    done = [c for c in results.cells if c.id in stats]
    if not done:
        return []
    written: list[Path] = []
    xpath = _x_axis(results)
    others = [p for p, _ in results.axes if p != xpath]

    # fig2a: time-averaged cost ± SE, grouped by R (or the first axis), one bar per series
    groups = list(dict.fromkeys(_tick(c, xpath) for c in results.cells)) if xpath else ["all"]
    series = list(dict.fromkeys(_series_label(c, others) for c in results.cells))
    mean = np.full((len(groups), len(series)), np.nan)
    se = np.full_like(mean, np.nan)
    for c in done:
        gi = groups.index(_tick(c, xpath)) if xpath else 0
        si = series.index(_series_label(c, others))
        mean[gi, si], se[gi, si] = stats[c.id]["time_avg_cost"]
    n_seeds = len(results.config.seed_list())
    written += plots.grouped_bar_plot(
        groups, series, mean, se, out / "fig2a_cost",
        xlabel=_axis_title(xpath) if xpath else "", ylabel="time-averaged total cost",
        title=f"time-averaged cost (± SE, S = {n_seeds})",
        legend_title=", ".join(_axis_title(p) for p in others) or None)

    # fig2b: block position error over time ± SE, one panel per selected R
    if xpath == DOMAINS_AXIS:
        rs = results.config.study.figure_domains or default_figure_domains(
            [c.config.episode.domains for c in results.cells])
        panel_cells = [(f"R = {r}", [c for c in done if c.config.episode.domains == r])
                       for r in rs]
        line_paths = others
    else:
        panel_cells = [("", done)]
        line_paths = [p for p, _ in results.axes]
    panels = []
    for title, members in panel_cells:
        lines = []
        for c in members:
            cv = results.curves[c.id]
            pe = np.asarray(cv["position_error"], float)
            m, s = _curve_mean_se(pe)
            lines.append((_series_label(c, line_paths), np.asarray(cv["time"]), m, s))
        panels.append((title, lines))
    written += plots.band_plot(panels, out / "fig2b_position_error", xlabel="time [s]",
                               ylabel="block position error [m]")

    # cost vs each swept numeric parameter, one line per value of the other axes
    names = [p.rsplit(".", 1)[-1] for p in _numeric_axes(results)]
    for path in _numeric_axes(results):
        name = path.rsplit(".", 1)[-1]
        stem = f"cost_vs_{name}" if names.count(name) == 1 else f"cost_vs_{path}".replace(
            ".", "_")
        rest = [p for p, _ in results.axes if p != path]
        xs = [v for p, vals in results.axes if p == path for v in vals]
        by_line: dict[str, list[float]] = {}
        by_line_se: dict[str, list[float]] = {}
        for c in results.cells:
            lab = _series_label(c, rest)
            by_line.setdefault(lab, [np.nan] * len(xs))
            by_line_se.setdefault(lab, [np.nan] * len(xs))
            if c.id in stats:
                i = xs.index(c.values[path])
                by_line[lab][i], by_line_se[lab][i] = stats[c.id]["time_avg_cost"]
        lines = [(lab, np.asarray(xs, float), np.asarray(by_line[lab]),
                  np.asarray(by_line_se[lab])) for lab in by_line]
        written += plots.sweep_plot(lines, out / stem, xlabel=path,
                                    ylabel="time-averaged total cost",
                                    title=f"cost vs {name} (± SE)")
    return written


def _curve_mean_se(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-step mean and SE over seeds of an ``(S, N)`` array (non-finite ignored)."""
    import warnings

    v = np.where(np.isfinite(values), values, np.nan)
    n = np.sum(np.isfinite(v), axis=0)
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        m = np.nanmean(v, axis=0)
        sd = np.nanstd(v, axis=0, ddof=1)
    se = np.where(n > 1, sd / np.sqrt(np.maximum(n, 1)), 0.0)
    return m, se
