"""File paths in plugin configs: relative to the run or study file that holds them.

A plugin declares which of its config fields are file paths
(:func:`riskdr_core.path_field`, i.e. ``json_schema_extra={"path": True}``). Before a run
or study config is validated, :func:`resolve_paths` makes the relative ones absolute:

* values from a run or study file (the plugin tables ``[task.config]``, ``[sampler.config]``,
  ..., and the values of the file's grid axes) against that file's folder;
* values given on the command line (``--set task.config.model=arm.xml``, a ``--set
  study.grid...`` axis) against the current directory.

So ``riskdr study /any/where/study.toml`` works from any directory, and the resolved config
a run or study records holds the absolute path that was used. Fields that are no path of the
plugin a table names, plugins that cannot be imported (the later resolution step names
them) and absolute paths are left as they are; so are configs of plugins that declare no
path field, whose results keep their config hashes.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from riskdr_core import registry
from riskdr_core.errors import RiskdrError
from riskdr_core.experiment.config import PLUGIN_GROUPS, RunConfig
from riskdr_core.plugin import path_fields
from riskdr_core.validation import parse_plugin_spec


def _absolute(value: Any, base: Path) -> Any:
    """``value`` (a path string, or a list of them) with relative paths made absolute
    against ``base`` (``~`` expanded); anything else unchanged."""
    if isinstance(value, list | tuple):
        return [_absolute(v, base) for v in value]
    if not isinstance(value, str) or not value:
        return value
    p = Path(value).expanduser()
    return value if p.is_absolute() and str(p) == value else str((base / p).resolve())


Models = dict[tuple[str, str], type[BaseModel] | None]
"""Config models looked up during one :func:`resolve_paths` call, by (field, plugin name)."""


def _config_model(field: str, name: Any, models: Models) -> type[BaseModel] | None:
    """The config model of the plugin ``name`` of the config field ``field`` (None: no
    such plugin here, or it fails to import: the resolution step names it later)."""
    if not isinstance(name, str):
        return None
    key = (field, name)
    if key not in models:
        try:
            models[key] = registry.config_model(PLUGIN_GROUPS[field], name)
        except Exception:  # not installed, or its import breaks: resolve() names it
            models[key] = None
    return models[key]


def _has_text(value: Any) -> bool:
    """Whether a config value holds a string anywhere (only strings can be paths)."""
    if isinstance(value, str):
        return True
    if isinstance(value, dict):
        return any(_has_text(v) for v in value.values())
    return isinstance(value, list | tuple) and any(_has_text(v) for v in value)


def _resolve_config(config: Any, model: type[BaseModel] | None, base: Path) -> Any:
    """A plugin's config table with the path fields of ``model`` resolved."""
    if model is None or not isinstance(config, dict):
        return config
    out = dict(config)
    for key, nested in path_fields(model).items():
        if key not in out:
            continue
        out[key] = (_absolute(out[key], base) if nested is None
                    else _resolve_config(out[key], nested, base))
    return out


def _name(data: Mapping[str, Any], field: str) -> Any:
    """The plugin name a config gives the field (its default when the table has none)."""
    ref = data.get(field)
    if isinstance(ref, dict) and "name" in ref:
        return ref["name"]
    if field == "sampler":  # the task's default sampler: unknown before the task loads
        return None
    default = RunConfig.model_fields[field].get_default(call_default_factory=True)
    return default.name if default is not None else None


def _grid_axis(path: str, values: Any, names: Mapping[str, list[Any]], base: Path,
               models: Models) -> Any:
    """A grid axis's values with their paths resolved: a whole plugin (``task``), its
    config (``task.config``) or a key inside it (``task.config.model``)."""
    if not isinstance(values, list):
        return values
    field, _, rest = path.partition(".")
    if field not in PLUGIN_GROUPS:
        return values
    if not rest:  # whole plugin specs: each names its own plugin
        out = []
        for v in values:
            try:
                spec = parse_plugin_spec(v, f"study.grid.{path!r}")
            except RiskdrError:
                out.append(v)  # refused, naming the axis, when the grid is expanded
                continue
            config = _resolve_config(spec["config"], _config_model(field, spec["name"], models),
                                     base)
            out.append(v if config == spec["config"] else {**spec, "config": config})
        return out
    keys = rest.split(".")
    if keys[0] != "config":
        return values
    for name in names.get(field, []):
        model = _config_model(field, name, models)
        if model is None:
            continue
        if len(keys) == 1:
            values = [_resolve_config(v, model, base) for v in values]
            continue
        *inner, last = keys[1:]
        for key in inner:  # a key of a nested config model
            model = path_fields(model).get(key) if model is not None else None
        if model is not None and path_fields(model).get(last, False) is None:
            values = [_absolute(v, base) for v in values]
    return values


def _candidate_names(data: Mapping[str, Any]) -> dict[str, list[Any]]:
    """Field -> the plugin names its config tables may apply to: the grid's ``<field>.name``
    axis values, else the base config's name."""
    grid = _grid(data)
    out: dict[str, list[Any]] = {}
    for field in PLUGIN_GROUPS:
        axis = grid.get(f"{field}.name")
        out[field] = list(axis) if isinstance(axis, list) else [_name(data, field)]
    return out


def _grid(data: Mapping[str, Any]) -> dict[str, Any]:
    study = data.get("study")
    grid = study.get("grid") if isinstance(study, dict) else None
    return grid if isinstance(grid, dict) else {}


def resolve_paths(data: dict[str, Any], base: str | Path, *,
                  names_from: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A copy of a run or study config (a dict, before validation) whose relative paths in
    plugin path fields are absolute against ``base``.

    Args:
      data: the config as read (the plugin tables, and a study's ``[study.grid]``).
      base: the folder relative paths are taken from (a file's folder, or the current
        directory for command-line values).
      names_from: the config whose plugin names decide which fields are paths (default:
        ``data``; a file's values are resolved with the names its overrides end up with).
    """
    base = Path(base).expanduser().resolve()
    out = json.loads(json.dumps(data))
    src = names_from if names_from is not None else out
    models: Models = {}
    for field in PLUGIN_GROUPS:
        ref = out.get(field)
        if isinstance(ref, dict) and isinstance(ref.get("config"), dict) and _has_text(
                ref["config"]):
            model = _config_model(field, _name(src, field), models)
            ref["config"] = _resolve_config(ref["config"], model, base)
    grid = _grid(out)
    names = _candidate_names(src)
    for path in list(grid):
        if _has_text(grid[path]):
            grid[path] = _grid_axis(path, grid[path], names, base, models)
    return out


__all__ = ["resolve_paths"]
