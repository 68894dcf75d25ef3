"""Config files (TOML, YAML, JSON) read into a dict, bounded and strict, with errors that
name the file (:func:`read_file`; re-exported by :mod:`riskdr_core.validation`).

Bounds: the size (:data:`MAX_FILE_BYTES`), YAML aliases (:data:`MAX_YAML_ALIASES`, and
:data:`MAX_YAML_NODES` values after expansion) and how deep values nest
(:data:`MAX_DEPTH`). A table that gives a key twice is refused in every format (TOML's
own rule; PyYAML and ``json`` would keep the last one silently).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import yaml

from riskdr_core.errors import ConfigError
from riskdr_core.user_paths import path_kind

MAX_FILE_BYTES = 1 << 20
"""Largest config / study file read (1 MiB): config files are small; bigger is a mistake."""

MAX_YAML_ALIASES = 100
"""Most YAML aliases (``*name``) one file may use."""

MAX_YAML_NODES = 100_000
"""Most values a YAML document may expand to through its aliases ("billion laughs")."""

MAX_DEPTH = 64
"""Most levels a config value (a file's tables, a ``--set`` value) may nest lists and
tables (riskdr's own configs nest fewer than 10)."""


class BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader with a cap on aliases (``*a``): no exponential expansion."""

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._aliases = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_YAML_ALIASES:
                raise yaml.YAMLError(f"more than {MAX_YAML_ALIASES} aliases (*name): "
                                     "refusing to expand (a YAML alias bomb?)")
        return super().compose_node(parent, index)

    def construct_document(self, node: Any) -> Any:
        size: dict[int, int] = {}

        def expanded(n: Any) -> int:  # nodes after alias expansion, memoized: linear time
            if id(n) not in size:
                size[id(n)] = 1  # a cycle counts once
                kids = n.value if isinstance(n, yaml.SequenceNode) else (
                    [x for kv in n.value for x in kv] if isinstance(n, yaml.MappingNode)
                    else [])
                size[id(n)] = 1 + sum(expanded(k) for k in kids)
            return size[id(n)]

        if expanded(node) > MAX_YAML_NODES:
            raise yaml.YAMLError(f"the document expands to more than {MAX_YAML_NODES} values "
                                 "through its aliases (*name): refusing (a YAML alias bomb?)")
        return super().construct_document(node)


    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):  # a key given twice is refused, as TOML does
            seen: set[Any] = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # `<<: *base` merges on purpose
                key = self.construct_object(key_node, deep=deep)
                try:
                    duplicate = key in seen
                    seen.add(key)
                except TypeError:  # an unhashable key: PyYAML's own error follows
                    continue
                if duplicate:
                    raise DuplicateKeyError(
                        None, None, f"duplicate key {key!r}", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A YAML mapping that gives one key twice."""


def _yaml_load(text: str) -> Any:
    return yaml.load(text, Loader=BoundedLoader)  # a SafeLoader subclass


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``json.loads``' ``object_pairs_hook``: a key given twice is refused, as TOML does."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise DuplicateKeyError(None, None, f"duplicate key {k!r}", None)
        out[k] = v
    return out


def nesting_depth(value: Any) -> int:
    """How many levels ``value`` nests lists and dicts (0 for a scalar); iterative, so a
    value nested deeper than Python's recursion limit is measured too."""
    depth, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict | list | tuple):
            depth = max(depth, d + 1)
            stack.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return depth


def read_file(path: str | Path) -> dict[str, Any]:
    """Parse a TOML, YAML or JSON file into a dict; errors name the file and the problem.

    The file must be UTF-8 (a leading byte-order mark is ignored) and at most
    :data:`MAX_FILE_BYTES`; YAML files may use at most :data:`MAX_YAML_ALIASES` aliases and
    expand to at most :data:`MAX_YAML_NODES` values. A table may not give a key twice (in
    any format) and values nest at most :data:`MAX_DEPTH` levels.
    """
    p = Path(path)
    if path_kind(p, "config file") != "file":
        raise ConfigError(f"config file {str(p)!r} does not exist or is not a file")
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(f"config file {str(p)!r} is {size} bytes; config files are "
                              f"limited to {MAX_FILE_BYTES} bytes")
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"config file {str(p)!r} cannot be read: "
                          f"{exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not UTF-8 text (byte {exc.start}: "
                          f"{raw[exc.start:exc.start + 1]!r}); save it as UTF-8") from None
    suffix = p.suffix.lower()
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix in (".yaml", ".yml"):
            data = _yaml_load(text)
            data = {} if data is None else data
        elif suffix == ".json":
            data = json.loads(text, object_pairs_hook=_unique_pairs)
        else:
            raise ConfigError(f"config file {str(p)!r}: unknown format {p.suffix!r} "
                              "(use .toml, .yaml, .yml or .json)")
    except (tomllib.TOMLDecodeError, yaml.YAMLError, json.JSONDecodeError,
            RecursionError) as exc:
        msg = " ".join(str(exc).split()) if str(exc) else type(exc).__name__
        if isinstance(exc, DuplicateKeyError):  # the key and where, without PyYAML's excerpt
            mark = exc.problem_mark
            msg = f"{exc.problem}" + (f" (line {mark.line + 1})" if mark is not None else "")
        if isinstance(exc, RecursionError):
            msg = f"it nests its values more than {MAX_DEPTH} levels deep"
        raise ConfigError(f"config file {str(p)!r} is malformed: {msg}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(p)!r} must hold a table/mapping at top level")
    if nesting_depth(data) > MAX_DEPTH:
        raise ConfigError(f"config file {str(p)!r} is malformed: it nests its values more "
                          f"than {MAX_DEPTH} levels deep")
    try:  # dates, sets, ... are no config values: fail here, not deep in a JSON dump
        json.dumps(data)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"config file {str(p)!r} holds a value that is not a number, "
                          f"string, bool, list or table: {exc}") from None
    return data
