"""Domain randomization of the cart-pole, as rules of riskdr's generic ``uniform`` sampler.

Per domain, independently:

1. the pole's mass ``*= U(0.5, 1.5)``, its inertia scaled by the same factor;
2. the cart's rail damping (``dof_damping`` of dof 0) ``= U(0, 0.5)``;
3. the motor gear ``*= U(0.8, 1.2)``.

The sampler's config *is* the uniform sampler's schema, with these rules as defaults, so a
run config can replace or extend them (``[sampler] name = "cartpole"`` with
``config = { rules = [...] }``).
"""

from __future__ import annotations

from pydantic import Field
from riskdr_pusht.sampler import Coupled, Rule, UniformConfig, make_sampler

from riskdr_core import DomainSampler, plugin

CARTPOLE_RULES: tuple[Rule, ...] = (
    Rule(field="body_mass", rows=("pole",), mode="scale", low=0.5, high=1.5,
         also_scale=(Coupled(field="body_inertia"),)),
    Rule(field="dof_damping", rows=(0,), mode="set", low=0.0, high=0.5),
    Rule(field="actuator_gear", rows=("push",), cols=(0,), mode="scale", low=0.8, high=1.2),
)


class CartPoleSamplerConfig(UniformConfig):
    """The uniform sampler's rules, with the cart-pole's as defaults."""

    rules: tuple[Rule, ...] = Field(CARTPOLE_RULES, description="randomization rules")


@plugin(CartPoleSamplerConfig, summary="Cart-pole DR: pole mass, rail damping, motor gear")
def cartpole(config: CartPoleSamplerConfig) -> DomainSampler:
    """Cart-pole DR: pole mass, rail damping, motor gear."""
    return make_sampler("cartpole", config, "pole mass, rail damping, motor gear")
