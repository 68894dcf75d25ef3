"""``study.json`` read back: the record of the study a results directory holds, and
:func:`load_results`, a whole results directory read back.

:func:`read_record` returns the record, or why it is damaged (unreadable, not UTF-8, not
JSON, cut short, not a riskdr study record, a key missing or of the wrong type), without
raising; :func:`recorded_study` gives the study config, cells and seeds of an intact one.
A damaged ``study.json`` is not another study's: a rerun of the study rebuilds it from
its config and resumes from the intact cell files (:func:`riskdr_core.study.owner.check_owner`);
``riskdr plot`` and ``riskdr report`` refuse it in one line naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.config import RunConfig
from riskdr_core.experiment.grid import Cell, StudyConfig, load_study
from riskdr_core.study.store import STUDY_FORMAT, collect
from riskdr_core.study.tables import StudyResults
from riskdr_core.user_paths import path_kind, shown
from riskdr_core.validation import format_errors

CELL_KEYS = ("id", "name", "hash", "values", "labels", "config")
"""The keys of each entry of ``study.json``'s ``cells`` (more are allowed)."""


def read_record(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """``(record, None)`` for an intact ``study.json``, else ``(None, why)``: the reason in
    a few words (``"it is not valid JSON (Unterminated string ... char 2049)"``)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        return None, f"it cannot be read ({exc.strerror or type(exc).__name__})"
    try:
        rec = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        return None, "it is not UTF-8 text"
    except ValueError as exc:
        return None, f"it is not valid JSON ({exc})"
    if not isinstance(rec, dict) or rec.get("format") != STUDY_FORMAT:
        return None, f"it is not a riskdr study record (no \"format\": \"{STUDY_FORMAT}\")"
    why = _shape_problem(rec)
    return (None, why) if why else (rec, None)


def _shape_problem(rec: dict[str, Any]) -> str | None:
    if not isinstance(rec.get("config"), dict):
        return "its \"config\" is missing" if "config" not in rec else \
            "its \"config\" is not a table"
    seeds = rec.get("seeds")
    if not isinstance(seeds, list) or not all(isinstance(s, int) and not isinstance(s, bool)
                                              for s in seeds):
        return "its \"seeds\" is missing or not a list of integers"
    cells = rec.get("cells")
    if not isinstance(cells, list):
        return "its \"cells\" is missing or not a list"
    for i, c in enumerate(cells):
        missing = [k for k in CELL_KEYS if not isinstance(c, dict) or k not in c]
        if missing:
            return f"its cells[{i}] has no {missing[0]!r}"
    return None


def recorded_study(rec: dict[str, Any], path: Path
                   ) -> tuple[StudyConfig, list[Cell], list[int]]:
    """The study config, cells and seeds of an intact record (:func:`read_record`).

    Raises:
      ConfigError: a recorded config that does not validate (here and now: a plugin it
        names is not installed, say), naming ``path`` and the cell.
    """
    study = load_study(rec["config"])
    cells = []
    for c in rec["cells"]:
        try:
            config = RunConfig.model_validate(c["config"])
        except ValidationError as exc:
            raise ConfigError(format_errors(exc, f"{str(path)!r}: cell {c['id']!r}",
                                            RunConfig)) from None
        cells.append(Cell(id=str(c["id"]), name=str(c["name"]), hash=str(c["hash"]),
                          values=c["values"], labels=c["labels"], config=config))
    return study, cells, list(rec["seeds"])


def load_results(path: str | Path) -> StudyResults:
    """Load a study results directory (finished cells; the rest is listed in ``missing``).

    Raises:
      ConfigError: ``path`` is not a directory, or its ``study.json`` is missing or damaged
        (:func:`read_record`; the message names it).
    """
    p = Path(path)
    kind = path_kind(p, "results directory")
    if kind == "missing":
        raise ConfigError(f"results directory {shown(p)} does not exist")
    if kind != "dir":
        raise ConfigError(f"results path {shown(p)} is a file, not a study results directory")
    sj = p / "study.json"
    if not sj.is_file():
        raise ConfigError(f"{shown(p)} is not a study results directory (no study.json)")
    rec, why = read_record(sj)
    if rec is None:
        raise ConfigError(f"{str(sj)!r} is damaged: {why}; run the study again (the same "
                          "command) to rebuild it, keeping the finished cells")
    study, cells, seeds = recorded_study(rec, sj)
    return collect(p, study, cells, seeds)


__all__ = ["CELL_KEYS", "load_results", "read_record", "recorded_study"]
