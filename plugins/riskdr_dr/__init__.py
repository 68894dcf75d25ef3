"""Declarative domain randomization over any MuJoCo model field (``riskdr.samplers: uniform``).

A sampler config is an ordered list of **rules**; each rule draws numbers from one
distribution and writes them into (part of) one float field of the ``mjx.Model`` /
``MjModel``, optionally scaling coupled fields by the same factor (the schema and its
semantics: :mod:`riskdr_core.spc.dr_rules`)::

    [[rules]]                      # TOML; YAML / JSON / Python dicts work the same way
    field = "body_mass"
    mode = "scale"
    dist = "loguniform"            # exp U(log low, log high), 0 < low <= high
    low = 0.5
    high = 2.0
    also_scale = [{ field = "body_inertia" }]   # same per-row factor (fixed geometry)

The rules engine is core API (:func:`riskdr_core.rules_sampler`, :func:`riskdr_core.sample_rules`,
:class:`riskdr_core.Rule`); this package is the thin plugin that takes the rules from its
config. Other packages use it by name through the registry (never by import)::

    sampler = riskdr_core.load("samplers", "uniform", rules=[{...}, ...])
"""

from riskdr_dr.rules import Coupled, DeclarativeConfig, Rule
from riskdr_dr.sampler import make_sampler, sample_rules, uniform

__all__ = ["Coupled", "DeclarativeConfig", "Rule", "make_sampler", "sample_rules", "uniform"]
