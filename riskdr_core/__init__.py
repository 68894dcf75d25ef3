"""riskdr: risk-aware domain randomization for sampling-based predictive control.

Public API::

    import riskdr_core as rd
    op = rd.load("risk", "cvar", alpha=0.2)   # op(costs (K, R)) -> (K,)
    rd.available("risk")                      # names, distributions, versions
"""

from importlib.metadata import PackageNotFoundError, version

from riskdr_core.errors import ConfigError, PluginLoadError, PluginNotFoundError, RiskdrError
from riskdr_core.plugin import EmptyConfig, Plugin, PluginConfig, plugin
from riskdr_core.protocols import (
    Backend,
    DomainSampler,
    Executor,
    RiskOperator,
    SPCAlgorithm,
    SPCInfo,
    SPCState,
    Task,
    UpdateWeight,
)
from riskdr_core.registry import available, inspect_plugins, load, names

try:
    __version__ = version("riskdr")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

_LAZY = {"run_study": "riskdr_core.study", "load_results": "riskdr_core.study",
         "StudyResults": "riskdr_core.study", "landscape": "riskdr_core.landscape",
         "WorkUnit": "riskdr_core.study.executor", "CellResult": "riskdr_core.study.executor",
         "run_unit": "riskdr_core.study.executor"}


def __getattr__(name: str):  # lazy: keep `import riskdr_core` (and the CLI) light
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'riskdr_core' has no attribute {name!r}")


__all__ = [
    "Backend",
    "CellResult",
    "ConfigError",
    "DomainSampler",
    "EmptyConfig",
    "Executor",
    "Plugin",
    "PluginConfig",
    "PluginLoadError",
    "PluginNotFoundError",
    "RiskOperator",
    "RiskdrError",
    "SPCAlgorithm",
    "SPCInfo",
    "SPCState",
    "StudyResults",
    "Task",
    "UpdateWeight",
    "WorkUnit",
    "__version__",
    "available",
    "inspect_plugins",
    "landscape",
    "load",
    "load_results",
    "names",
    "plugin",
    "run_study",
    "run_unit",
]
