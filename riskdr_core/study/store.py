"""The study result store: cell files on disk, atomic commits, resume checks, loading.

Layout of a results directory (see :mod:`riskdr_core.study`)::

    cells/<id>.npz      per-step curves of a cell (cost, each declared error)
    cells/<id>.json     the cell's record; written last (write-then-rename): a cell counts
                        as finished only when this file exists and matches its .npz

:func:`write_cell` commits one cell, :func:`read_cell` returns a finished cell's record or
why it is not trusted, :func:`collect` reads a study's finished cells back as
:class:`~riskdr_core.study.tables.StudyResults`.

**Errors.** A cell record lists the errors its task declared (``"errors"``: name, unit,
goal, description; :class:`~riskdr_core.ErrorSpec`); its trials hold ``final_<name>_error``
and its curves file ``<name>_error`` for each. A record of riskdr 0.2 has no such list: its
errors are the ``<name>_error`` curves of its curves file, in their order (0.2 stored
the two errors it knew), with the unit, goal and description of the installed task's error
of that name where there is one (:func:`cell_errors`). A study resumes a finished cell only if its
errors are the ones its task declares now (:func:`read_cell`'s ``errors``).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, StrictBool, StrictInt, ValidationError

from riskdr_core.episode.metrics import REALTIME_METRICS
from riskdr_core.experiment.grid import Cell, StudyConfig
from riskdr_core.experiment.results import atomic_write_bytes, atomic_write_json, json_safe
from riskdr_core.protocols import ErrorSpec
from riskdr_core.study.tables import (
    BASE_CURVES,
    OPTIONAL_METRICS,
    StudyResults,
    error_metric,
    merge_errors,
    metric_columns,
    row_value,
)

CELL_FORMAT = "riskdr-study-cell/1"
STUDY_FORMAT = "riskdr-study/1"
_TRIAL_KEYS = {"nonfinite": "nonfinite_rollouts"}  # trials.csv column -> cell record key
_NAN = float("nan")  # one object, as json's NaN: rows with a missing value compare equal
_FLAGS = ("success", "diverged", "failed")  # booleans; a record without one is False


# ------------------------------------------------------------------------------ cell files
class _Trial(BaseModel):
    """One trial of a cell record (more keys are allowed: ``final_<name>_error`` of each
    error, checked by :func:`read_cell`)."""

    model_config = ConfigDict(extra="allow")
    seed: StrictInt
    time_avg_cost: float | None
    time_to_goal: float | None
    success: StrictBool
    diverged: StrictBool = False
    failed: StrictBool = False


class _Error(BaseModel):
    """One declared error of a cell record (:class:`~riskdr_core.ErrorSpec`)."""

    model_config = ConfigDict(extra="allow")
    name: str
    unit: str = ""
    goal: float | None = None
    description: str = ""


class CellRecord(BaseModel):
    """The schema of ``cells/<id>.json`` (more keys are allowed).

    ``record_sha256`` is the sha256 of the record's other keys (canonical JSON), so an edited
    or damaged record is recomputed (a record without it is not finished: riskdr 0.2 and
    later write it on every record); ``curves_sha256`` that of the .npz.
    """

    model_config = ConfigDict(extra="allow")
    format: str
    id: str
    config_hash: str
    seeds: list[StrictInt]
    values: dict[str, Any]
    labels: dict[str, str]
    config: dict[str, Any]
    trials: list[_Trial]
    timing: dict[str, Any]
    curves_file: str
    curves_sha256: str
    record_sha256: str
    errors: list[_Error] | None = None  # None: a record of riskdr 0.2


def record_digest(rec: dict[str, Any]) -> str:
    """sha256 of a cell record without its ``record_sha256`` (canonical, strict JSON)."""
    payload = {k: v for k, v in rec.items() if k != "record_sha256"}
    text = json.dumps(json_safe(payload), sort_keys=True, allow_nan=False,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _schema_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(x) for x in err["loc"]) or "record"
    return f"it does not follow the cell file schema ({where}: {err['msg']})"


def cell_json(out: Path, cell_id: str) -> Path:
    return out / "cells" / f"{cell_id}.json"


def cell_npz(out: Path, cell_id: str) -> Path:
    return out / "cells" / f"{cell_id}.npz"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write_npz(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Write-then-rename an .npz; returns its sha256.

    Raises:
      OutputError: the OS refused the write.
    """
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def code_version(env: dict[str, Any]) -> dict[str, Any]:
    """The parts of :func:`~riskdr_core.experiment.results.environment` that can change results."""
    return {"git_revision": env.get("git_revision"), "versions": env.get("versions", {})}


def write_cell(out: Path, cell: Cell, seeds: list[int], trials: list[dict[str, Any]],
               curves: dict[str, np.ndarray], timing: dict[str, Any],
               code: dict[str, Any] | None = None,
               errors: Sequence[ErrorSpec] | None = None) -> None:
    """Commit one finished cell: its .npz first, then its .json (the commit marker).

    ``code`` (:func:`code_version`) records which code computed the cell; ``errors`` the
    errors its task declares (their ``final_<name>_error`` in ``trials``, ``<name>_error``
    in ``curves``; None writes a record without the list, as riskdr 0.2 did). Non-finite
    numbers are stored as ``null`` (strict JSON) and read back as NaN.
    """
    npz = cell_npz(out, cell.id)
    digest = atomic_write_npz(npz, curves)
    rec = json_safe({
        "format": CELL_FORMAT, "id": cell.id, "config_hash": cell.hash, "seeds": seeds,
        "values": cell.values, "labels": cell.labels,
        "config": cell.config.model_dump(mode="json"), "trials": trials, "timing": timing,
        "curves_file": npz.name, "curves_sha256": digest, "code": code or {},
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    if errors is not None:
        rec["errors"] = json_safe([s.as_dict() for s in errors])
    rec["record_sha256"] = record_digest(rec)
    atomic_write_json(cell_json(out, cell.id), rec)


def stored_errors(rec: dict[str, Any]) -> tuple[ErrorSpec, ...] | None:
    """The errors a cell record lists, or None for a record of riskdr 0.2 (no list)."""
    if rec.get("errors") is None:
        return None
    return tuple(ErrorSpec(**{k: d.get(k) for k in ("name", "unit", "goal", "description")
                              if d.get(k) is not None}) for d in rec["errors"])


def cell_errors(rec: dict[str, Any], task: Any = None) -> tuple[ErrorSpec, ...]:
    """The errors of a cell record with its curves (``rec["curves"]``): the ones it lists,
    else (riskdr 0.2) its ``<name>_error`` curves in file order, described by the errors of
    ``task`` (the cell's task, if it could be loaded) that have those names."""
    listed = stored_errors(rec)
    if listed is not None:
        return listed
    declared = {s.name: s for s in (task.error_specs if task is not None else ())}
    names = [k[:-len("_error")] for k in rec.get("curves", {}) if k.endswith("_error")]
    return tuple(declared.get(n) or ErrorSpec(n) for n in names if n.isidentifier())


def read_cell(out: Path, cell: Cell, seeds: list[int], *, cell_id: str | None = None,
              errors: Sequence[str] | None = None
              ) -> tuple[dict[str, Any] | None, str | None]:
    """A finished cell's record (with its curves under ``"curves"``), or ``(None, why)``.

    ``why`` is None when there is no cell file at all, else the reason it is not trusted.
    ``cell_id`` reads the file of another id that ``cell``'s config may have had in another
    study (another grid names it differently); default ``cell.id``. ``errors``: the names
    of the errors the cell's task declares now; a cell made with others is not trusted
    (None: any).
    """
    cell_id = cell.id if cell_id is None else cell_id
    path = cell_json(out, cell_id)
    if not path.is_file():
        return None, None
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return None, f"unreadable cell file ({type(exc).__name__})"
    if not isinstance(rec, dict) or rec.get("format") != CELL_FORMAT:
        return None, "unknown cell file format"
    if not isinstance(rec.get("record_sha256"), str):  # edited, or its digest deleted
        return None, "it has no record_sha256 (its record cannot be checked)"
    try:
        CellRecord.model_validate(rec)
        stored_errors(rec)
    except ValidationError as exc:
        return None, _schema_error(exc)
    except (TypeError, ValueError) as exc:
        return None, f"it does not follow the cell file schema (errors: {exc})"
    if rec["config_hash"] != cell.hash or rec["id"] != cell_id:
        return None, "it was made with another config (hash mismatch)"
    if rec["seeds"] != seeds:
        return None, f"it was made with seeds {rec['seeds']} (now {seeds})"
    if rec["record_sha256"] != record_digest(rec):
        return None, "its record does not match its sha256 (edited or damaged)"
    if [t["seed"] for t in rec["trials"]] != seeds:
        return None, "it lacks trials for every seed"
    npz = cell_npz(out, cell_id)
    if not npz.is_file() or _sha256(npz) != rec.get("curves_sha256"):
        return None, "its curves file is missing or does not match"
    try:
        with np.load(npz) as z:
            curves = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError) as exc:
        return None, f"unreadable curves file ({type(exc).__name__})"
    rec["curves"] = curves
    names = [s.name for s in cell_errors(rec)]
    keys = [*BASE_CURVES, *(f"{n}_error" for n in names)]
    if (not names or "time" not in curves
            or any(k not in curves or curves[k].ndim != 2 or curves[k].shape[0] != len(seeds)
                   for k in keys)):
        return None, "its curves file lacks curves for every seed"
    for m in (error_metric(n) for n in names):
        if not all(m in t and _number_or_null(t[m]) for t in rec["trials"]):
            return None, f"it does not follow the cell file schema (trials: {m} missing)"
    if errors is not None and sorted(names) != sorted(errors):
        return None, (f"its errors ({', '.join(names)}) are not the ones its task declares "
                      f"now ({', '.join(errors)})")
    return rec, None


def _number_or_null(v: Any) -> bool:
    return v is None or (isinstance(v, int | float) and not isinstance(v, bool))


def find_reusable(dirs: list[Path], cell: Cell, seeds: list[int], *,
                  errors: Sequence[str] | None = None
                  ) -> tuple[Path, dict[str, Any]] | None:
    """A finished cell of the same resolved config and seeds in another results directory.

    Each directory's ``cells/*.json`` are matched on the config hash and then on the whole
    recorded config (so a hash prefix collision cannot match), and the match must pass every
    check of :func:`read_cell` (its seeds, sha256s, curves and ``errors``). Returns ``(its
    .json path, its record with curves)`` from the first directory that has one, else None.
    """
    want = json_safe(cell.config.model_dump(mode="json"))
    for d in dirs:
        for path in sorted((d / "cells").glob(f"*-{cell.hash}.json")):
            rec, _ = read_cell(d, cell, seeds, cell_id=path.stem, errors=errors)
            if rec is not None and rec["config"] == want:
                return path, rec
    return None


def clean_temp_files(cells_dir: Path) -> None:
    """Remove the temp files a killed run left behind."""
    for p in cells_dir.glob(".*.tmp"):
        with contextlib.suppress(OSError):
            p.unlink()


# ------------------------------------------------------------------------------ loading
def cell_task(cell: Cell, tasks: dict[str, Any]) -> Any:
    """The task of a cell's config, built once per config (``tasks`` caches them), or None
    when it cannot be built (its plugin is not installed here, or its config is no longer
    valid)."""
    ref = cell.config.task
    key = json.dumps([ref.name, ref.config], sort_keys=True, default=str)
    if key not in tasks:
        try:
            from riskdr_core import registry

            tasks[key] = registry.load("tasks", ref.name, **ref.config)
        except Exception:  # not installed here, or its config is no longer valid
            tasks[key] = None
    return tasks[key]


def declared_errors(cell: Cell, tasks: dict[str, Any]) -> tuple[str, ...] | None:
    """The error names the cell's task declares now (None: it cannot be built here)."""
    task = cell_task(cell, tasks)
    return None if task is None else tuple(task.error_names)


def _with_failure_test(cell: Cell, rec: dict[str, Any], tasks: dict[str, Any],
                       errors: Sequence[ErrorSpec] | None = None) -> list[dict[str, Any]]:
    """The record's trials; a cell computed before riskdr had failure tests (its trials have
    no ``failed``) gets them from its stored per-replan errors and the task's failure test,
    as :func:`riskdr_core.episode.metrics.trial_metrics` computes them now: a failed trial
    is no success and has no time to goal. A task that cannot be built here (or that lacks
    one of the stored errors) leaves the trials as stored."""
    trials = rec["trials"]
    if not trials or all("failed" in t for t in trials):
        return trials
    task, curves = cell_task(cell, tasks), rec["curves"]
    names = [s.name for s in (cell_errors(rec) if errors is None else errors)]
    if task is None or task.failed is None or sorted(names) != sorted(task.error_names):
        return trials
    from riskdr_core.episode.metrics import failed_trials

    final = {n: [_NAN if t.get(error_metric(n)) is None else t[error_metric(n)]
                 for t in trials] for n in names}
    failed = failed_trials(task, {n: curves[f"{n}_error"] for n in names}, final)
    return [{**t, "failed": bool(f), "success": bool(t.get("success")) and not f,
             "time_to_goal": _NAN if f else t.get("time_to_goal")}
            for t, f in zip(trials, failed, strict=True)]


def collect(out: Path, study: StudyConfig, cells: list[Cell], seeds: list[int]
            ) -> StudyResults:
    """The finished cells of ``cells`` in ``out`` as :class:`StudyResults`."""
    curves: dict[str, dict[str, np.ndarray]] = {}
    timing: dict[str, dict[str, Any]] = {}
    missing: list[str] = []
    tasks: dict[str, Any] = {}
    found: list[tuple[Cell, dict[str, Any], tuple[ErrorSpec, ...]]] = []
    for c in cells:
        rec, _ = read_cell(out, c, seeds)
        if rec is None:
            missing.append(c.id)
            continue
        legacy = stored_errors(rec) is None  # riskdr 0.2: described by the task, if here
        errs = cell_errors(rec, cell_task(c, tasks) if legacy else None)
        curves[c.id] = rec["curves"]
        timing[c.id] = rec.get("timing", {})
        found.append((c, rec, errs))
    errors = merge_errors(e for _, _, e in found)
    columns = metric_columns(s.name for s in errors)
    realtime = any(REALTIME_METRICS[0] in t for _, rec, _ in found for t in rec["trials"])
    trials: list[dict[str, Any]] = []
    for c, rec, errs in found:
        for t in _with_failure_test(c, rec, tasks, errs):
            row: dict[str, Any] = {"cell": c.id}
            for path, v in c.values.items():
                row[path] = row_value(path, v, c.labels[path])
            row["seed"] = t["seed"]
            for m in columns:
                v = t.get(_TRIAL_KEYS.get(m, m))
                if m in _FLAGS:
                    row[m] = bool(v)
                else:
                    row[m] = _NAN if v is None else v
            row.update({m: t[m] for m in OPTIONAL_METRICS if m in t})  # 0.3 and later
            if realtime:  # realtime cells' timing; NaN in the lock-step cells beside them
                row.update({m: t.get(m, _NAN) for m in REALTIME_METRICS})
            trials.append(row)
    return StudyResults(out, study, cells, trials, curves, timing, missing=missing,
                        errors=errors)
