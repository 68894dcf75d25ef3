"""The ``pivot`` domain sampler: a configuration of the generic ``uniform`` sampler.

Per domain, independently (each contact group shares one draw, so "box-floor friction" is one
number per domain):

* box-floor sliding friction (the four ``corner_*_floor`` pairs) ~ U(0.5, 1.5),
* box-step sliding friction (the four ``corner_*_step`` pairs and ``edge_box``) ~ U(0.5, 1.5),
* every pair's contact time constant ~ U(0.01, 0.03) s (each pair its own draw),
* box mass × U(0.8, 1.2), its inertia scaled along,
* each servo's ``kv`` × U(0.8, 1.2), ``biasprm[2] = -kv`` along.

With explicit ``<pair>``s MuJoCo uses ``pair_friction`` / ``pair_solref`` as they are, so these
are the effective contact parameters.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

import riskdr_core as rd
from riskdr_core import DomainSampler, PluginConfig, plugin

FLOOR_PAIRS = tuple(f"corner_{c}_floor" for c in ("bl", "br", "tr", "tl"))
STEP_PAIRS = (*(f"corner_{c}_step" for c in ("bl", "br", "tr", "tl")), "edge_box")

PIVOT_RULES: tuple[dict[str, Any], ...] = (
    {"field": "pair_friction", "rows": FLOOR_PAIRS, "cols": [0, 1], "mode": "set",
     "low": 0.5, "high": 1.5, "per": "field"},
    {"field": "pair_friction", "rows": STEP_PAIRS, "cols": [0, 1], "mode": "set",
     "low": 0.5, "high": 1.5, "per": "field"},
    {"field": "pair_solref", "cols": [0], "mode": "set", "low": 0.01, "high": 0.03,
     "per": "row"},
    {"field": "body_mass", "rows": ["box"], "mode": "scale", "low": 0.8, "high": 1.2,
     "per": "row", "also_scale": [{"field": "body_inertia"}]},
    {"field": "actuator_gainprm", "cols": [0], "mode": "scale", "low": 0.8, "high": 1.2,
     "per": "row", "also_scale": [{"field": "actuator_biasprm", "cols": [2]}]},
)


class PivotSamplerConfig(PluginConfig):
    """The pivot randomization; ``rules`` replaces it with any ``uniform`` rules."""

    rules: tuple[dict[str, Any], ...] = Field(
        PIVOT_RULES, description="rules of the generic 'uniform' sampler (default: friction "
                                 "of box-floor and box-step, time constant, box mass, kv)")


@plugin(PivotSamplerConfig, summary="Pivot randomization: box-floor / box-step friction, "
                                    "tau, box mass, kv")
def pivot(config: PivotSamplerConfig) -> DomainSampler:
    """Pivot randomization: box-floor / box-step friction, tau, box mass, kv."""
    return rd.rules_sampler("pivot", config.rules,
                            summary="pivot: box-floor / box-step friction, tau, box mass, kv")
