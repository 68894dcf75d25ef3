"""The ``uniform`` sampler plugin: the core rules engine with the rules in its config."""

from __future__ import annotations

from riskdr_core import DomainSampler, plugin, rules_sampler, sample_rules
from riskdr_dr.rules import DeclarativeConfig


def make_sampler(name: str, config: DeclarativeConfig, summary: str,
                 note: str = "") -> DomainSampler:
    """A :class:`~riskdr_core.DomainSampler` applying ``config.rules`` in order, the true
    model drawn from ``config.true_rules`` when given (:func:`riskdr_core.rules_sampler`)."""
    return rules_sampler(name, config.rules, summary=summary, note=note,
                         true_rules=config.true_rules)


@plugin(DeclarativeConfig, summary="Declarative randomization of model fields")
def uniform(config: DeclarativeConfig) -> DomainSampler:
    """Declarative randomization of model fields (uniform, log-uniform, normal rules)."""
    return make_sampler("uniform", config, "declarative randomization of model fields")


__all__ = ["make_sampler", "sample_rules", "uniform"]
