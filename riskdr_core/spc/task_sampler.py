"""A task's domain sampler as a configuration of the generic ``uniform`` sampler.

Most tasks randomize with declarative rules (``docs/dr.md``): their sampler plugin holds
default rules in its config and hands them to the registered ``uniform`` sampler, by name
(a plugin never imports another plugin)::

    class MySamplerConfig(PluginConfig):
        rules: tuple[dict[str, Any], ...] = Field(MY_RULES, description="uniform rules")

    @plugin(MySamplerConfig, summary="My task's randomization")
    def my_task(config: MySamplerConfig) -> DomainSampler:
        return rd.rules_sampler("my_task", config.rules, summary="mass, friction")
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from riskdr_core.protocols import DomainSampler
from riskdr_core.registry import load

UNIFORM = "uniform"
"""The generic declarative sampler (``riskdr.samplers``) the rules are handed to."""


def rules_sampler(name: str, rules: Sequence[Mapping[str, Any]], *, summary: str = "",
                  note: str = "") -> DomainSampler:
    """A :class:`DomainSampler` named ``name`` applying ``rules`` with the ``uniform`` sampler.

    ``sample(key, model, num) -> {field: (num, *field.shape)}`` is the ``uniform``
    sampler's (the same draws for the same key and rules); ``describe()`` is its rule list
    under ``name`` (``"name: per domain, independently: ..."``), followed by ``note`` when
    there are rules.

    Args:
      name: the sampler's name (usually its task's).
      rules: rules of the ``uniform`` sampler's schema (checked now; their fields, rows and
        cols against the model when it first samples).
      summary: one line for listings.
      note: text appended to ``describe()``, e.g. how MuJoCo combines the drawn contact
        parameters; pass it only for the rules it describes (the defaults).

    Raises:
      ConfigError: a rule the ``uniform`` sampler refuses (names ``rules[i]`` and the key).
    """
    rules = [dict(r) for r in rules]
    inner = load("samplers", UNIFORM, rules=rules)

    def describe() -> str:
        base = inner.describe() if inner.describe is not None else f"{UNIFORM}:"
        text = f"{name}:" + base.removeprefix(f"{UNIFORM}:")
        return f"{text}\n{note}" if note and rules else text

    return DomainSampler(name=name, sample=inner.sample, summary=summary, describe=describe)
