"""User input before the models: config files, ``--set`` overrides, plugin specs and the
one-line error of a pydantic validation.

The base layer's share of configuration (the registry needs :func:`format_errors`, the
planner and episode layers the strict :class:`StrictModel`); the run and study models
themselves live in :mod:`riskdr_core.experiment.config`.

* :func:`read_file` (from :mod:`riskdr_core.config_files`): a TOML, YAML or JSON file
  into a dict (bounded size, YAML aliases capped, no key given twice), errors naming the
  file;
* :func:`parse_value` / :func:`apply_overrides`: ``a.b.c=value`` overrides;
* :func:`parse_plugin_spec`: ``"cvar"``, ``"cvar:alpha=0.2,tail=lower"`` or ``{name, config}``;
* :func:`format_errors`: a :class:`pydantic.ValidationError` as one line naming each bad
  field, its value and what is allowed;
* :func:`check_port`: a TCP port number in range.
"""

from __future__ import annotations

import difflib
import json
import re
import typing
from collections.abc import Collection, Mapping
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from riskdr_core.config_files import MAX_DEPTH, BoundedLoader, DuplicateKeyError, nesting_depth

# the files' half of user input, in riskdr_core.config_files, imported from here too
from riskdr_core.config_files import MAX_FILE_BYTES as MAX_FILE_BYTES
from riskdr_core.config_files import MAX_YAML_ALIASES as MAX_YAML_ALIASES
from riskdr_core.config_files import MAX_YAML_NODES as MAX_YAML_NODES
from riskdr_core.config_files import read_file as read_file
from riskdr_core.errors import ConfigError


class StrictModel(BaseModel):
    """Unknown keys are errors; NaN / inf are rejected ("Input should be a finite number").

    Numbers are strict: ``true`` / ``false`` are not numbers and strings are not parsed
    (``samples = "8"`` is refused); an integer is accepted where a float is expected.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False,
                              strict=True)


class PluginRef(StrictModel):
    """A plugin by name and its own config (validated by the plugin's pydantic model)."""

    name: str = Field(description="registered plugin name (see `riskdr list-plugins`)")
    config: dict[str, Any] = Field(default_factory=dict,
                                   description="the plugin's own options")


# ------------------------------------------------------------------ values and overrides
_INLINE_KEY = re.compile(r"([{,]\s*)([A-Za-z_][\w.-]*)\s*=\s*")
_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def parse_value(text: str, where: str = "value") -> Any:
    """An override value: a number, bool, list, inline table or else a string.

    Lists and tables use YAML flow syntax (``[mean, max]``, ``{alpha: 0.2}``) or TOML inline
    tables (``{alpha = 0.2, tail = "lower"}``); ``1e12`` is a float; ``null`` is None.

    Raises:
      ConfigError: a table that gives a key twice, or a value nested more than
        :data:`MAX_DEPTH` levels (``where`` names it: ``--set planner.samples``).
    """
    text = text.strip()
    if text.lower().lstrip("+-") in ("nan", "inf", "infinity"):
        return float(text)  # refused later as "not a finite number", naming the field
    if _FLOAT.fullmatch(text) and any(c in text for c in ".eE"):
        return float(text)
    if "{" in text and "=" in text:  # TOML inline table: {key = value, ...}
        text = _toml_keys_to_yaml(text)
    too_deep = ConfigError(f"{where}: the value nests lists or tables more than "
                           f"{MAX_DEPTH} levels deep")
    try:
        value = yaml.load(text, Loader=BoundedLoader)
    except DuplicateKeyError as exc:
        raise ConfigError(f"{where}: {exc.problem} in {_short(text)!r}") from None
    except RecursionError:  # far deeper than MAX_DEPTH
        raise too_deep from None
    except yaml.YAMLError:
        return text
    if nesting_depth(value) > MAX_DEPTH:
        raise too_deep
    try:
        json.dumps(value)
    except (TypeError, ValueError):  # a YAML date or the like: keep the text
        return text
    return value


_QUOTED = re.compile(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'')


def _toml_keys_to_yaml(text: str) -> str:
    """``{key = value}`` -> ``{key: value}``, outside quoted strings only (a grid of plugin
    specs, ``{"risk": ["cvar:alpha=0.5,tail=upper"]}``, keeps its strings)."""
    out, end = [], 0
    for m in _QUOTED.finditer(text):
        out.append(_INLINE_KEY.sub(lambda k: f"{k.group(1)}{k.group(2)}: ",
                                   text[end:m.start()]))
        out.append(m.group(0))
        end = m.end()
    out.append(_INLINE_KEY.sub(lambda k: f"{k.group(1)}{k.group(2)}: ", text[end:]))
    return "".join(out)


def _short(text: str) -> str:
    """``text``, or its first 60 characters and its length when it is over 80."""
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"


def parse_plugin_spec(value: Any, where: str = "plugin") -> dict[str, Any]:
    """``"cvar"``, ``"cvar:alpha=0.2,tail=lower"`` or ``{name, config}`` -> ``{name, config}``.

    The one plugin syntax of every command: ``run --risk``, ``--set risk=...``, grid axes,
    ``study.executor`` and ``landscape --risk``.
    """
    if isinstance(value, dict):
        try:
            ref = PluginRef.model_validate(value)
        except ValidationError as exc:
            raise ConfigError(format_errors(exc, where, PluginRef)) from None
        return ref.model_dump()
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where}: {value!r} is not a plugin spec (use a name, "
                          "'name:key=value,...' or a table {name = ..., config = {...}})")
    name, _, rest = value.partition(":")
    config: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        if "=" not in item:
            raise ConfigError(f"{where}: option {item!r} of {value!r} must look like key=value")
        k, v = item.split("=", 1)
        config[k.strip()] = parse_value(v.strip(), f"{where}: option {k.strip()!r}")
    if not name.strip():
        raise ConfigError(f"{where}: {value!r} has no plugin name before ':'")
    return {"name": name.strip(), "config": config}


def format_plugin_spec(spec: dict[str, Any]) -> str:
    """``{name: cvar, config: {alpha: 0.2}}`` -> ``cvar:alpha=0.2``."""
    opts = ",".join(f"{k}={v}" for k, v in sorted(spec.get("config", {}).items()))
    return spec["name"] + (f":{opts}" if opts else "")


def apply_overrides(data: dict[str, Any], overrides: list[str],
                    plugin_fields: Collection[str] = ()) -> dict[str, Any]:
    """Apply ``a.b.c=value`` overrides to nested dicts (copies ``data``).

    A top-level key of ``plugin_fields`` set to a string (``risk=cvar:alpha=0.2``,
    ``backend=mjx``) takes the plugin syntax of :func:`parse_plugin_spec`: the plugin with
    those options and its defaults for the rest.
    """
    out = json.loads(json.dumps(data))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key.path=value")
        path, raw = item.split("=", 1)
        keys = [k for k in path.strip().split(".") if k]
        if not keys:
            raise ConfigError(f"override {item!r} has an empty key")
        if len(keys) > MAX_DEPTH:
            raise ConfigError(f"--set {_short(path.strip())}: a key path of more than "
                              f"{MAX_DEPTH} parts")
        node = out
        for k in keys[:-1]:
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {item!r}: {k!r} is not a table")
            node = nxt
        value = parse_value(raw.strip(), f"--set {_short(path.strip())}")
        if len(keys) == 1 and keys[0] in plugin_fields and isinstance(value, str):
            value = parse_plugin_spec(value, f"--set {keys[0]}")  # risk=cvar:alpha=0.2
        node[keys[-1]] = value
    return out


# ------------------------------------------------------------------------------ errors
def _fields_at(model: type | None, loc: tuple[Any, ...]) -> list[str] | None:
    """The field names of the pydantic model that holds ``loc``'s last key (None if the path
    leaves the typed models, e.g. into a plugin's free-form ``config`` table)."""
    for part in loc[:-1]:
        if typing.get_origin(model) in (list, tuple, dict):  # an item (by index or name)
            items = [a for a in typing.get_args(model) if a is not Ellipsis]
            items = items[1:] if typing.get_origin(model) is dict else items
            model = items[0] if len(set(items)) == 1 else None
            continue
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return None
        field = model.model_fields.get(str(part))
        if field is None:
            return None
        ann = field.annotation
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        model = ann if isinstance(ann, type) else (args[0] if len(args) == 1 else None)
    if isinstance(model, type) and issubclass(model, BaseModel):
        return list(model.model_fields)
    return None


def _unknown_key(loc: tuple[Any, ...], model: type | None) -> str:
    """``"planner.sample: unknown key (did you mean 'samples'? allowed: ...)"``."""
    text = ".".join(str(p) for p in loc)
    allowed = _fields_at(model, loc) if loc else None
    if not allowed:
        return f"{text}: unknown key"
    close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f"{text}: unknown key ({hint}allowed: {', '.join(allowed)})"


# pydantic's tags of a union's scalar branches (a literal's tag is "literal[...]")
_BRANCH_TAGS = frozenset({"bool", "int", "float", "str", "none"})


def _should_be(msg: str) -> str:
    """``"Input should be a valid boolean, unable to interpret input"`` -> ``"a valid
    boolean"``."""
    return msg.removeprefix("Input should be ").split(", unable to")[0]


def _merge_union_branches(errors: list[Any]) -> list[Any]:
    """A value that fails every branch of a union (``bool | Literal["auto"]``) gives one
    error per branch, located at ``field.<branch tag>``: merge them into one at ``field``
    ("Input should be a valid boolean or 'auto'")."""
    out: list[Any] = []
    for err in errors:
        prev = out[-1] if out else None
        loc, msg = tuple(err["loc"]), str(err["msg"])
        if (prev is not None and prev.get("union") and len(loc) > 1
                and tuple(prev["loc"]) == loc[:-1] and prev["input"] is err.get("input")
                and msg.startswith("Input should be ")):
            prev["msg"] += " or " + _should_be(msg)
            continue
        nxt = {**err, "loc": loc}
        tag = loc[-1] if len(loc) > 1 else None
        if (isinstance(tag, str) and msg.startswith("Input should be ")
                and (tag in _BRANCH_TAGS or tag.startswith("literal["))):
            nxt = {**err, "loc": loc[:-1], "msg": "Input should be " + _should_be(msg),
                   "union": True}
        out.append(nxt)
    return out


def format_errors(exc: ValidationError, where: str = "config",
                  model: type | None = None) -> str:
    """One line naming each bad field, its value and what is allowed (``model``, the pydantic
    model validated, lets an unknown key list the allowed ones)."""
    parts = []
    for err in _merge_union_branches(exc.errors()):
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            parts.append(_unknown_key(tuple(err["loc"]), model))
        elif err["type"] == "value_error":  # a model check: its message names the fields
            msg = str(err["msg"]).removeprefix("Value error, ")
            parts.append(f"{loc}: {msg}" if err["loc"] else msg)
        else:
            parts.append(f"{loc}={err.get('input')!r}: {err['msg']}")
    return f"invalid {where}: " + "; ".join(parts)


def check_spec(spec: Any, model: type[BaseModel], keys: Mapping[str, str], where: str) -> None:
    """Check a static spec made by hand against the pydantic ``model`` of its config table
    (the one set of rules): ``keys`` maps each spec attribute to its config key.

    Raises:
      ValueError: one line naming the field (by its config key) and the rule.
    """
    try:
        model.model_validate({k: getattr(spec, a) for a, k in keys.items()}, strict=False)
    except ValidationError as exc:
        raise ValueError(format_errors(exc, where, model)) from None


def check_port(port: int) -> None:
    """Refuse a TCP port outside 0-65535 (0 picks a free one), in one line: the servers
    would take it modulo 65536 (gRPC) or fail with a traceback (viser)."""
    if not 0 <= int(port) <= 65535:
        raise ConfigError(f"--port {port}: a port is 0-65535 (0 picks a free one)")
