"""The ``mjcf`` sampler: a generic randomization for any MuJoCo model, the ``mjcf`` task's
default.

Per domain, independently: each body's mass × U(0.8, 1.2) (its inertia scaled along), each
geom's and each contact pair's sliding friction × U(0.8, 1.2). A model without pairs (or
without some field's rows) randomizes only what it has. A run file replaces the rules with
its own, on the model's named bodies, geoms, pairs, actuators and joints (``docs/dr.md``)::

    [sampler]
    name = "mjcf"                      # or "uniform": the same rules engine
    [[sampler.config.rules]]
    field = "pair_friction"
    rows = ["box_floor"]
    cols = [0, 1]
    low = 0.3
    high = 0.9

``true_rules`` gives each seed's true model rules of its own (default: one more draw of
``rules``, independent of the planner's domains).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import Field

import riskdr_core as rd
from riskdr_core import DomainSampler, PluginConfig, plugin

GENERIC_RULES: tuple[dict[str, Any], ...] = (
    {"field": "body_mass", "mode": "scale", "low": 0.8, "high": 1.2, "per": "row",
     "also_scale": [{"field": "body_inertia"}]},
    {"field": "geom_friction", "cols": [0], "mode": "scale", "low": 0.8, "high": 1.2,
     "per": "row"},
    {"field": "pair_friction", "cols": [0, 1], "mode": "scale", "low": 0.8, "high": 1.2,
     "per": "row"},
)


class MjcfSamplerConfig(PluginConfig):
    """The generic randomization; ``rules`` replaces it with any rules of the engine."""

    rules: tuple[dict[str, Any], ...] = Field(
        GENERIC_RULES, description="randomization rules (default: every body's mass and "
                                   "every geom's and pair's sliding friction x U(0.8, 1.2))")
    true_rules: tuple[dict[str, Any], ...] | None = Field(
        None, description="rules of each seed's true model, the one the episode executes on "
                          "(default: drawn from `rules`, independently of the planner's "
                          "domains; [] for the nominal model)")


@plugin(MjcfSamplerConfig, summary="Generic randomization of any MJCF model: masses and "
                                   "sliding frictions x U(0.8, 1.2)")
def mjcf(config: MjcfSamplerConfig) -> DomainSampler:
    """Generic randomization of any MJCF model: masses and sliding frictions x U(0.8, 1.2)."""
    inner = rd.rules_sampler("mjcf", config.rules, true_rules=config.true_rules,
                             summary="masses, sliding frictions x U(0.8, 1.2)")

    def present(draw: Any) -> Any:
        def sample(key: Any, model: Any, num: int) -> Mapping[str, Any]:
            theta = draw(key, model, num)
            return {k: v for k, v in theta.items() if v.size}  # a field without rows here

        return sample

    true = None if inner.sample_true is None else present(inner.sample_true)
    return DomainSampler(name="mjcf", sample=present(inner.sample), summary=inner.summary,
                         describe=inner.describe, sample_true=true)


__all__ = ["GENERIC_RULES", "MjcfSamplerConfig", "mjcf"]
