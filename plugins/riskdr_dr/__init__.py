"""Declarative domain randomization over any MuJoCo model field (``riskdr.samplers: uniform``).

A sampler config is an ordered list of **rules**; each rule draws numbers from one
distribution and writes them into (part of) one float field of the ``mjx.Model`` /
``MjModel``, optionally scaling coupled fields by the same factor::

    [[rules]]                      # TOML; YAML / JSON / Python dicts work the same way
    field = "pair_friction"        # any 1-D or 2-D float model field
    rows = ["bar_floor", 1]        # first-axis entries: ints or object names (default: all)
    cols = [0, 1]                  # second-axis entries of 2-D fields (default: all)
    mode = "set"                   # "set": u ; "scale": current * u ; "add": current + u
    low = 0.5                      # dist = "uniform" (default): U(low, high)
    high = 1.5
    per = "row"                    # one u per "element", per "row" (shared by its cols),
                                   # or one per "field" (shared by all selected entries)

    [[rules]]
    field = "body_mass"
    mode = "scale"
    dist = "loguniform"            # exp U(log low, log high), 0 < low <= high
    low = 0.5
    high = 2.0
    also_scale = [{ field = "body_inertia" }]   # same per-row factor (fixed geometry)

    [[rules]]
    field = "dof_damping"
    dist = "normal"                # mean + std * N(0, 1), optionally clipped
    mean = 0.1
    std = 0.02
    clip = [0.0, inf]

Semantics:

* Draws are independent per domain (and per element / row as ``per`` says); rule ``i``
  uses ``jax.random.fold_in(key, i)``, so the same key gives the same domains.
* Rules apply in order to a running copy of each field, starting from the nominal value;
  a later rule on the same entries overrides (``set``) or composes (``scale``, ``add``).
* ``scale`` of a zero entry stays zero (e.g. the world body's mass).
* ``also_scale`` multiplies the selected ``cols`` (default all) of the *same rows* of
  other fields by the rule's per-row factor: ``u`` for ``scale`` (needs ``per`` of ``"row"``
  or ``"field"``, or a single selected entry per row); for ``set`` and ``add`` the implied
  factor ``new / current`` of the rule's single entry per row (1-D field or one col), and 1
  where the current value is 0. So a mass change of factor ``s`` scales the inertia by
  ``s`` (the consistent change for fixed geometry), and a servo's ``biasprm[2] = -kv``
  follows ``gainprm[0] = kv``.
* Names in ``rows`` are resolved with the model's name table of the field's object type
  (``pair_*`` → pairs, ``body_*`` → bodies, ``geom_*`` → geoms, ``actuator_*``, ``jnt_*``,
  ...).
* ``theta`` holds exactly the fields a rule (or ``also_scale``) touches, each with shape
  ``(num, *field.shape)``; untouched entries of those fields keep their nominal values.
* Fields, rows, cols and couplings are checked against the model when the sampler first
  runs on it; a mismatch raises :class:`riskdr_core.ConfigError` naming ``rules[i]``.

Other packages use it by name through the registry (never by import)::

    sampler = riskdr_core.load("samplers", "uniform", rules=[{...}, ...])
"""

from riskdr_dr.rules import Coupled, DeclarativeConfig, Rule
from riskdr_dr.sampler import make_sampler, sample_rules, uniform

__all__ = ["Coupled", "DeclarativeConfig", "Rule", "make_sampler", "sample_rules", "uniform"]
