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

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict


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
