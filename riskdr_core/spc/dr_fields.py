"""Model field introspection: float fields, object-name tables, row / col selections.

Works on ``mujoco.MjModel`` and ``mjx.Model`` alike (also while the model's arrays are
traced: only names, shapes and dtypes are read). Every problem raises
:class:`riskdr_core.ConfigError` with one line naming the rule (``rules[i]``), the key and
what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from riskdr_core.errors import ConfigError

# field-name prefix -> (name address array, object count attribute, object kind)
NAME_TABLES: dict[str, tuple[str, str, str]] = {
    "body_": ("name_bodyadr", "nbody", "body"),
    "jnt_": ("name_jntadr", "njnt", "joint"),
    "geom_": ("name_geomadr", "ngeom", "geom"),
    "site_": ("name_siteadr", "nsite", "site"),
    "cam_": ("name_camadr", "ncam", "camera"),
    "light_": ("name_lightadr", "nlight", "light"),
    "mesh_": ("name_meshadr", "nmesh", "mesh"),
    "hfield_": ("name_hfieldadr", "nhfield", "hfield"),
    "mat_": ("name_matadr", "nmat", "material"),
    "pair_": ("name_pairadr", "npair", "pair"),
    "eq_": ("name_eqadr", "neq", "equality"),
    "tendon_": ("name_tendonadr", "ntendon", "tendon"),
    "actuator_": ("name_actuatoradr", "nu", "actuator"),
    "sensor_": ("name_sensoradr", "nsensor", "sensor"),
}


def _field_names(model: Any) -> list[str]:
    if dataclasses.is_dataclass(model):
        return [f.name for f in dataclasses.fields(model)]
    return [n for n in dir(model) if not n.startswith("_")]


def _is_array(v: Any) -> bool:
    return isinstance(v, np.ndarray | jax.Array)


def float_fields(model: Any) -> list[str]:
    """Names of the model's float array fields (any rank)."""
    out = []
    for n in _field_names(model):
        try:
            v = getattr(model, n)
        except Exception:  # some MjModel properties raise on access
            continue
        if _is_array(v) and np.issubdtype(v.dtype, np.floating):
            out.append(n)
    return sorted(out)


def nominal_shape(model: Any, field: str, where: str) -> tuple[tuple[int, ...], Any]:
    """``(shape, dtype)`` of a 1-D or 2-D float field; ConfigError otherwise."""
    value = getattr(model, field, None) if not field.startswith("_") else None
    if not _is_array(value):
        close = difflib.get_close_matches(field, float_fields(model), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"{where}.field {field!r}: no such float field{hint}")
    if not np.issubdtype(value.dtype, np.floating):
        raise ConfigError(f"{where}.field {field!r} has dtype {value.dtype}: only float fields "
                          "can be randomized")
    shape = tuple(int(s) for s in value.shape)
    if len(shape) not in (1, 2):
        raise ConfigError(f"{where}.field {field!r} has shape {shape}: only 1-D and 2-D "
                          "fields can be randomized")
    return shape, value.dtype


def name_table(model: Any, field: str) -> tuple[str, dict[str, int]] | None:
    """``(object kind, {name: row})`` for the field's object type, or None."""
    for prefix, (adr_attr, count_attr, kind) in NAME_TABLES.items():
        if field.startswith(prefix):
            try:  # a MuJoCo model's name table (MjModel and mjx.Model alike)
                names = model.names
            except AttributeError:
                return None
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
            return kind, out
    return None


DOF_COUNT = {0: 6, 1: 3, 2: 1, 3: 1}
"""Degrees of freedom of each joint type (``mjtJoint``: free, ball, slide, hinge)."""


def dof_table(model: Any) -> tuple[str, dict[str, tuple[int, ...]]] | None:
    """``("joint", {joint name: its dof rows})`` for the ``dof_*`` fields: one row for a hinge
    or slide joint, three for a ball, six for a free joint (None: no name table)."""
    table = name_table(model, "jnt_")
    if table is None:
        return None
    adr, types = np.asarray(model.jnt_dofadr), np.asarray(model.jnt_type)
    return "joint", {name: tuple(range(int(adr[j]), int(adr[j]) + DOF_COUNT[int(types[j])]))
                     for name, j in table[1].items()}


def _row_names(model: Any, field: str) -> tuple[str, dict[str, tuple[int, ...]]] | None:
    if field.startswith("dof_"):
        return dof_table(model)
    table = name_table(model, field)
    return None if table is None else (table[0], {k: (v,) for k, v in table[1].items()})


def resolve_rows(model: Any, field: str, rows: Sequence[int | str] | None, n: int,
                 where: str) -> np.ndarray:
    """Row indices ``(nrow,)`` of ``rows`` (ints or object names) in a field of ``n`` rows.

    A name selects its object's row; for a ``dof_*`` field a joint's name selects its dofs'
    rows (:func:`dof_table`)."""
    if rows is None:
        return np.arange(n)
    table = None
    out = []
    for r in rows:
        if isinstance(r, str):
            if table is None:
                table = _row_names(model, field)
                if table is None:
                    prefixes = ", ".join(p + "*" for p in (*NAME_TABLES, "dof_"))
                    raise ConfigError(f"{where}.rows: rows of {field!r} cannot be given by "
                                      f"name (names work for {prefixes}); use indices")
            kind, names = table
            if r not in names:
                raise ConfigError(f"{where}.rows: no {kind} named {r!r}; known: "
                                  f"{', '.join(sorted(names)) or 'none'}")
            out.extend(names[r])
        else:
            if not -n <= r < n:
                raise ConfigError(f"{where}.rows: row {r} out of range for {field!r} with "
                                  f"{n} rows")
            out.append(r % n)
    if len(set(out)) != len(out):
        raise ConfigError(f"{where}.rows: repeated rows {list(rows)} of {field!r}")
    return np.asarray(out, dtype=np.int64)


def resolve_cols(field: str, cols: Sequence[int] | None, shape: tuple[int, ...],
                 where: str) -> np.ndarray:
    """Column indices ``(ncol,)`` of a 2-D field (empty for a 1-D field)."""
    if len(shape) == 1:
        if cols is not None:
            raise ConfigError(f"{where}.cols: {field!r} is 1-D (shape {shape}); cols must not "
                              "be given")
        return np.zeros(0, dtype=np.int64)
    n = shape[1]
    if cols is None:
        return np.arange(n)
    for c in cols:
        if not -n <= c < n:
            raise ConfigError(f"{where}.cols: col {c} out of range for {field!r} with {n} "
                              f"cols (0..{n - 1})")
    out = np.asarray([c % n for c in cols], dtype=np.int64)
    if len(set(out.tolist())) != len(out):
        raise ConfigError(f"{where}.cols: repeated cols {list(cols)} of {field!r}")
    return out
