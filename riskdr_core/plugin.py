"""How a plugin is declared: a build function plus the pydantic model of its config.

An entry point in one of riskdr's groups points at a :class:`Plugin`::

    class MyConfig(PluginConfig):
        alpha: float = Field(0.2, gt=0.0, le=1.0, description="tail fraction")

    @plugin(MyConfig, summary="My risk operator")
    def my_risk(config: MyConfig) -> RiskOperator:
        ...

and ``pyproject.toml`` registers it::

    [project.entry-points."riskdr.risk"]
    my = "pkg.mod:my_risk"
"""

from __future__ import annotations

import math
import numbers
import typing
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
from pydantic import BaseModel, ConfigDict, Field

from riskdr_core.errors import ConfigError
from riskdr_core.protocols import Params


class PluginConfig(BaseModel):
    """Base class of plugin configs: unknown keys are errors and floats must be finite."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


PATH_KEY = "path"
"""The ``json_schema_extra`` key that marks a config field as a file path
(:func:`path_field`)."""


def path_field(default: Any = None, *, description: str = "", **kwargs: Any) -> Any:
    """A pydantic ``Field`` holding a file path (a string, or a list of strings).

    A relative path in a run or study file is resolved against that file's folder, one
    given on the command line (``--set task.config.model=arm.xml``) against the current
    directory, before the plugin's config is validated; the results record the absolute
    path. Same as ``Field(default, json_schema_extra={"path": True})``::

        class Config(PluginConfig):
            model: str = path_field("arm.xml", description="the MJCF file")
    """
    return Field(default, description=description, json_schema_extra={PATH_KEY: True},
                 **kwargs)


def path_fields(model: type[BaseModel]) -> dict[str, type[BaseModel] | None]:
    """The path fields of a config model (:func:`path_field`), and the fields that hold a
    nested config model (field name -> that model) whose own path fields count too
    (field name -> None for a path field itself)."""
    out: dict[str, type[BaseModel] | None] = {}
    for name, info in model.model_fields.items():
        extra = info.json_schema_extra
        if isinstance(extra, dict) and extra.get(PATH_KEY) is True:
            out[name] = None
            continue
        args = [a for a in (*typing.get_args(info.annotation), info.annotation)
                if isinstance(a, type) and issubclass(a, BaseModel)]
        if args and args[0] is not model and path_fields(args[0]):
            out[name] = args[0]
    return out


class EmptyConfig(PluginConfig):
    """A plugin without options."""


@dataclass(frozen=True)
class Plugin:
    """An entry-point target: ``build(config)`` returns the protocol object."""

    build: Callable[[Any], Any]
    config: type[PluginConfig] = EmptyConfig
    summary: str = ""

    def __call__(self, **config: Any) -> Any:
        return self.build(self.config(**config))


def plugin(config: type[PluginConfig] = EmptyConfig, *, summary: str = ""
           ) -> Callable[[Callable[[Any], Any]], Plugin]:
    """Decorator turning ``build(config) -> object`` into a registrable :class:`Plugin`.

    The summary defaults to the first line of the build function's docstring.
    """

    def wrap(build: Callable[[Any], Any]) -> Plugin:
        text = summary or (build.__doc__ or "").strip().splitlines()[0:1]
        return Plugin(build=build, config=config,
                      summary=text if isinstance(text, str) else (text[0] if text else ""))

    return wrap


def config_params(config: PluginConfig, names: Iterable[str]) -> Params:
    """The float options ``names`` of ``config`` as a params dict of scalar arrays.

    ``{name: () array}`` in the order of ``names``, of dtype ``jnp.result_type(float)``
    (float32 unless x64 is on) as :func:`~riskdr_core.protocols.as_params` makes them. A
    plugin returns it as its ``params``: they are traced, so changing a value
    (``--set task.config.w_p=5``) never recompiles::

        params = rd.config_params(config, ("w_p", "w_v", "w_terminal"))

    Raises:
      ConfigError: a name that is not an option of ``config``, or whose value is not a
        finite number (names the option).
    """
    fields = type(config).model_fields
    picked: dict[str, float] = {}
    for name in names:
        if name not in fields:
            raise ConfigError(f"{type(config).__name__} has no option {name!r} to make a "
                              f"param of; options: {', '.join(fields) or 'none'}")
        value = getattr(config, name)
        if (isinstance(value, bool) or not isinstance(value, numbers.Real)
                or not math.isfinite(value)):
            raise ConfigError(f"{type(config).__name__}.{name}={value!r} cannot be a param: "
                              "params are finite numbers")
        picked[name] = value
    dtype = jnp.result_type(float)
    return {name: jnp.asarray(value, dtype=dtype) for name, value in picked.items()}
