"""Declarative uniform domain samplers: ``uniform`` (generic), ``pusht`` and ``pusht_floor``
(Table III).

A sampler config is a list of **rules**; each rule draws uniform numbers and writes them into
(part of) one model field, optionally scaling coupled fields by the same factor::

    [[rules]]                      # TOML; YAML / JSON / Python dicts work the same way
    field = "pair_friction"        # any numeric mjx.Model / MjModel field
    rows = ["bar_floor", 1]        # first-axis entries: ints or object names (default: all)
    cols = [0, 1]                  # second-axis entries of 2-D fields (default: all)
    mode = "set"                   # "set": value = u ; "scale": value = nominal * u
    low = 0.5
    high = 1.5
    per = "row"                    # one u per "element", per "row" (shared by its cols),
                                   # or one per "field" (shared by all selected entries)

    [[rules]]
    field = "body_mass"
    mode = "scale"
    low = 0.8
    high = 1.2
    also_scale = [{ field = "body_inertia" }]   # same per-row factor, optional cols

Semantics:

* ``u ~ U(low, high)`` independently per domain (and per element / row as ``per`` says).
* Rules apply in order to a running copy of the field, starting from the nominal value; a
  later rule on the same entries overrides (``set``) or composes (``scale``).
* ``scale`` of a zero entry stays zero (e.g. the world body's mass).
* ``also_scale`` multiplies the selected ``cols`` (default all) of the *same rows* of another
  field by the rule's per-row factor; it needs ``mode = "scale"`` and ``per`` of ``"row"``
  or ``"field"`` (or a 1-D field).
* Names in ``rows`` are resolved with the model's name table of the field's object type
  (``pair_*`` → pairs, ``body_*`` → bodies, ``geom_*`` → geoms, ``actuator_*``, ``jnt_*``,
  ...).
* ``theta`` holds exactly the fields a rule (or ``also_scale``) touches, each with shape
  ``(num, *field.shape)``; untouched entries of those fields keep their nominal values.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from riskdr_core.plugin import PluginConfig, plugin
from riskdr_core.protocols import DomainSampler

Array = jax.Array

# field-name prefix -> (name address array, object count attribute)
_NAME_TABLES: dict[str, tuple[str, str]] = {
    "body_": ("name_bodyadr", "nbody"),
    "jnt_": ("name_jntadr", "njnt"),
    "geom_": ("name_geomadr", "ngeom"),
    "site_": ("name_siteadr", "nsite"),
    "cam_": ("name_camadr", "ncam"),
    "light_": ("name_lightadr", "nlight"),
    "mesh_": ("name_meshadr", "nmesh"),
    "hfield_": ("name_hfieldadr", "nhfield"),
    "mat_": ("name_matadr", "nmat"),
    "pair_": ("name_pairadr", "npair"),
    "eq_": ("name_eqadr", "neq"),
    "tendon_": ("name_tendonadr", "ntendon"),
    "actuator_": ("name_actuatoradr", "nu"),
    "sensor_": ("name_sensoradr", "nsensor"),
}


class Coupled(BaseModel):
    """A field scaled by the same per-row factor as its rule (e.g. inertia with mass)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    field: str = Field(description="model field to scale along")
    cols: tuple[int, ...] | None = Field(
        None, min_length=1, description="second-axis entries (default: all)")


class Rule(BaseModel):
    """One randomization rule: ``u ~ U(low, high)`` written into part of one model field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    field: str = Field(description="mjx.Model / MjModel field name, e.g. 'pair_friction'")
    rows: tuple[int | str, ...] | None = Field(
        None, min_length=1, description="first-axis entries: indices or names (default: all)")
    cols: tuple[int, ...] | None = Field(
        None, min_length=1, description="second-axis entries of 2-D fields (default: all)")
    mode: Literal["set", "scale"] = Field(
        "set", description="'set': value = u; 'scale': value = current * u")
    low: float = Field(description="lower bound of U(low, high)")
    high: float = Field(description="upper bound of U(low, high)")
    per: Literal["element", "row", "field"] = Field(
        "row", description="independent draw per element, per row (shared by the row's "
                           "selected cols) or one per field")
    also_scale: tuple[Coupled, ...] = Field(
        (), description="fields scaled by the same per-row factor (mode 'scale' only)")

    @field_validator("low", "high")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not np.isfinite(v):
            raise ValueError("must be a finite number")
        return v

    @model_validator(mode="after")
    def _check(self) -> Rule:
        if self.high < self.low:
            raise ValueError(f"{self.field}: high ({self.high}) < low ({self.low})")
        if self.also_scale and self.mode != "scale":
            raise ValueError(f"{self.field}: also_scale needs mode = 'scale'")
        names = [c.field for c in self.also_scale]
        if self.field in names or len(set(names)) != len(names):
            raise ValueError(f"{self.field}: also_scale fields must be distinct from each "
                             "other and from the rule's field")
        return self

    def describe(self) -> str:
        sel = []
        if self.rows is not None:
            sel.append("rows " + ", ".join(map(str, self.rows)))
        if self.cols is not None:
            sel.append("cols " + ", ".join(map(str, self.cols)))
        where = f"{self.field}[{'; '.join(sel) or 'all'}]"
        dist = f"U({self.low:g}, {self.high:g})"
        per = {"element": "independent per element", "row": "one draw per row",
               "field": "one draw shared by all entries"}[self.per]
        text = (f"{where} = {dist}" if self.mode == "set"
                else f"{where} *= {dist}") + f", {per}"
        for c in self.also_scale:
            cols = "all cols" if c.cols is None else "cols " + ", ".join(map(str, c.cols))
            text += f"; {c.field}[same rows, {cols}] scaled by the same factor"
        return text


class UniformConfig(PluginConfig):
    """Config of the declarative uniform sampler: an ordered list of rules."""

    rules: tuple[Rule, ...] = Field((), description="randomization rules, applied in order")


# ------------------------------------------------------------------------------ helpers
def _names(model: Any, field: str) -> dict[str, int] | None:
    for prefix, (adr_attr, count_attr) in _NAME_TABLES.items():
        if field.startswith(prefix):
            names = getattr(model, "names", None)
            adr = getattr(model, adr_attr, None)
            if names is None or adr is None:
                return None
            raw = bytes(names)
            out = {}
            for i, a in enumerate(np.asarray(adr)[: int(getattr(model, count_attr))]):
                end = raw.find(b"\0", int(a))
                name = raw[int(a): end].decode()
                if name:
                    out[name] = i
            return out
    return None


def _resolve_rows(model: Any, field: str, rows: Sequence[int | str] | None,
                  n: int) -> np.ndarray:
    if rows is None:
        return np.arange(n)
    table = None
    out = []
    for r in rows:
        if isinstance(r, str):
            if table is None:
                table = _names(model, field)
                if table is None:
                    raise KeyError(f"rows of {field!r} cannot be given by name")
            if r not in table:
                raise KeyError(f"{field!r}: no object named {r!r}; known: "
                               f"{', '.join(sorted(table)) or 'none'}")
            out.append(table[r])
        else:
            if not -n <= r < n:
                raise IndexError(f"{field!r}: row {r} out of range for {n} rows")
            out.append(r % n)
    if len(set(out)) != len(out):
        raise ValueError(f"{field!r}: repeated rows {list(rows)}")
    return np.asarray(out, dtype=np.int64)


def _resolve_cols(field: str, cols: Sequence[int] | None, shape: tuple[int, ...]) -> np.ndarray:
    if len(shape) == 1:
        if cols is not None:
            raise ValueError(f"{field!r} is 1-D: cols must not be given")
        return np.zeros(0, dtype=np.int64)
    if len(shape) != 2:
        raise ValueError(f"{field!r} has shape {shape}: only 1-D and 2-D fields are supported")
    n = shape[1]
    if cols is None:
        return np.arange(n)
    for c in cols:
        if not -n <= c < n:
            raise IndexError(f"{field!r}: col {c} out of range for {n} cols")
    out = np.asarray([c % n for c in cols], dtype=np.int64)
    if len(set(out.tolist())) != len(out):
        raise ValueError(f"{field!r}: repeated cols {list(cols)}")
    return out


def _nominal(model: Any, field: str) -> Array:
    value = getattr(model, field, None)
    if value is None:
        raise KeyError(f"model has no field {field!r}")
    value = jnp.asarray(value)
    if not jnp.issubdtype(value.dtype, jnp.floating):
        raise TypeError(f"field {field!r} has dtype {value.dtype}: only float fields "
                        "can be randomized")
    return value


def _index(rows: np.ndarray, cols: np.ndarray, ndim: int) -> tuple:
    # (domain, row[, col]) advanced index selecting the rows x cols block
    if ndim == 1:
        return (slice(None), rows)
    return (slice(None), rows[:, None], cols[None, :])


def sample_rules(rules: Sequence[Rule], key: Array, model: Any, num: int) -> dict[str, Array]:
    """Apply ``rules`` to ``model``'s nominal fields for ``num`` domains (jittable)."""
    num = int(num)
    theta: dict[str, Array] = {}

    def current(field: str) -> Array:
        if field not in theta:
            base = _nominal(model, field)
            theta[field] = jnp.broadcast_to(base, (num, *base.shape))
        return theta[field]

    for i, rule in enumerate(rules):
        k = jax.random.fold_in(key, i)
        value = current(rule.field)
        shape = tuple(value.shape[1:])
        rows = _resolve_rows(model, rule.field, rule.rows, shape[0])
        cols = _resolve_cols(rule.field, rule.cols, shape)
        ndim = len(shape)
        nrow, ncol = len(rows), (len(cols) if ndim == 2 else 1)
        draw_shape = {"element": (num, nrow, ncol), "row": (num, nrow, 1),
                      "field": (num, 1, 1)}[rule.per]
        if ndim == 1:
            draw_shape = draw_shape[:2]
        u = jax.random.uniform(k, draw_shape, dtype=value.dtype,
                               minval=rule.low, maxval=rule.high)
        block = jnp.broadcast_to(u, (num, nrow, ncol)[: ndim + 1])
        idx = _index(rows, cols, ndim)
        if rule.mode == "set":
            theta[rule.field] = value.at[idx].set(block)
        else:
            theta[rule.field] = value.at[idx].multiply(block)
        if rule.also_scale:
            if rule.per == "element" and ndim == 2 and ncol > 1:
                raise ValueError(f"{rule.field!r}: also_scale needs one factor per row "
                                 "(per = 'row' or 'field', or a single col)")
            factor = u.reshape(num, -1)[:, :1] if rule.per == "field" else u.reshape(num, nrow)
            factor = jnp.broadcast_to(factor, (num, nrow))
            for c in rule.also_scale:
                other = current(c.field)
                oshape = tuple(other.shape[1:])
                if oshape[0] != shape[0]:
                    raise ValueError(f"also_scale: {c.field!r} has {oshape[0]} rows, "
                                     f"{rule.field!r} has {shape[0]}")
                ocols = _resolve_cols(c.field, c.cols, oshape)
                f = factor.astype(other.dtype)
                if len(oshape) == 2:
                    f = jnp.broadcast_to(f[:, :, None], (num, nrow, len(ocols)))
                theta[c.field] = other.at[_index(rows, ocols, len(oshape))].multiply(f)
    return theta


def make_sampler(name: str, config: UniformConfig, summary: str,
                 note: str = "") -> DomainSampler:
    """A :class:`DomainSampler` applying ``config.rules`` (``note`` ends ``describe()``)."""
    rules = tuple(config.rules)

    def sample(key: Array, model: Any, num: int) -> Mapping[str, Array]:
        return sample_rules(rules, key, model, num)

    def describe() -> str:
        if not rules:
            return f"{name}: no randomization (nominal model)"
        lines = [f"{name}: per domain, independently:"]
        lines += [f"  {j + 1}. {r.describe()}" for j, r in enumerate(rules)]
        if note:
            lines.append(note)
        return "\n".join(lines)

    return DomainSampler(name=name, sample=sample, summary=summary, describe=describe)


@plugin(UniformConfig, summary="Declarative uniform randomization of model fields")
def uniform(config: UniformConfig) -> DomainSampler:
    """Declarative uniform randomization of model fields (a list of rules)."""
    return make_sampler("uniform", config, "declarative uniform randomization")


# ------------------------------------------------------------------ Push-T (Table III)
# geoms that touch something in ``pusht`` (the goal geoms are visual, contype 0)
PUSHT_CONTACT_GEOMS = ("floor", "stem", "bar", "pusher")

PUSHT_RULES: tuple[Rule, ...] = (
    # sliding friction of every contacting geom; a contact uses the larger of its two geoms'
    Rule(field="geom_friction", rows=PUSHT_CONTACT_GEOMS, cols=(0,), mode="set",
         low=0.5, high=1.5, per="row"),
    # contact time constant of every contacting geom; a contact uses the two geoms' mean
    Rule(field="geom_solref", rows=PUSHT_CONTACT_GEOMS, cols=(0,), mode="set",
         low=0.01, high=0.03, per="row"),
    # body masses, each body its own factor, inertia scaled along (fixed geometry)
    Rule(field="body_mass", mode="scale", low=0.8, high=1.2, per="row",
         also_scale=(Coupled(field="body_inertia"),)),
    # velocity-actuator gain kv per actuator: gainprm[0] = kv, biasprm[2] = -kv
    Rule(field="actuator_gainprm", cols=(0,), mode="scale", low=0.8, high=1.2, per="row",
         also_scale=(Coupled(field="actuator_biasprm", cols=(2,)),)),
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
PUSHT_FLOOR_RULES: tuple[Rule, ...] = (
    # sliding friction of each floor pair, both tangential directions equal; the
    # pusher-block pairs are frictionless (condim 1), their friction would have no effect
    Rule(field="pair_friction", rows=("bar_floor", "stem_floor"), cols=(0, 1), mode="set",
         low=0.5, high=1.5, per="row"),
    # contact time constant of every pair
    Rule(field="pair_solref", cols=(0,), mode="set", low=0.01, high=0.03, per="row"),
    PUSHT_RULES[2],
    PUSHT_RULES[3],
)

PUSHT_FLOOR_NOTE = (
    "Effective contact parameters: with explicit <pair>s MuJoCo/MJX use pair_friction and "
    "pair_solref as they are (no max/mix over geoms), so each floor pair's sliding friction "
    "is exactly U(0.5, 1.5), i.i.d. over the two pairs (bar, stem) and equal in both "
    "tangential directions; pusher-block pairs are frictionless (condim 1). Each pair's "
    "time constant is U(0.01, 0.03) i.i.d.; at timestep h MuJoCo uses max(tau, 2h). Each "
    "body (block, pusher) has its own mass factor, shared by its inertia; each servo its own "
    "kv factor, shared by biasprm[2] = -kv.")


class PushTSamplerConfig(UniformConfig):
    """The uniform sampler's schema with Table III rules for ``pusht`` as defaults."""

    rules: tuple[Rule, ...] = Field(PUSHT_RULES, description="randomization rules (Table III)")


class PushTFloorSamplerConfig(UniformConfig):
    """The uniform sampler's schema with Table III rules for ``pusht_floor`` as defaults."""

    rules: tuple[Rule, ...] = Field(PUSHT_FLOOR_RULES,
                                    description="randomization rules (Table III)")


@plugin(PushTSamplerConfig, summary="Push-T domain randomization of Table III")
def pusht(config: PushTSamplerConfig) -> DomainSampler:
    """Push-T domain randomization of Table III (friction, time constant, mass, kv)."""
    note = PUSHT_NOTE if config.rules == PUSHT_RULES else ""
    return make_sampler("pusht", config, "Push-T Table III: friction, solref, mass, kv", note)


@plugin(PushTFloorSamplerConfig,
        summary="Table III domain randomization for the pusht_floor variant")
def pusht_floor(config: PushTFloorSamplerConfig) -> DomainSampler:
    """Table III on ``pusht_floor``: floor-pair friction, pair time constants, mass, kv."""
    note = PUSHT_FLOOR_NOTE if config.rules == PUSHT_FLOOR_RULES else ""
    return make_sampler("pusht_floor", config,
                        "Push-T (floor variant) Table III: friction, solref, mass, kv", note)
