"""The rules engine: rules applied in order to a running copy of the model fields.

``sample_rules(rules, key, model, num)`` is pure and jittable: the rules and the model's
names and shapes are static; only the key (and the model's nominal values) are traced.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.errors import ConfigError
from riskdr_core.spc.dr_fields import nominal_shape, resolve_cols, resolve_rows
from riskdr_core.spc.dr_rules import Rule

Array = jax.Array


def draw(rule: Rule, key: jax.Array, shape: tuple[int, ...], dtype: jnp.dtype) -> jax.Array:
    """Samples of ``rule.dist`` with ``shape`` and ``dtype``.

    * ``uniform``: ``U(low, high)`` (``low == high`` gives exactly ``low``);
    * ``loguniform``: ``exp U(log low, log high)``, clipped to ``[low, high]`` against
      rounding, so every draw lies in ``[low, high]``;
    * ``normal``: ``mean + std * N(0, 1)``, clipped to ``clip`` when given.
    """
    if rule.dist == "uniform":
        return jax.random.uniform(key, shape, dtype=dtype, minval=rule.low, maxval=rule.high)
    if rule.dist == "loguniform":
        u = jax.random.uniform(key, shape, dtype=dtype, minval=math.log(rule.low),
                               maxval=math.log(rule.high))
        return jnp.clip(jnp.exp(u), jnp.asarray(rule.low, dtype), jnp.asarray(rule.high, dtype))
    x = rule.mean + rule.std * jax.random.normal(key, shape, dtype=dtype)
    if rule.clip is not None:
        x = jnp.clip(x, rule.clip[0], rule.clip[1])
    return x.astype(dtype)


def _index(rows: np.ndarray, cols: np.ndarray, ndim: int) -> tuple:
    # (domain, row[, col]) advanced index selecting the rows x cols block
    if ndim == 1:
        return (slice(None), rows)
    return (slice(None), rows[:, None], cols[None, :])


def _row_factor(rule: Rule, u: Array, before: Array, after: Array, num: int, nrow: int,
                where: str) -> Array:
    """The per-row factor ``(num, nrow)`` coupled fields are scaled by.

    ``scale``: the drawn factor itself; ``set`` / ``add``: ``after / before`` of the rule's
    single selected entry per row (1 where ``before`` is 0, so coupled entries stay).
    """
    if rule.mode == "scale":
        if rule.per == "field":
            return jnp.broadcast_to(u.reshape(num, -1)[:, :1], (num, nrow))
        return jnp.broadcast_to(u.reshape(num, nrow), (num, nrow))
    b, a = before.reshape(num, nrow), after.reshape(num, nrow)
    safe = jnp.where(b == 0, jnp.ones_like(b), b)
    return jnp.where(b == 0, jnp.ones_like(b), a / safe)


def sample_rules(rules: Sequence[Rule], key: Array, model: Any, num: int, *,
                 label: str = "rules", start: Mapping[str, Array] | None = None
                 ) -> dict[str, Array]:
    """Apply ``rules`` to ``model``'s nominal fields for ``num`` domains (jittable).

    Rule ``i`` draws with ``jax.random.fold_in(key, i)``. Returns ``{field: (num, *shape)}``
    for exactly the fields a rule or its ``also_scale`` touches. ``start``: values
    ``{field: (num, *shape)}`` the rules apply to instead of the nominal ones (e.g. a drawn
    true model, :mod:`riskdr_core.spc.mismatch`).

    Raises:
      ConfigError: a field, row, col or coupling that the model does not have (one line
        naming ``<label>[i]``, the key and what is allowed).
    """
    num = int(num)
    theta: dict[str, Array] = {}

    def current(field: str, where: str) -> tuple[Array, tuple[int, ...]]:
        shape, _ = nominal_shape(model, field, where)
        if field not in theta:
            base = jnp.asarray(start[field] if start is not None and field in start
                               else getattr(model, field))
            theta[field] = jnp.broadcast_to(base, (num, *shape))
        return theta[field], shape

    for i, rule in enumerate(rules):
        where = f"{label}[{i}]"
        k = jax.random.fold_in(key, i)
        value, shape = current(rule.field, where)
        rows = resolve_rows(model, rule.field, rule.rows, shape[0], where)
        cols = resolve_cols(rule.field, rule.cols, shape, where)
        ndim = len(shape)
        nrow, ncol = len(rows), (len(cols) if ndim == 2 else 1)
        if rule.also_scale and ndim == 2 and ncol > 1 and (
                rule.mode != "scale" or rule.per == "element"):
            need = ("one col" if rule.mode != "scale"
                    else "per = 'row' or 'field', or a single col")
            raise ConfigError(f"{where}.also_scale: needs one factor per row of "
                              f"{rule.field!r} ({need}); the rule selects {ncol} cols with "
                              f"mode {rule.mode!r}, per {rule.per!r}")
        draw_shape = {"element": (num, nrow, ncol), "row": (num, nrow, 1),
                      "field": (num, 1, 1)}[rule.per]
        if ndim == 1:
            draw_shape = draw_shape[:2]
        u = draw(rule, k, draw_shape, value.dtype)
        block = jnp.broadcast_to(u, (num, nrow, ncol)[: ndim + 1])
        idx = _index(rows, cols, ndim)
        if rule.mode == "set":
            new = value.at[idx].set(block)
        elif rule.mode == "scale":
            new = value.at[idx].multiply(block)
        else:
            new = value.at[idx].add(block)
        theta[rule.field] = new
        if not rule.also_scale:
            continue
        factor = _row_factor(rule, u, value[idx], new[idx], num, nrow, where)
        for j, c in enumerate(rule.also_scale):
            cwhere = f"{where}.also_scale[{j}]"
            other, oshape = current(c.field, cwhere)
            if oshape[0] != shape[0]:
                raise ConfigError(f"{cwhere}.field {c.field!r} has {oshape[0]} rows, "
                                  f"{rule.field!r} has {shape[0]}: coupled fields need the "
                                  "same rows")
            ocols = resolve_cols(c.field, c.cols, oshape, cwhere)
            f = factor.astype(other.dtype)
            if len(oshape) == 2:
                f = jnp.broadcast_to(f[:, :, None], (num, nrow, len(ocols)))
            theta[c.field] = other.at[_index(rows, ocols, len(oshape))].multiply(f)
    return theta
