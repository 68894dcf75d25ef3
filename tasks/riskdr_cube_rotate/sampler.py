"""The ``cube_rotate`` domain sampler: a configuration of the generic ``uniform`` sampler.

Per domain, independently:

* cube-palm sliding friction ~ U(0.3, 0.7) (nominal 0.5),
* fingertip-cube sliding friction ~ U(0.7, 1.3), one draw shared by the three fingertips,
* every pair's contact time constant ~ U(0.01, 0.03) s (each pair its own draw),
* cube mass × U(0.8, 1.2), its inertia scaled along,
* cube size × U(0.95, 1.05) (``geom_size`` of the cube geom, all three half sizes): the
  collision shape only, *not* the mass or inertia (a size change at fixed mass), and not the
  task's cost geometry (home height, touching distance), which stay nominal;
* each finger servo's ``kp`` × U(0.8, 1.2), ``biasprm[1] = -kp`` along.

With explicit ``<pair>``s MuJoCo uses ``pair_friction`` / ``pair_solref`` as they are, so these
are the effective contact parameters.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

import riskdr_core as rd
from riskdr_core import DomainSampler, PluginConfig, plugin

TIP_PAIRS = ("f0_tip_cube", "f1_tip_cube", "f2_tip_cube")

CUBE_ROTATE_RULES: tuple[dict[str, Any], ...] = (
    {"field": "pair_friction", "rows": ["cube_palm"], "cols": [0, 1], "mode": "set",
     "low": 0.3, "high": 0.7, "per": "row"},
    {"field": "pair_friction", "rows": TIP_PAIRS, "cols": [0, 1], "mode": "set",
     "low": 0.7, "high": 1.3, "per": "field"},
    {"field": "pair_solref", "cols": [0], "mode": "set", "low": 0.01, "high": 0.03,
     "per": "row"},
    {"field": "body_mass", "rows": ["cube"], "mode": "scale", "low": 0.8, "high": 1.2,
     "per": "row", "also_scale": [{"field": "body_inertia"}]},
    {"field": "geom_size", "rows": ["cube"], "mode": "scale", "low": 0.95, "high": 1.05,
     "per": "row", "also_scale": [{"field": "geom_rbound"}]},
    {"field": "actuator_gainprm", "cols": [0], "mode": "scale", "low": 0.8, "high": 1.2,
     "per": "row", "also_scale": [{"field": "actuator_biasprm", "cols": [1]}]},
)


class CubeRotateSamplerConfig(PluginConfig):
    """The cube_rotate randomization; ``rules`` replaces it with any ``uniform`` rules."""

    rules: tuple[dict[str, Any], ...] = Field(
        CUBE_ROTATE_RULES, description="rules of the generic 'uniform' sampler (default: "
                                       "friction, tau, cube mass and size, kp)")


@plugin(CubeRotateSamplerConfig, summary="Cube rotation randomization: friction, tau, cube "
                                         "mass and size, kp")
def cube_rotate(config: CubeRotateSamplerConfig) -> DomainSampler:
    """Cube rotation randomization: friction, tau, cube mass and size, kp."""
    return rd.rules_sampler("cube_rotate", config.rules,
                            summary="cube_rotate: friction, tau, cube mass and size, kp")
