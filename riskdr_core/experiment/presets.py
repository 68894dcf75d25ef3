"""Shipped study presets: ``riskdr_core/presets/*.toml`` and the packages of the
``riskdr.presets`` entry-point group (``riskdr study --preset NAME``)."""

from __future__ import annotations

import difflib
from importlib import resources
from pathlib import Path
from typing import Any

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.study_file import StudyConfig, load_study

PRESET_GROUP = "riskdr.presets"
"""Entry-point group: each entry point names a package whose ``*.toml`` files are presets."""


def _preset_files() -> dict[str, Any]:
    """Preset name -> file: ``riskdr_core/presets`` first, then every package registered in
    the ``riskdr.presets`` entry-point group (a name already taken keeps its first file; a
    package that fails to import is skipped, so it cannot hide the others)."""
    import importlib.metadata as md

    roots = [resources.files("riskdr_core.presets")]
    for ep in sorted(md.entry_points(group=PRESET_GROUP), key=lambda e: e.name):
        try:
            roots.append(resources.files(ep.value))
        except (ImportError, TypeError, ValueError):
            continue
    files: dict[str, Any] = {}
    for root in roots:
        for p in sorted(root.iterdir(), key=lambda p: p.name):
            if p.name.endswith(".toml"):
                files.setdefault(p.name[:-5], p)
    return files


def preset_names() -> list[str]:
    """Names of the shipped presets (``riskdr_core/presets`` and ``riskdr.presets`` packages)."""
    return sorted(_preset_files())


def list_presets() -> list[tuple[str, str]]:
    """``(name, one-line description)`` of every shipped preset."""
    import tomllib

    out = []
    for name, path in sorted(_preset_files().items()):
        try:
            desc = tomllib.loads(path.read_text()).get("study", {}).get("description", "")
        except (OSError, tomllib.TOMLDecodeError) as exc:  # a broken preset must not hide others
            desc = f"(unreadable: {exc})"
        out.append((name, desc))
    return out


def preset_path(name: str) -> Path:
    """The file of a shipped preset; unknown names raise with the available ones."""
    files = _preset_files()
    if name not in files:
        close = difflib.get_close_matches(name, list(files), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown preset {name!r}; available: {', '.join(sorted(files))}"
                          f"{hint}")
    return Path(str(files[name]))


def load_preset(name: str, overrides: list[str] | tuple[str, ...] = ()) -> StudyConfig:
    """A shipped preset as a validated :class:`StudyConfig`."""
    return load_study(preset_path(name), overrides)
