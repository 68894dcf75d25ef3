"""A task's domain sampler as a list of declarative rules (``docs/dr.md``).

The rules engine is core API (typed rules: :class:`~riskdr_core.spc.dr_rules.Rule`, drawn by
:func:`~riskdr_core.spc.dr_sample.sample_rules`). Most tasks randomize with rules: their
sampler plugin holds default rules in its config and hands them to :func:`rules_sampler`::

    class MySamplerConfig(PluginConfig):
        rules: tuple[dict[str, Any], ...] = Field(MY_RULES, description="uniform rules")

    @plugin(MySamplerConfig, summary="My task's randomization")
    def my_task(config: MySamplerConfig) -> DomainSampler:
        return rd.rules_sampler("my_task", config.rules, summary="mass, friction")

The ``riskdr.samplers: uniform`` plugin is the same engine with rules given in its config.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from riskdr_core.protocols import DomainSampler
from riskdr_core.spc.dr_rules import Rule, parse_rules
from riskdr_core.spc.dr_sample import sample_rules


def rules_sampler(name: str, rules: Sequence[Rule | Mapping[str, Any]], *, summary: str = "",
                  note: str = "", true_rules: Sequence[Rule | Mapping[str, Any]] | None = None
                  ) -> DomainSampler:
    """A :class:`DomainSampler` named ``name`` applying ``rules`` in order.

    ``sample(key, model, num) -> {field: (num, *field.shape)}`` is
    :func:`~riskdr_core.spc.dr_sample.sample_rules` (the ``uniform`` sampler draws the same
    for the same key and rules); ``describe()`` lists the rules under ``name``
    (``"name: per domain, independently: ..."``), followed by ``note`` when there are rules.
    ``true_rules``, if given, are the rules of each seed's true model
    (``DomainSampler.sample_true``; ``[]``: the nominal model), listed by ``describe()``
    too; None (the default): the true model is drawn from ``rules``.

    Args:
      name: the sampler's name (usually its task's).
      rules: :class:`~riskdr_core.spc.dr_rules.Rule` records or mappings of their schema
        (checked now; their fields, rows and cols against the model when it first samples).
      summary: one line for listings.
      note: text appended to ``describe()``, e.g. how MuJoCo combines the drawn contact
        parameters; pass it only for the rules it describes (the defaults).

    Raises:
      ConfigError: a rule the schema refuses (names ``rules.<i>`` and the key).
    """
    typed = parse_rules(rules, f"rules of sampler {name!r}")
    true = None if true_rules is None else parse_rules(
        true_rules, f"true_rules of sampler {name!r}")

    def sample(key: Any, model: Any, num: int) -> Mapping[str, Any]:
        return sample_rules(typed, key, model, num)

    def sample_true(key: Any, model: Any, num: int) -> Mapping[str, Any]:
        assert true is not None
        return sample_rules(true, key, model, num, label="true_rules")

    def describe() -> str:
        if not typed:
            lines = [f"{name}: no randomization (nominal model)"]
        else:
            lines = [f"{name}: per domain, independently:"]
            lines += [f"  {j + 1}. {r.describe()}" for j, r in enumerate(typed)]
            if note:
                lines.append(note)
        if true is not None:
            lines.append("true model per seed: " + ("the nominal model" if not true else
                                                    "its own rules:"))
            lines += [f"  {j + 1}. {r.describe()}" for j, r in enumerate(true)]
        return "\n".join(lines)

    return DomainSampler(name=name, sample=sample, summary=summary, describe=describe,
                         sample_true=None if true is None else sample_true)
