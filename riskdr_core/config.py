"""Run configuration: one closed-loop experiment, validated by pydantic.

A config file (TOML or YAML) mirrors :class:`RunConfig`::

    seed = 1
    [task]
    name = "pusht"
    [risk]
    name = "cvar"
    config = { alpha = 0.25, tail = "upper" }
    [algorithm]
    name = "predictive_sampling"
    config = { sigma = 0.4 }
    [planner]
    samples = 128
    horizon = 0.5
    [episode]
    domains = 16
    seconds = 7.0

Every field is documented in ``docs/reference/configuration.md`` (generated from these models).
Overrides use dotted paths: ``--set risk.config.alpha=0.1 --set episode.domains=8``.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from riskdr_core.errors import ConfigError


class _Model(BaseModel):
    """Unknown keys are errors; NaN / inf are rejected ("Input should be a finite number")."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class PluginRef(_Model):
    """A plugin by name and its own config (validated by the plugin's pydantic model)."""

    name: str = Field(description="registered plugin name (see `riskdr list-plugins`)")
    config: dict[str, Any] = Field(default_factory=dict,
                                   description="the plugin's own options")


class PlannerConfig(_Model):
    """Static planner sizes (Table I) and the risk aggregation mode."""

    samples: int = Field(128, ge=1, description="K: control tapes sampled per iteration")
    horizon: float = Field(0.5, gt=0, description="T: planning horizon in seconds")
    dt: float = Field(0.01, gt=0, description="planner model timestep in seconds")
    knots: int = Field(6, ge=1, description="n: spline knots over the horizon")
    interpolation: Literal["zero", "linear", "cubic"] = Field(
        "zero", description="spline type (zero-order hold, linear, natural cubic)")
    iterations: int = Field(1, ge=1, description="SPC iterations per replan")
    risk_mode: Literal["total", "per_step"] = Field(
        "total", description="apply the risk operator to per-domain totals (paper) or to "
                             "each time step's costs and sum (some implementations)")


class EpisodeConfig(_Model):
    """Closed-loop execution on the true model."""

    domains: int = Field(4, ge=0, description="R: randomized planner domains (0 = nominal)")
    seconds: float = Field(7.0, gt=0, description="simulated seconds per episode")
    exec_dt: float = Field(0.001, gt=0, description="true model timestep in seconds")
    replan_period: float = Field(0.02, gt=0, description="seconds between replans")


class RunConfig(_Model):
    """One experiment: task, domains, risk, algorithm, backend, sizes and seed."""

    task: PluginRef = Field(default_factory=lambda: PluginRef(name="pusht"),
                            description="riskdr.tasks plugin")
    sampler: PluginRef | None = Field(
        None, description="riskdr.samplers plugin (default: the task's default sampler)")
    risk: PluginRef = Field(default_factory=lambda: PluginRef(name="mean"),
                            description="riskdr.risk plugin")
    algorithm: PluginRef = Field(
        default_factory=lambda: PluginRef(name="predictive_sampling"),
        description="riskdr.spc plugin (predictive sampling's default σ is 0.4, Table I)")
    backend: PluginRef = Field(default_factory=lambda: PluginRef(name="mjx"),
                               description="riskdr.backends plugin")
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    episode: EpisodeConfig = Field(default_factory=EpisodeConfig)
    seed: int = Field(1, ge=1, description="trial seed (fixes initial state and true model)")


def read_file(path: str | Path) -> dict[str, Any]:
    """Parse a TOML or YAML file into a dict; errors name the file and the problem."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist or is not a file")
    text = p.read_text()
    try:
        if p.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        elif p.suffix.lower() in (".yaml", ".yml"):
            data = yaml.safe_load(text) or {}
        elif p.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            raise ConfigError(f"config file {str(p)!r}: unknown format {p.suffix!r} "
                              "(use .toml, .yaml, .yml or .json)")
    except (tomllib.TOMLDecodeError, yaml.YAMLError, json.JSONDecodeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"config file {str(p)!r} is malformed: {msg}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(p)!r} must hold a table/mapping at top level")
    return data


def parse_value(text: str) -> Any:
    """An override value: JSON/TOML-like literals (numbers, bools, lists), else a string."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``a.b.c=value`` overrides to nested dicts (copies ``data``)."""
    out = json.loads(json.dumps(data))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key.path=value")
        path, raw = item.split("=", 1)
        keys = [k for k in path.strip().split(".") if k]
        if not keys:
            raise ConfigError(f"override {item!r} has an empty key")
        node = out
        for k in keys[:-1]:
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {item!r}: {k!r} is not a table")
            node = nxt
        node[keys[-1]] = parse_value(raw.strip())
    return out


def format_errors(exc: ValidationError, where: str = "config") -> str:
    """One line naming each bad field, its value and what is allowed."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            parts.append(f"{loc}: unknown key")
        else:
            parts.append(f"{loc}={err.get('input')!r}: {err['msg']}")
    return f"invalid {where}: " + "; ".join(parts)


DEFAULT_PLUGINS = {"task": "pusht", "risk": "mean", "algorithm": "predictive_sampling",
                   "backend": "mjx"}


def fill_plugin_names(data: dict[str, Any]) -> dict[str, Any]:
    """Give plugin tables that set only ``config`` their default plugin name (copies)."""
    out = dict(data)
    for key, name in DEFAULT_PLUGINS.items():
        if isinstance(out.get(key), dict) and "name" not in out[key]:
            out[key] = {"name": name, **out[key]}
    return out


def validate_run(data: dict[str, Any]) -> RunConfig:
    """Validate a dict into a :class:`RunConfig` (raises :class:`ConfigError`)."""
    data = fill_plugin_names(data)
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_errors(exc, "run config")) from None
