"""riskdr: risk-aware domain randomization for sampling-based predictive control.

Public API::

    import riskdr_core as rd
    op = rd.load("risk", "cvar", alpha=0.2)   # op(costs (K, R)) -> (K,)
    rd.available("risk")                      # names, distributions, versions

Everything a plugin needs is exported here (heavier parts are imported on first use):
the plugin records and protocols, ``Params`` / ``PRNGKey`` / :func:`as_params`, the rollout
contract (:class:`Rollout`, :func:`costs_from_states`, :func:`full_state`), randomized
domains (:func:`batch_model`, :func:`apply_theta`), the SPC building blocks
(:func:`make_weighted`, :func:`masked_scores`, :func:`ranks`), episodes
(:func:`build_episode`), helpers for task authors (:class:`CameraPreset`, :func:`package_model`,
:func:`check_joints`, :func:`control_limits`, :func:`config_params`, :func:`path_field`,
:func:`wrap_angle`, :func:`goal_region`, :func:`rules_sampler`; the rules engine :class:`Rule`,
:class:`Coupled`, :func:`sample_rules`) and the study statistics
(:func:`bootstrap_ci`, :func:`paired_difference`). Plugins import nothing else of ``riskdr_core``.
"""

from importlib.metadata import PackageNotFoundError, version

from riskdr_core.camera import CameraPreset
from riskdr_core.errors import ConfigError, PluginLoadError, PluginNotFoundError, RiskdrError
from riskdr_core.observers import Observer
from riskdr_core.plugin import (
    EmptyConfig,
    Plugin,
    PluginConfig,
    config_params,
    path_field,
    plugin,
)
from riskdr_core.protocols import (
    Backend,
    DomainSampler,
    ErrorSpec,
    Executor,
    Params,
    PRNGKey,
    RiskOperator,
    SPCAlgorithm,
    SPCInfo,
    SPCState,
    Task,
    UpdateWeight,
    as_params,
)
from riskdr_core.registry import available, inspect_plugins, load, names

try:
    __version__ = version("riskdr")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

# Imported on first use (these pull in optax, mujoco or the study machinery).
_LAZY = {"run_study": "riskdr_core.study", "load_results": "riskdr_core.study",
         "StudyResults": "riskdr_core.study", "landscape": "riskdr_core.tools.landscape",
         # rollout records (the backend contract)
         "Rollout": "riskdr_core.spc.rollout", "costs_from_states": "riskdr_core.spc.rollout",
         "full_state": "riskdr_core.spc.rollout", "cpu_world_batch": "riskdr_core.spc.rollout",
         "over_worlds": "riskdr_core.spc.rollout", "HostStepper": "riskdr_core.spc.rollout",
         # randomized domains
         "batch_model": "riskdr_core.spc.domains", "apply_theta": "riskdr_core.spc.domains",
         "apply_to_mjmodel": "riskdr_core.spc.domains", "select": "riskdr_core.spc.domains",
         "INERTIA_FIELDS": "riskdr_core.spc.domains",
         # SPC building blocks
         "make_weighted": "riskdr_core.spc.blocks", "default_tx": "riskdr_core.spc.blocks",
         "masked_scores": "riskdr_core.spc.blocks", "ranks": "riskdr_core.spc.blocks",
         # task-authoring helpers
         "wrap_angle": "riskdr_core.spc.angles", "goal_region": "riskdr_core.spc.goals",
         "rules_sampler": "riskdr_core.spc.task_sampler",
         "Rule": "riskdr_core.spc.dr_rules", "Coupled": "riskdr_core.spc.dr_rules",
         "sample_rules": "riskdr_core.spc.dr_sample",
         "package_model": "riskdr_core.spc.task_model",
         "check_joints": "riskdr_core.spc.task_model",
         "control_limits": "riskdr_core.spc.planner",
         # statistics for study results
         "bootstrap_ci": "riskdr_core.study.stats",
         "paired_difference": "riskdr_core.study.stats",
         # trial metrics of an episode's results
         "trial_metrics": "riskdr_core.episode.metrics", "mean_se": "riskdr_core.episode.metrics",
         # episodes
         "Episode": "riskdr_core.episode.core", "build_episode": "riskdr_core.experiment.build",
         "seed_keys": "riskdr_core.episode.core", "validate_run": "riskdr_core.experiment.config",
         "import_mjx": "riskdr_core.spc.mjx_import",
         # study executors
         "WorkUnit": "riskdr_core.study.executor", "CellResult": "riskdr_core.study.executor",
         "run_unit": "riskdr_core.study.executor",
         # the client of `riskdr serve` (needs riskdr[serve])
         "PlanClient": "riskdr_core.tools.serve.client",
         "ServedPlan": "riskdr_core.tools.serve.client",
         "ServeError": "riskdr_core.tools.serve.client"}


# Modules that moved into the layer subpackages in 0.3: ``from riskdr_core import metrics``
# still works, with a DeprecationWarning naming the new path.
_MOVED = {"planner": "spc.planner", "spline": "spc.spline", "rollout": "spc.rollout",
          "domains": "spc.domains", "sharding": "spc.sharding", "angles": "spc.angles",
          "goals": "spc.goals", "task_model": "spc.task_model",
          "task_sampler": "spc.task_sampler", "mjx_import": "spc.mjx_import",
          "host_episode": "episode.host", "metrics": "episode.metrics",
          "config": "experiment.config", "grid": "experiment.grid",
          "build": "experiment.build", "runner": "experiment.runner",
          "results": "experiment.results", "plots": "experiment.plots",
          "render": "experiment.render", "memory": "experiment.memory",
          "bench": "tools.bench", "viewer": "tools.viewer", "traces": "tools.traces",
          "report": "tools.report",
          "scaffold": "tools.scaffold", "testing": "tools.testing"}


def __getattr__(name: str):  # lazy: keep `import riskdr_core` (and the CLI) light
    import importlib

    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _MOVED:
        import warnings

        new = f"riskdr_core.{_MOVED[name]}"
        warnings.warn(f"riskdr_core.{name} moved to {new} in riskdr 0.3; import it from "
                      "there", DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)
    raise AttributeError(f"module 'riskdr_core' has no attribute {name!r}")


__all__ = [
    "INERTIA_FIELDS",
    "Backend",
    "CameraPreset",
    "CellResult",
    "ConfigError",
    "Coupled",
    "DomainSampler",
    "EmptyConfig",
    "Episode",
    "ErrorSpec",
    "Executor",
    "HostStepper",
    "Observer",
    "PRNGKey",
    "Params",
    "PlanClient",
    "Plugin",
    "PluginConfig",
    "PluginLoadError",
    "PluginNotFoundError",
    "RiskOperator",
    "RiskdrError",
    "Rollout",
    "Rule",
    "SPCAlgorithm",
    "SPCInfo",
    "SPCState",
    "ServeError",
    "ServedPlan",
    "StudyResults",
    "Task",
    "UpdateWeight",
    "WorkUnit",
    "__version__",
    "apply_theta",
    "apply_to_mjmodel",
    "as_params",
    "available",
    "batch_model",
    "bootstrap_ci",
    "build_episode",
    "check_joints",
    "config_params",
    "control_limits",
    "costs_from_states",
    "cpu_world_batch",
    "default_tx",
    "full_state",
    "goal_region",
    "import_mjx",
    "inspect_plugins",
    "landscape",
    "load",
    "load_results",
    "make_weighted",
    "masked_scores",
    "mean_se",
    "names",
    "over_worlds",
    "package_model",
    "paired_difference",
    "path_field",
    "plugin",
    "ranks",
    "rules_sampler",
    "run_study",
    "run_unit",
    "sample_rules",
    "seed_keys",
    "select",
    "trial_metrics",
    "validate_run",
    "wrap_angle",
]
