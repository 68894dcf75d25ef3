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
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
from pydantic import BaseModel, ConfigDict

from riskdr_core.errors import ConfigError
from riskdr_core.protocols import Params


class PluginConfig(BaseModel):
    """Base class of plugin configs: unknown keys are errors and floats must be finite."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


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
