"""The config of the ``uniform`` sampler: an ordered list of typed rules.

The rule schema (:class:`~riskdr_core.Rule`, :class:`~riskdr_core.Coupled`) is core API
(:mod:`riskdr_core.spc.dr_rules`); this package holds only the plugin.
"""

from __future__ import annotations

from pydantic import Field

from riskdr_core import Coupled, PluginConfig, Rule


class DeclarativeConfig(PluginConfig):
    """Config of the declarative sampler: an ordered list of rules."""

    rules: tuple[Rule, ...] = Field((), description="randomization rules, applied in order")
    true_rules: tuple[Rule, ...] | None = Field(
        None, description="rules of each seed's true model, the one the episode executes on "
                          "(default: drawn from `rules`, independently of the planner's "
                          "domains; [] for the nominal model)")


__all__ = ["Coupled", "DeclarativeConfig", "Rule"]
