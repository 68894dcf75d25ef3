"""Writing results safely: atomic files, output folders, environment records."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError, OutputError
from riskdr_core.user_paths import os_reason, path_kind, shown


def prepare_out_dir(path: str | Path) -> Path:
    """Create an output folder; a path that is an existing file is a user error."""
    p = Path(path)
    kind = path_kind(p, "output directory")
    if kind not in ("missing", "dir"):
        raise ConfigError(f"output path {shown(p)} is a file, not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create output directory {shown(p)}: {os_reason(exc)}"
                          ) from None
    return p


def prepare_out_file(path: str | Path, what: str = "--out") -> Path:
    """Check an output file's path and create its folder (``what`` names it in errors).

    Raises:
      ConfigError: ``path`` is a directory, its folder is a file (``/dev/null/x.html``), or
        the OS cannot look the path up (a name too long): one line.
      OutputError: its folder cannot be created.
    """
    p = Path(path)
    if path_kind(p, what) == "dir":
        raise ConfigError(f"{what} {shown(p)} is a directory; give a file name")
    if path_kind(p.parent, what) not in ("missing", "dir"):
        raise ConfigError(f"{what} {shown(p)}: {shown(p.parent)} is not a directory")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        why = "a file is in the way" if isinstance(exc, FileExistsError) else os_reason(exc)
        raise OutputError(f"cannot create the folder of {what} {shown(p)}: {why}") from None
    return p


def output_error(path: str | Path, exc: OSError) -> OutputError:
    """An :class:`OSError` while writing ``path`` as a one-line user error."""
    return OutputError(f"cannot write {shown(path)}: {os_reason(exc)}")


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write-then-rename: a reader never sees a half-written file, and a failed write
    (a full disk) leaves the previous file as it was.

    Raises:
      OutputError: the OS refused the write (one line: the path and the reason).
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise output_error(path, exc) from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600 files
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise output_error(path, exc) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


def json_safe(data: Any) -> Any:
    """``data`` with every non-finite float (NaN, ±inf) replaced by ``None``, so that strict
    JSON parsers read it (NumPy scalars and arrays become Python values)."""
    if isinstance(data, dict):
        return {k: json_safe(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [json_safe(v) for v in data]
    try:
        import numpy as np

        if isinstance(data, np.ndarray):
            return json_safe(data.tolist())
        if isinstance(data, np.generic):
            data = data.item()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(data, float) and not math.isfinite(data):
        return None
    return data


def _json_default(o: Any) -> Any:
    return str(o)


def atomic_write_json(path: str | Path, data: Any) -> None:
    """Write strict JSON (non-finite numbers as ``null``) with :func:`atomic_write_text`."""
    atomic_write_text(path, json.dumps(json_safe(data), indent=2, default=_json_default,
                                       allow_nan=False) + "\n")


def _git_revision() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def environment() -> dict[str, Any]:
    """Versions, device and git revision, for results folders."""
    versions = {}
    for dist in ("riskdr", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    try:
        import jax

        devices = [f"{d.platform}:{d.device_kind}" for d in jax.devices()]
    except Exception:  # pragma: no cover - jax always present in practice
        devices = []
    return {"python": sys.version.split()[0], "platform": platform.platform(),
            "machine": platform.machine(), "cpu_count": os.cpu_count(),
            "devices": devices, "versions": versions, "git_revision": _git_revision()}
