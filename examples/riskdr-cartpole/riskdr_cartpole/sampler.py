"""Domain randomization of the cart-pole, as rules of riskdr's generic ``uniform`` sampler.

Per domain, independently:

1. the pole's mass ``*= U(0.5, 1.5)``, its inertia scaled by the same factor;
2. the cart's rail damping (``dof_damping`` of dof 0) ``= U(0, 0.5)``;
3. the motor gear ``*= U(0.8, 1.2)``.

The sampler is riskdr's rules engine (the one its ``uniform`` sampler uses) with these
rules, made by :func:`riskdr_core.rules_sampler`. The rules are the config's default,
so a run config can replace them (``[sampler] name = "cartpole"`` with
``config = { rules = [...] }``; the rule schema is in riskdr's docs, ``dr.md``).
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

import riskdr_core as rd
from riskdr_core import DomainSampler, PluginConfig, plugin

CARTPOLE_RULES: tuple[dict[str, Any], ...] = (
    {"field": "body_mass", "rows": ["pole"], "mode": "scale", "low": 0.5, "high": 1.5,
     "also_scale": [{"field": "body_inertia"}]},
    {"field": "dof_damping", "rows": [0], "mode": "set", "low": 0.0, "high": 0.5},
    {"field": "actuator_gear", "rows": ["push"], "cols": [0], "mode": "scale", "low": 0.8,
     "high": 1.2},
)


class CartPoleSamplerConfig(PluginConfig):
    """The uniform sampler's rules, with the cart-pole's as defaults."""

    rules: tuple[dict[str, Any], ...] = Field(CARTPOLE_RULES,
                                              description="randomization rules")


@plugin(CartPoleSamplerConfig, summary="Cart-pole DR: pole mass, rail damping, motor gear")
def cartpole(config: CartPoleSamplerConfig) -> DomainSampler:
    """Cart-pole DR: pole mass, rail damping, motor gear."""
    return rd.rules_sampler("cartpole", config.rules, summary="pole mass, rail damping, motor gear")
