"""Cells of a study that are computed once: the risk operators' cells at ``R = 0`` and
``R = 1``.

At ``R = 0`` the planner plans on the nominal model alone, as one domain, and at ``R = 1``
on one randomized domain, so each tape's score is its risk operator applied to a single
cost. ``mean``, ``max``, ``min``, ``var``, ``cvar`` and ``entropic`` return that cost
unchanged, bit for bit, so cells that differ only in such an operator plan, act and score
identically: the study computes the first of them and writes its trials for the others
(their ``timing`` says ``same_as``). Whether an operator returns a single cost unchanged is
probed on the operator itself (with its configured params, jitted as the planner runs it),
so an operator that does anything else (say, adds a penalty or rounds) keeps cells of its
own.
"""

from __future__ import annotations

import functools
import json
from typing import Any

import numpy as np

from riskdr_core.experiment.config import PluginRef
from riskdr_core.experiment.grid import Cell

_PROBE_K = 64


@functools.lru_cache(maxsize=64)
def _passes_one_domain_through(ref_json: str) -> bool:
    """Whether the risk operator of ``ref_json`` maps every ``(K, 1)`` probe cost array
    to its single column exactly (bit for bit), under ``jax.jit``."""
    import jax
    import jax.numpy as jnp

    from riskdr_core.experiment import build
    try:
        op = build.load_risk(PluginRef.model_validate(json.loads(ref_json)))
        fn = jax.jit(lambda c, p: op(c, p))
        rng = np.random.default_rng(0)
        for scale in (1e-3, 1.0, 37.0, 1e4):
            costs = (rng.standard_normal((_PROBE_K, 1)) * scale).astype(np.float32)
            costs[0, 0] = 0.0
            got = np.asarray(fn(jnp.asarray(costs), op.params))
            if got.shape != (_PROBE_K,) or not np.array_equal(got, costs[:, 0]):
                return False
    except Exception:  # a probe that fails only means "compute the cell"
        return False
    return True


def _without_risk(cell: Cell) -> str:
    d = cell.config.model_dump(mode="json")
    d.pop("risk", None)
    return json.dumps(d, sort_keys=True, default=str)


def one_domain_twins(cells: list[Cell]) -> dict[str, str]:
    """``{cell id: id of an earlier cell with the same trials}``.

    Cells pair when both have ``episode.domains`` 0 or 1 (the same), their configs are
    equal but for ``risk``, and both risk operators return a single domain's cost unchanged
    (see the module docstring). Each maps to the first such cell in grid order.
    """
    first: dict[str, str] = {}
    out: dict[str, str] = {}
    for c in cells:
        if c.config.episode.domains > 1:
            continue
        ref = json.dumps(c.config.risk.model_dump(mode="json"), sort_keys=True)
        if not _passes_one_domain_through(ref):
            continue
        key = _without_risk(c)
        if key in first:
            out[c.id] = first[key]
        else:
            first[key] = c.id
    return out


def twin_timing(timing: dict[str, Any], source: Cell) -> dict[str, Any]:
    """The ``timing`` recorded for a twin of ``source``: nothing computed of its own."""
    return {**timing, "wall_s": 0.0, "compile_s": 0.0, "same_as": source.id}
