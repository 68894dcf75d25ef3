"""Import ``mujoco.mjx`` without its "Failed to import warp" note where Warp is absent.

``mujoco.mjx`` tries ``import warp`` when it is imported and prints a line to stdout if
that fails; its JAX implementation works without Warp, so the line only confuses users of
the ``mjx`` backend. :func:`import_mjx` hides exactly that line (anything else printed is
passed on) and only while importing, so nothing global changes.
"""

from __future__ import annotations

import contextlib
import io
import sys
from types import ModuleType

NOTE = "Failed to import warp"


def import_mjx() -> ModuleType:
    """``mujoco.mjx``, imported with its "Failed to import warp" line dropped."""
    if "mujoco.mjx" in sys.modules:
        from mujoco import mjx

        return mjx
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            from mujoco import mjx
    finally:
        rest = "".join(line for line in buf.getvalue().splitlines(keepends=True)
                       if not line.startswith(NOTE))
        if rest:
            sys.stdout.write(rest)
    return mjx
