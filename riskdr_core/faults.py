"""Exceptions in one line, and where they were raised: for messages about a plugin's fault.

:func:`describe_exception` gives ``"ValueError: message (at mod.py:12)"``; :func:`fault_site`
the innermost frame outside JAX, NumPy, MuJoCo and the import machinery, which for an
exception raised in a plugin is the plugin's own line. An exception raised inside a JAX
callback (``jax.pure_callback``) reaches Python as an XLA runtime error whose message holds
the callback's traceback as text; both functions read that text too.
"""

from __future__ import annotations

import re
import traceback
from pathlib import Path

LIBRARIES = ("jax", "jaxlib", "numpy", "importlib", "mujoco")
"""Packages whose frames are never the site of a plugin's fault."""

_TRACEBACK = "Traceback (most recent call last):"
_FILE_LINE = re.compile(r'File "([^"]+)", line (\d+)')


def _frames(exc: BaseException) -> list[tuple[str, int]]:
    """``(file, line)`` of each frame, outermost first, then those of a callback's
    traceback held in the message."""
    frames = [(f.filename, f.lineno or 0) for f in traceback.extract_tb(exc.__traceback__)]
    text = str(exc)
    if _TRACEBACK in text:
        frames += [(f, int(n)) for f, n in _FILE_LINE.findall(text)]
    return frames


def fault_site(exc: BaseException) -> tuple[str, int] | None:
    """The innermost ``(file, line)`` of ``exc`` outside :data:`LIBRARIES` (and outside
    ``<frozen ...>`` code), or None."""
    own = [(f, n) for f, n in _frames(exc) if not f.startswith("<")
           and not any(p in Path(f).parts for p in LIBRARIES)]
    return own[-1] if own else None


def describe_exception(exc: BaseException) -> str:
    """``"ValueError: message (at mod.py:12)"``: ``exc`` in one line (at most 300 characters
    of its message), with the file and line of :func:`fault_site` (else the innermost
    frame). ``SystemExit`` gives its exit status; a callback's error its own last line."""
    text = str(exc)
    if isinstance(exc, SystemExit):
        text = f"exit status {exc.code}" if exc.code is not None else "exit"
    elif isinstance(exc, KeyboardInterrupt):
        text = "interrupted (Ctrl-C)"
    elif _TRACEBACK in text:  # "RuntimeError: ..." raised inside a JAX callback
        text = [line for line in text.splitlines() if line.strip()][-1] + " (in a callback)"
    text = " ".join(text.split())
    frames = _frames(exc)
    site = fault_site(exc) or (frames[-1] if frames else None)
    where = f" (at {Path(site[0]).name}:{site[1]})" if site else ""
    name = type(exc).__name__
    return f"{name}: {text[:300]}{where}" if text else f"{name}{where}"


__all__ = ["LIBRARIES", "describe_exception", "fault_site"]
