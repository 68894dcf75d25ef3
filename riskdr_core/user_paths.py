"""Paths a user gives (``--out``, a run or study file, a results directory), looked at
without a traceback.

``Path.exists()`` and its kin raise for what the OS refuses to look up (a name longer than
the filesystem allows, a symlink loop): :func:`path_kind` turns that into a one-line
:class:`~riskdr_core.errors.ConfigError` naming the path, and :func:`shown` keeps such a
path short enough to read in that line.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from typing import Literal

from riskdr_core.errors import ConfigError

SHOWN_CHARS = 120
"""A path longer than this is shown by its two ends and its length."""

_MISSING = (errno.ENOENT, errno.ENOTDIR)  # nothing there, or a component is a file


def shown(path: str | Path) -> str:
    """``repr(str(path))``, or its first and last 50 characters and its length when it is
    longer than :data:`SHOWN_CHARS` (a 4,000-character name fits one line)."""
    text = str(path)
    if len(text) <= SHOWN_CHARS:
        return repr(text)
    return f"{text[:50]!r}...{text[-50:]!r} ({len(text)} characters)"


def os_reason(exc: OSError) -> str:
    """The OS's reason for ``exc`` in a few words (``File name too long``)."""
    return exc.strerror or type(exc).__name__


def path_kind(path: str | Path, what: str) -> Literal["missing", "file", "dir", "other"]:
    """What is at ``path`` (following symlinks): nothing, a file, a directory or something
    else (a device, a socket).

    Args:
      what: how messages name the path (``"--out"``, ``"config file"``).

    Raises:
      ConfigError: the OS cannot look the path up (its name is too long, a symlink loop,
        no permission): one line naming ``what``, the path and the reason.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        if exc.errno in _MISSING:
            return "missing"
        raise ConfigError(f"{what} {shown(path)}: {os_reason(exc)}") from None
    except ValueError as exc:  # an embedded NUL byte
        raise ConfigError(f"{what} {shown(path)}: {exc}") from None
    if stat.S_ISREG(mode):
        return "file"
    return "dir" if stat.S_ISDIR(mode) else "other"


__all__ = ["SHOWN_CHARS", "os_reason", "path_kind", "shown"]
