"""Push-T domain randomization of the paper's Table III, as rules of the ``uniform`` sampler.

Both samplers are configurations of the generic declarative sampler
(``riskdr.samplers: uniform``, see ``docs/dr.md``), reached by name through the registry.
Their configs have the same ``rules`` schema, with Table III as the default, so a run config
can replace the rules (``[sampler] name = "pusht"`` with ``config = { rules = [...] }``).

Per domain, independently (Table III):

1. sliding friction ``= U(0.5, 1.5)``: of every contacting geom (``pusht``: floor, stem,
   bar, pusher; ``geom_friction[:, 0]``), or of each floor pair (``pusht_floor``:
   ``pair_friction[:, 0:2]``);
2. contact time constant ``solref[0] = U(0.01, 0.03)``: per contacting geom (``pusht``) or
   per pair (``pusht_floor``);
3. each body's mass ``*= U(0.8, 1.2)``, its inertia scaled by the same factor;
4. each actuator's ``kv = gainprm[0] *= U(0.8, 1.2)``, ``biasprm[2] = -kv`` alike.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

import riskdr_core as rd
from riskdr_core import DomainSampler, PluginConfig, plugin

# geoms that touch something in ``pusht`` (the goal geoms are visual, contype 0)
PUSHT_CONTACT_GEOMS = ["floor", "stem", "bar", "pusher"]

_MASS_RULE: dict[str, Any] = {
    # body masses, each body its own factor, inertia scaled along (fixed geometry)
    "field": "body_mass", "mode": "scale", "low": 0.8, "high": 1.2, "per": "row",
    "also_scale": [{"field": "body_inertia"}]}
_KV_RULE: dict[str, Any] = {
    # velocity-actuator gain kv per actuator: gainprm[0] = kv, biasprm[2] = -kv
    "field": "actuator_gainprm", "cols": [0], "mode": "scale", "low": 0.8, "high": 1.2,
    "per": "row", "also_scale": [{"field": "actuator_biasprm", "cols": [2]}]}

PUSHT_RULES: tuple[dict[str, Any], ...] = (
    # sliding friction of every contacting geom; a contact uses the larger of its two geoms'
    {"field": "geom_friction", "rows": PUSHT_CONTACT_GEOMS, "cols": [0], "mode": "set",
     "low": 0.5, "high": 1.5, "per": "row"},
    # contact time constant of every contacting geom; a contact uses the two geoms' mean
    {"field": "geom_solref", "rows": PUSHT_CONTACT_GEOMS, "cols": [0], "mode": "set",
     "low": 0.01, "high": 0.03, "per": "row"},
    _MASS_RULE,
    _KV_RULE,
)

PUSHT_NOTE = (
    "Effective contact parameters: contacts come from geom contype/conaffinity, so MuJoCo/"
    "MJX/MuJoCo Warp combine the two geoms' values: sliding friction = max of the two (the "
    "pusher-block contact gets max(pusher, block box) of two U(0.5, 1.5) draws, so it is "
    "skewed towards 1.5, density 2(x - 0.5) on [0.5, 1.5]; the block-floor contacts get "
    "max(box, floor)); solref = the mean of the two geoms' (solmix 1), so a contact's time "
    "constant is the mean of two U(0.01, 0.03) draws, and at timestep h MuJoCo uses "
    "max(tau, 2h). Each body (block, pusher) has its own mass factor, shared by its "
    "inertia; each actuator its own kv factor, shared by biasprm[2] = -kv.")

# ``pusht_floor``: explicit contact pairs, so the rules act on pair_* fields
PUSHT_FLOOR_RULES: tuple[dict[str, Any], ...] = (
    # sliding friction of each floor pair, both tangential directions equal; the
    # pusher-block pairs are frictionless (condim 1), their friction would have no effect
    {"field": "pair_friction", "rows": ["bar_floor", "stem_floor"], "cols": [0, 1],
     "mode": "set", "low": 0.5, "high": 1.5, "per": "row"},
    # contact time constant of every pair
    {"field": "pair_solref", "cols": [0], "mode": "set", "low": 0.01, "high": 0.03,
     "per": "row"},
    _MASS_RULE,
    _KV_RULE,
)

PUSHT_FLOOR_NOTE = (
    "Effective contact parameters: with explicit <pair>s MuJoCo/MJX use pair_friction and "
    "pair_solref as they are (no max/mix over geoms), so each floor pair's sliding friction "
    "is exactly U(0.5, 1.5), i.i.d. over the two pairs (bar, stem) and equal in both "
    "tangential directions; pusher-block pairs are frictionless (condim 1). Each pair's "
    "time constant is U(0.01, 0.03) i.i.d.; at timestep h MuJoCo uses max(tau, 2h). Each "
    "body (block, pusher) has its own mass factor, shared by its inertia; each servo its own "
    "kv factor, shared by biasprm[2] = -kv.")


class PushTSamplerConfig(PluginConfig):
    """The ``uniform`` sampler's rules, with Table III for ``pusht`` as the default."""

    rules: tuple[dict[str, Any], ...] = Field(
        PUSHT_RULES, description="randomization rules, the uniform sampler's schema "
                                 "(docs/dr.md); default: Table III")


class PushTFloorSamplerConfig(PluginConfig):
    """The ``uniform`` sampler's rules, with Table III for ``pusht_floor`` as the default."""

    rules: tuple[dict[str, Any], ...] = Field(
        PUSHT_FLOOR_RULES, description="randomization rules, the uniform sampler's schema "
                                       "(docs/dr.md); default: Table III")


def _configured(name: str, rules: tuple[dict[str, Any], ...], default: tuple, note: str,
                summary: str) -> DomainSampler:
    # the note explains the default rules' effective contact parameters only
    return rd.rules_sampler(name, rules, summary=summary,
                            note=note if tuple(rules) == default else "")


@plugin(PushTSamplerConfig, summary="Push-T domain randomization of Table III")
def pusht(config: PushTSamplerConfig) -> DomainSampler:
    """Push-T domain randomization of Table III (friction, time constant, mass, kv)."""
    return _configured("pusht", config.rules, PUSHT_RULES, PUSHT_NOTE,
                       "Push-T Table III: friction, solref, mass, kv")


@plugin(PushTFloorSamplerConfig,
        summary="Table III domain randomization for the pusht_floor variant")
def pusht_floor(config: PushTFloorSamplerConfig) -> DomainSampler:
    """Table III on ``pusht_floor``: floor-pair friction, pair time constants, mass, kv."""
    return _configured("pusht_floor", config.rules, PUSHT_FLOOR_RULES, PUSHT_FLOOR_NOTE,
                       "Push-T (floor variant) Table III: friction, solref, mass, kv")
