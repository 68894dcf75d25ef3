"""Who owns a results directory: one study (its identity in ``study.json``) and, while it
runs, one process (an exclusive lock).

* :func:`check_owner` refuses to run a study into a directory that holds another study
  (another base config, grid or seeds; how the cells are batched does not count), unless
  ``force``: its ``study.json``, tables and figures would be replaced. A study that
  *grows* the recorded one (the same seeds and every recorded cell among its own, e.g.
  more values on a grid axis) is let in: its tables hold every recorded cell, so nothing
  is replaced, and the finished cells are kept.
* :func:`exclusive_lock` takes ``fcntl.flock`` on ``RESULTS/.riskdr-study.lock`` for the
  whole run and writes the holder's PID into it; a second process gets a one-line error
  naming that PID. The OS releases the lock when the holder exits, however it exits.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError, OutputError, RiskdrError
from riskdr_core.experiment.config import ExecutionConfig
from riskdr_core.experiment.grid import StudyConfig, load_study
from riskdr_core.experiment.results import json_safe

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


def _read_record(path: Path) -> dict[str, Any] | None:
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _recorded_identity(rec: dict[str, Any]) -> str | None:
    try:
        return study_identity(load_study(rec["config"]))
    except (KeyError, TypeError, ValueError, RiskdrError):
        return None


def grown_from(rec: dict[str, Any], cell_ids: list[str], seeds: list[int]) -> list[str] | None:
    """The cell ids a ``study.json`` record ``rec`` holds, when a study of ``cell_ids`` and
    ``seeds`` grows it (the same seeds, every recorded cell among ``cell_ids``); else None."""
    try:
        old = [str(c["id"]) for c in rec["cells"]]
        old_seeds = [int(s) for s in rec["seeds"]]
    except (KeyError, TypeError, ValueError):
        return None
    if old_seeds != list(seeds) or not set(old) <= set(cell_ids):
        return None
    return old


def check_owner(out: Path, study: StudyConfig, *, force: bool = False,
                cell_ids: list[str] | None = None,
                log: Callable[[str], None] | None = None) -> bool:
    """Whether ``out`` already belongs to another study that ``force`` lets this one
    replace (False: new or same study, or one that grows it).

    Args:
      cell_ids: this study's cell ids; with them, a study that grows the recorded one
        (:func:`grown_from`) is let in, with a note to ``log``.

    Raises:
      ConfigError: ``out/study.json`` records another study (or is unreadable) and
        ``force`` is False.
    """
    sj = out / "study.json"
    if not sj.exists():
        return False
    rec = _read_record(sj) or {}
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
    raise ConfigError(f"results directory {str(out)!r} holds another study (its study.json "
                      "has another config, grid or seeds, and this one does not hold all its cells "
                      "with the same seeds); use --force to replace it, or give a new --out "
                      "directory")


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
      OutputError: the lock file cannot be created.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    path = out / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputError(f"cannot create the lock file {str(path)!r}: "
                          f"{exc.strerror or type(exc).__name__}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"results directory {str(out)!r} is in use by another riskdr "
                              f"study (PID {_holder(path)}); wait for it to finish or give a "
                              "new --out directory") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
