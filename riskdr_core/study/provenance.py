"""What each cell's task was built from (:attr:`riskdr_core.Task.provenance`), recorded in
``study.json`` and checked when a study resumes.

A task's config can name things it does not hold, such as a model file: the ``mjcf``
task's provenance is ``{"model": path, "model_sha256": hex}``. ``study.json`` records each
cell's (``cells[i].provenance``, only for tasks that declare one). A study that resumes
into a directory whose finished cells were computed from another provenance (the model
file was edited between two runs) is refused in one line, naming the cell and what
changed: those cells would otherwise mix two models under one config. ``--force``
recomputes them; restoring the file resumes as before.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.grid import Cell
from riskdr_core.experiment.results import json_safe


def cell_provenance(cells: Sequence[Cell], task_of: Callable[[Cell], Any]
                    ) -> dict[str, dict[str, Any]]:
    """Cell id -> its task's provenance (JSON-safe), for cells whose task declares one
    (``task_of(cell)``: the cell's built task, or None where it cannot be built)."""
    out: dict[str, dict[str, Any]] = {}
    for c in cells:
        task = task_of(c)
        if task is not None and task.provenance:
            out[c.id] = json_safe(dict(task.provenance))
    return out


def recorded_provenance(out: Path) -> dict[str, dict[str, Any]]:
    """Cell id -> the provenance ``out/study.json`` records for it ({} when none: no
    record, an unreadable one, or one written before provenance was recorded)."""
    try:
        rec = json.loads((out / "study.json").read_text())
        cells = rec["cells"] if isinstance(rec, dict) else []
        return {str(c["id"]): c["provenance"] for c in cells
                if isinstance(c, dict) and isinstance(c.get("provenance"), dict)}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _change(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    keys = [k for k in dict.fromkeys([*old, *new]) if old.get(k) != new.get(k)]
    return "; ".join(f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in keys)


def check_provenance(out: Path, now: Mapping[str, Mapping[str, Any]],
                     finished: Callable[[str], bool], *, force: bool = False) -> None:
    """Refuse to resume finished cells whose task's provenance changed.

    Args:
      out: the results directory (its ``study.json`` is the record of the last run).
      now: cell id -> its task's provenance now (:func:`cell_provenance`).
      finished: whether a cell id has a finished cell file in ``out``.
      force: recompute instead (no check).

    Raises:
      ConfigError: one line naming the first such cell, what changed and the way out.
    """
    if force:
        return
    for cid, old in recorded_provenance(out).items():
        new = now.get(cid)
        if new is not None and dict(new) != old and finished(cid):
            raise ConfigError(
                f"results directory {str(out)!r}: cell {cid} was computed from what its "
                f"task was built from then ({_change(old, new)}); restore it to resume, use "
                "--force to recompute every cell, or give a new --out directory")


def distinct_provenance(record: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The distinct task provenances a ``study.json`` record lists, in cell order, each as
    ``{"fields": provenance, "cells": [cell ids]}`` (the report shows them)."""
    out: dict[str, dict[str, Any]] = {}
    cells = record.get("cells")
    for c in cells if isinstance(cells, list) else []:
        prov = c.get("provenance") if isinstance(c, dict) else None
        if isinstance(prov, dict) and prov:
            key = json.dumps(prov, sort_keys=True, default=str)
            out.setdefault(key, {"fields": prov, "cells": []})["cells"].append(c.get("id"))
    return list(out.values())


__all__ = ["cell_provenance", "check_provenance", "distinct_provenance",
           "recorded_provenance"]
