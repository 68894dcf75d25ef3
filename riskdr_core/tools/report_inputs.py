"""The optional files of a results directory that ``riskdr report`` shows beside its cells
(``environment.json``, ``paired.csv``), read without a traceback.

A damaged one (not UTF-8, not JSON, a NUL byte in the CSV) is left out of the page with a
note to ``log``, naming the file and what rewrites it; the required ``study.json`` is
checked by :func:`riskdr_core.load_results` (one line, exit status 2).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

Log = Callable[[str], None]


def _text(path: Path, log: Log, fix: str) -> str | None:
    """The UTF-8 text of ``path``; None (with a note, if it exists) when it cannot be read."""
    if not path.is_file():
        return None
    try:
        return path.read_bytes().decode("utf-8")
    except OSError as exc:
        why = f"it cannot be read ({exc.strerror or type(exc).__name__})"
    except UnicodeDecodeError as exc:
        why = f"it is not UTF-8 text (byte {exc.start})"
    log(f"note: skipping {str(path)!r}: {why}; {fix}")
    return None


def optional_json(path: Path, log: Log, fix: str) -> dict[str, Any] | None:
    """The JSON table in ``path``, or None: no file, or a damaged one (noted to ``log``
    with ``fix``, what rewrites it)."""
    text = _text(path, log, fix)
    if text is None:
        return None
    try:
        data = json.loads(text)
    except ValueError as exc:
        log(f"note: skipping {str(path)!r}: it is not valid JSON ({exc}); {fix}")
        return None
    if not isinstance(data, dict):
        log(f"note: skipping {str(path)!r}: it holds no JSON table; {fix}")
        return None
    return data


def csv_readable(path: Path, log: Log, fix: str) -> bool:
    """Whether ``path`` is a CSV file that reads as UTF-8 (False, with a note, for a damaged
    one; False without one when there is no file)."""
    text = _text(path, log, fix)
    if text is None:
        return False
    try:
        for _ in csv.reader(io.StringIO(text, newline="")):
            pass
    except csv.Error as exc:
        log(f"note: skipping {str(path)!r}: it is not CSV ({exc}); {fix}")
        return False
    return True


__all__ = ["csv_readable", "optional_json"]
