"""Who owns a results directory: one study (its identity in ``study.json``) and, while it
runs, one process (an exclusive lock).

* :func:`check_owner` refuses to run a study into a directory that holds another study
  (another base config, grid or seeds; how the cells are batched does not count), unless
  ``force``: its ``study.json``, tables and figures would be replaced. A study that
  *grows* the recorded one (the same seeds and every recorded cell among its own, e.g.
  more values on a grid axis) is let in: its tables hold every recorded cell, so nothing
  is replaced, and the finished cells are kept.
  A damaged ``study.json`` (cut short, not JSON, a key missing) is named in a note and
  rebuilt from this study's config, its intact cell files resumed, as long as every
  intact cell file there is one of this study's (its id, config hash and seeds); else
  it is refused like another study.
* :func:`exclusive_lock` takes ``fcntl.flock`` on ``RESULTS/.riskdr-study.lock`` for the
  whole run and writes the holder's PID into it; a second process gets a one-line error
  naming that PID. The OS releases the lock when the holder exits, however it exits; a
  holder that ends normally also removes the file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError, OutputError, RiskdrError
from riskdr_core.experiment.config import ExecutionConfig
from riskdr_core.experiment.grid import Cell, StudyConfig, load_study
from riskdr_core.experiment.results import json_safe
from riskdr_core.study.record import read_record
from riskdr_core.study.store import CELL_FORMAT
from riskdr_core.user_paths import os_reason

LOCK_FILE = ".riskdr-study.lock"
OUTPUT_ONLY = ("description", "figure_domains", "reference")
"""``[study]`` keys that change only how results are shown, not the study's identity."""
EXECUTION_ONLY = tuple(ExecutionConfig.model_fields)
"""``[study]`` keys that change only how the cells are batched and where they run (results
equal to float round-off), not the study's identity: a study cut short by a time limit or
out of memory resumes with smaller calls. They are
:class:`~riskdr_core.experiment.config.ExecutionConfig`'s fields."""


def study_identity(study: StudyConfig) -> str:
    """sha256 of the study config without its output-only and execution-only keys
    (:data:`OUTPUT_ONLY`, :data:`EXECUTION_ONLY`)."""
    d: dict[str, Any] = study.file_dict()
    d["study"] = {k: v for k, v in d.get("study", {}).items()
                  if k not in OUTPUT_ONLY + EXECUTION_ONLY}
    text = json.dumps(json_safe(d), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _cell_files(out: Path) -> Iterator[tuple[str, str, Any]]:
    """``(id, config hash, seeds)`` of each readable cell record in ``out/cells``."""
    for path in sorted((out / "cells").glob("*.json")):
        try:
            rec = json.loads(path.read_bytes().decode("utf-8"))
        except (OSError, ValueError):
            continue  # a damaged cell file is recomputed, whoever made it
        if isinstance(rec, dict) and rec.get("format") == CELL_FORMAT:
            yield str(rec.get("id")), str(rec.get("config_hash")), rec.get("seeds")


def _damaged_record(out: Path, why: str, study: StudyConfig, cells: Sequence[Cell] | None,
                    force: bool, log: Callable[[str], None] | None) -> bool:
    """:func:`check_owner` for a damaged ``study.json``: resume (False) if every intact
    cell file in ``out`` is one of ``cells`` with this study's seeds, else another
    study's (True with ``force``)."""
    sj, seeds = out / "study.json", study.seed_list()
    ours = {c.id: c.hash for c in cells or ()}
    foreign = [cid for cid, h, s in _cell_files(out) if ours.get(cid) != h or s != seeds]
    if not foreign:
        if log is not None:
            log(f"note: {str(sj)!r} is damaged ({why}); rebuilding it from this study's "
                "config and resuming from the intact cell files")
        return False
    if force:
        return True
    raise ConfigError(f"{str(sj)!r} is damaged ({why}) and {str(out)!r} holds "
                      f"{len(foreign)} cell file(s) of another config or seeds "
                      f"({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}); use "
                      "--force to replace them, or give a new --out directory")


def _recorded_identity(rec: dict[str, Any]) -> str | None:
    try:
        return study_identity(load_study(rec["config"]))
    except (KeyError, TypeError, ValueError, RiskdrError):
        return None


def _cells_and_seeds(rec: dict[str, Any]) -> tuple[list[str], list[int]] | None:
    """A ``study.json`` record's cell ids and seeds (None where it lacks them)."""
    try:
        return [str(c["id"]) for c in rec["cells"]], [int(s) for s in rec["seeds"]]
    except (KeyError, TypeError, ValueError):
        return None


def grown_from(rec: dict[str, Any], cell_ids: list[str], seeds: list[int]) -> list[str] | None:
    """The cell ids a ``study.json`` record ``rec`` holds, when a study of ``cell_ids`` and
    ``seeds`` grows it (the same seeds, every recorded cell among ``cell_ids``); else None."""
    recorded = _cells_and_seeds(rec)
    if recorded is None:
        return None
    old, old_seeds = recorded
    if old_seeds != list(seeds) or not set(old) <= set(cell_ids):
        return None
    return old


def check_owner(out: Path, study: StudyConfig, *, force: bool = False,
                cell_ids: list[str] | None = None,
                log: Callable[[str], None] | None = None,
                cells: Sequence[Cell] | None = None) -> bool:
    """Whether ``out`` already belongs to another study that ``force`` lets this one
    replace (False: new or same study, or one that grows it).

    Args:
      cell_ids: this study's cell ids (default: those of ``cells``); with them, a study
        that grows the recorded one (:func:`grown_from`) is let in, with a note to ``log``.
      cells: this study's cells: with them, a damaged ``study.json`` is rebuilt when every
        intact cell file in ``out`` is one of them (with a note to ``log``).

    Raises:
      ConfigError: ``out/study.json`` records another study, or is damaged while ``out``
        holds cell files of another config or seeds, and ``force`` is False.
    """
    sj = out / "study.json"
    if not sj.exists():
        return False
    rec, why = read_record(sj)
    if rec is None:
        return _damaged_record(out, str(why), study, cells, force, log)
    if cell_ids is None and cells is not None:
        cell_ids = [c.id for c in cells]
    if _recorded_identity(rec) == study_identity(study):
        return False
    if cell_ids is not None and (old := grown_from(rec, cell_ids, study.seed_list())) is not None:
        if log is not None:
            new = len(cell_ids) - len(old)
            log(f"note: {out} holds a study with {len(old)} of these {len(cell_ids)} cells and "
                f"the same seeds; growing it ({new} new cell{'s' if new != 1 else ''})")
        return False
    if force:
        return True
    raise ConfigError(f"results directory {str(out)!r} holds another study "
                      f"({_difference(rec, cell_ids, study.seed_list())}); a study that keeps "
                      "all its cells and seeds grows it; use --force to replace it (its cells "
                      "are recomputed), or give a new --out directory")


def _difference(rec: dict[str, Any], cell_ids: list[str] | None, seeds: list[int]) -> str:
    """What keeps this study from growing the recorded one ``rec``, in a few words."""
    def listed(xs: Sequence[Any]) -> str:
        xs = list(xs)
        return ", ".join(map(str, xs[:3])) + (f", ... ({len(xs)} in all)" if len(xs) > 3 else "")

    recorded = _cells_and_seeds(rec)
    if recorded is None:
        return "its study.json has another config, grid or seeds"
    old, old_seeds = recorded
    if old_seeds != list(seeds):
        if len(old_seeds) != len(seeds):
            return (f"its seeds are {len(old_seeds)} ({listed(old_seeds)}), this study's "
                    f"{len(seeds)} ({listed(seeds)})")
        i = next(i for i, (a, b) in enumerate(zip(old_seeds, seeds, strict=True)) if a != b)
        return (f"its seeds differ from this study's from position {i + 1} on: "
                f"{old_seeds[i]} against {seeds[i]}")
    lost = [c for c in old if cell_ids is not None and c not in cell_ids]
    if lost:
        return (f"this study lacks {len(lost)} of its {len(old)} cells: {listed(lost)}; "
                "another config or grid")
    return "its study.json has another config, grid or seeds"


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        return "unknown"
    return pid if pid.isdigit() else "unknown"


@contextlib.contextmanager
def exclusive_lock(out: Path) -> Iterator[None]:
    """Hold the results directory's lock for the duration of the block.

    Raises:
      ConfigError: another process holds it (the message names its PID).
      OutputError: the lock file cannot be created, locked or written (a full disk):
        one line, before anything in the directory has changed.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    path = out / LOCK_FILE
    fd = _take_lock(path, out, fcntl)
    try:
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as exc:  # a full disk (ENOSPC), a quota: nothing was written yet
            raise OutputError(f"cannot write the lock file {str(path)!r}: "
                              f"{os_reason(exc)}") from None
        yield
    finally:
        # removed while still held: a process that opens it meanwhile finds the file gone
        # after taking the lock (_take_lock) and takes a new one
        if _same_file(fd, path):
            with contextlib.suppress(OSError):
                path.unlink()
        os.close(fd)  # releases the lock


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the file open as ``fd``."""
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _take_lock(path: Path, out: Path, fcntl: Any) -> int:
    """Open ``path`` and take its lock without waiting; returns the open descriptor.

    A holder removes the file on release, so a lock taken on a file that ``path`` no
    longer names is let go and taken again on the file there now.
    """
    for _ in range(100):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"cannot create the lock file {str(path)!r}: "
                              f"{os_reason(exc)}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(f"results directory {str(out)!r} is in use by another riskdr "
                              f"study (PID {_holder(path)}); wait for it to finish or give a "
                              "new --out directory") from None
        except OSError as exc:  # a filesystem without locks
            os.close(fd)
            raise OutputError(f"cannot lock {str(path)!r}: {os_reason(exc)}") from None
        if _same_file(fd, path):
            return fd
        os.close(fd)
    raise OutputError(f"cannot lock {str(path)!r}: other processes keep replacing it")
