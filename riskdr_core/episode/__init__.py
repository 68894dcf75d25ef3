"""Layer 2, closed-loop episodes: the seed tree and records (:mod:`riskdr_core.episode.core`),
the jitted episode of jittable backends, the host episode (:mod:`riskdr_core.episode.host`)
and trial metrics (:mod:`riskdr_core.episode.metrics`).

Modules here import only the base and ``riskdr_core.spc`` layers. The names of
:mod:`riskdr_core.episode.core` stay importable from ``riskdr_core.episode``.
"""

from __future__ import annotations

from typing import Any


def __getattr__(name: str) -> Any:  # the names of episode.core, imported on first use
    import importlib

    core = importlib.import_module("riskdr_core.episode.core")
    if name in core.__all__:
        return getattr(core, name)
    raise AttributeError(f"module 'riskdr_core.episode' has no attribute {name!r}")
