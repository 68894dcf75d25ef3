"""Push-T domain randomization of the paper's Table III, as rules of the ``uniform`` sampler.

The ``pusht`` sampler is a configuration of the generic declarative sampler
(``riskdr.samplers: uniform``, see ``docs/dr.md``), reached by name through the registry.
Its config has the same ``rules`` schema, with Table III as the default, so a run config
can replace the rules (``[sampler] name = "pusht"`` with ``config = { rules = [...] }``).

Per domain, independently:

1. each floor pair's sliding friction (both tangential directions) ``= U(0.5, 1.5)``;
2. each pair's contact time constant ``solref[0] = U(0.01, 0.03)``;
3. each body's mass ``*= U(0.8, 1.2)``, its inertia scaled by the same factor;
4. each servo's ``kv = gainprm[0] *= U(0.8, 1.2)``, ``biasprm[2] = -kv`` alike.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

import riskdr_core as rd
from riskdr_core import DomainSampler, PluginConfig, plugin

PUSHT_RULES: tuple[dict[str, Any], ...] = (
    # sliding friction of each floor pair, both tangential directions equal; the
    # pusher-block pairs are frictionless (condim 1), their friction would have no effect
    {"field": "pair_friction", "rows": ["bar_floor", "stem_floor"], "cols": [0, 1],
     "mode": "set", "low": 0.5, "high": 1.5, "per": "row"},
    # contact time constant of every pair
    {"field": "pair_solref", "cols": [0], "mode": "set", "low": 0.01, "high": 0.03,
     "per": "row"},
    # body masses, each body its own factor, inertia scaled along (fixed geometry)
    {"field": "body_mass", "mode": "scale", "low": 0.8, "high": 1.2, "per": "row",
     "also_scale": [{"field": "body_inertia"}]},
    # velocity-servo gain kv per actuator: gainprm[0] = kv, biasprm[2] = -kv
    {"field": "actuator_gainprm", "cols": [0], "mode": "scale", "low": 0.8, "high": 1.2,
     "per": "row", "also_scale": [{"field": "actuator_biasprm", "cols": [2]}]},
)

PUSHT_NOTE = (
    "Effective contact parameters: with explicit <pair>s MuJoCo/MJX use pair_friction and "
    "pair_solref as they are (no max/mix over geoms), so each floor pair's sliding friction "
    "is exactly U(0.5, 1.5), i.i.d. over the two pairs (bar, stem) and equal in both "
    "tangential directions; pusher-block pairs are frictionless (condim 1). Each pair's "
    "time constant is U(0.01, 0.03) i.i.d.; at timestep h MuJoCo uses max(tau, 2h). Each "
    "body (block, pusher) has its own mass factor, shared by its inertia; each servo its own "
    "kv factor, shared by biasprm[2] = -kv.")


class PushTSamplerConfig(PluginConfig):
    """The ``uniform`` sampler's rules, with Table III as the default."""

    rules: tuple[dict[str, Any], ...] = Field(
        PUSHT_RULES, description="randomization rules, the uniform sampler's schema "
                                 "(docs/dr.md); default: Table III")


@plugin(PushTSamplerConfig, summary="Push-T domain randomization of Table III")
def pusht(config: PushTSamplerConfig) -> DomainSampler:
    """Push-T domain randomization of Table III (friction, time constant, mass, kv)."""
    inner = rd.load("samplers", "uniform", rules=list(config.rules))
    note = PUSHT_NOTE if tuple(config.rules) == PUSHT_RULES else ""

    def describe() -> str:
        text = "pusht:" + inner.describe().removeprefix("uniform:")
        return f"{text}\n{note}" if note and config.rules else text

    return DomainSampler(name="pusht", sample=inner.sample,
                         summary="Push-T Table III: friction, solref, mass, kv",
                         describe=describe)
