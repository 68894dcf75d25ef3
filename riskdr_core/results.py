"""Writing results safely: atomic files, output folders, environment records."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError


def prepare_out_dir(path: str | Path) -> Path:
    """Create an output folder; a path that is an existing file is a user error."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"output path {str(p)!r} is a file, not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create output directory {str(p)!r}: {exc.strerror}") from None
    return p


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write-then-rename: a reader never sees a half-written file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600 files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(o)


def atomic_write_json(path: str | Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_json_default,
                                       allow_nan=True) + "\n")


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
