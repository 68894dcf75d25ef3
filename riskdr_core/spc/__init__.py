"""Layer 1, the planner: protocols' building blocks, spline tapes, randomized domains, the
rollout contract and Algorithm 1's replan (:mod:`riskdr_core.spc.planner`).

Modules here import only the base layer (``riskdr_core.errors``, ``protocols``, ``plugin``,
``registry``) and each other. ``riskdr_core.spc.make_weighted`` and the other SPC building
blocks of :mod:`riskdr_core.spc.blocks` stay importable from here.
"""

from __future__ import annotations

from typing import Any

_BLOCKS = ("default_tx", "make_weighted", "masked_scores", "ranks")


def __getattr__(name: str) -> Any:  # lazy: importing the layer does not import optax
    if name in _BLOCKS:
        from riskdr_core.spc import blocks

        return getattr(blocks, name)
    raise AttributeError(f"module 'riskdr_core.spc' has no attribute {name!r}")
