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

These models are the only validator of user input and hold the only defaults: the
``[planner]`` table is :class:`~riskdr_core.spc.config.PlannerConfig` (next to the planner),
``[episode]`` :class:`~riskdr_core.episode.config.EpisodeConfig`; the static specs are made
from them (:mod:`riskdr_core.experiment.resolve`). How a study's cells are batched and
where they run is :class:`ExecutionConfig`, kept out of a study's identity.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import (
    Field,
    PrivateAttr,
    StringConstraints,
    ValidationError,
    field_serializer,
    field_validator,
    model_validator,
)

from riskdr_core.episode.config import EpisodeConfig
from riskdr_core.errors import ConfigError
from riskdr_core.spc.config import PlannerConfig
from riskdr_core.spc.mismatch import NAME_PATTERN as MISMATCH_NAME
from riskdr_core.spc.mismatch import Mismatch
from riskdr_core.validation import (
    MAX_FILE_BYTES,
    MAX_YAML_ALIASES,
    MAX_YAML_NODES,
    PluginRef,
    StrictModel,
    format_errors,
    parse_plugin_spec,
    parse_value,
    read_file,
)
from riskdr_core.validation import apply_overrides as _apply_overrides

_Model = StrictModel  # the strict base of every config model (its name before 0.3)

SEED_MAX = 2**32 - 1
"""Largest trial seed: ``PRNGKey(seed)`` takes the seed as a uint32 (``episode.seed_keys``)."""

PLUGIN_GROUPS: dict[str, str] = {"task": "tasks", "sampler": "samplers", "risk": "risk",
                                 "algorithm": "spc", "backend": "backends"}
"""RunConfig fields that are plugin refs -> their registry group (``--set risk=cvar:alpha=0.2``
takes a plugin spec there)."""


class RunConfig(StrictModel):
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
    backend: PluginRef = Field(default_factory=lambda: PluginRef(name="auto"),
                               description="riskdr.backends plugin; `auto` (default) picks "
                                           "the fastest installed one: `mujoco` on a CPU, "
                                           "`warp` on a GPU with MuJoCo Warp, else `mjx`")
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    episode: EpisodeConfig = Field(default_factory=EpisodeConfig)
    mismatch: dict[Annotated[str, StringConstraints(pattern=MISMATCH_NAME)], Mismatch] = Field(
        default_factory=dict,
        description="named changes of every seed's true model after it is drawn: a model "
                    "field scaled or set, the planner's domains unchanged (a study sweeps one "
                    "with the grid axis `mismatch.<name>.value`)")
    seed: int = Field(1, ge=1, le=SEED_MAX,
                      description="trial seed in 1..2**32-1 (fixes initial state and true "
                                  "model)")

    _backend_auto: str | None = PrivateAttr(None)

    @model_validator(mode="before")
    @classmethod
    def _default_plugin_names(cls, data: Any) -> Any:
        """A plugin table that sets only ``config`` keeps its field's default plugin name
        (``[risk] config = {...}`` configures ``mean``); ``[sampler]`` has none to keep."""
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for key in PLUGIN_GROUPS:
            if not isinstance(out.get(key), dict) or "name" in out[key]:
                continue
            default = cls.model_fields[key].get_default(call_default_factory=True)
            if default is None:
                raise ValueError(
                    f"{key}: a [{key}] table needs {key}.name beside {key}.config: the "
                    "default sampler is the task's own, which a config-only table cannot "
                    "name (`riskdr list-plugins` lists the samplers)")
            out[key] = {"name": default.name, **out[key]}
        return out

    @model_validator(mode="wrap")
    @classmethod
    def _resolve_auto_backend(cls, data: Any, handler: Any) -> Any:
        """Replace ``backend = "auto"`` (or no backend) by the fastest installed backend."""
        why = None
        if isinstance(data, dict):
            ref = data.get("backend")
            if ref is None or (isinstance(ref, dict) and ref.get("name", "auto") == "auto"):
                name, why = auto_backend()
                data = {**data, "backend": {**(ref or {}), "name": name}}
        model = handler(data)
        if why is not None and isinstance(model, RunConfig):
            model._backend_auto = why
        return model

    def backend_note(self) -> str | None:
        """``"backend: mujoco (auto: CPU)"`` when the backend was picked automatically."""
        if self._backend_auto is None:
            return None
        return f"backend: {self.backend.name} (auto: {self._backend_auto})"


class ExecutionConfig(StrictModel):
    """How a study's cells are batched into calls and where they run.

    None of it is part of a study's identity (:func:`riskdr_core.study.owner.study_identity`)
    or of a cell's hash: results agree to float round-off however the cells are batched, so
    a study cut short by a time limit or out of memory resumes with smaller calls. A study
    file sets these keys in its ``[study]`` table (``study.seed_batch``, ...); ``riskdr
    study`` flags (``--executor``, the executor plugin's own flags) override them.
    ``planner.shard_rollouts`` splits each replan over the devices instead; it stays a
    ``[planner]`` key, as it changes the compiled program (and a cell's hash when on).
    """

    seed_batch: int | None = Field(
        None, ge=1, description="run at most this many seeds per call (bounds memory; "
                                "default: all seeds of a cell in one vmapped call)")
    cells_per_call: int = Field(
        1, ge=1, description="run up to this many cells of one compiled group in one call "
                             "(Episode.run_cells; fewer sequential steps on a GPU, no gain "
                             "on a CPU); results then match one cell per call only to float "
                             "round-off")
    devices: int | None = Field(
        None, ge=1, description="split each call's seeds over the first N local devices "
                                "(jax.sharding; default: all); results then match one "
                                "device only to float round-off")
    executor: PluginRef = Field(
        "local", validate_default=True,  # type: ignore[assignment]  # a spec, made a PluginRef
        description="where the study runs: an executor plugin (riskdr.executors: local, ray) "
                    "as NAME, NAME:KEY=VALUE,... or {name, config}; `riskdr study "
                    "--executor` and the executor's flags (--workers, ...) override it")

    @field_validator("executor", mode="before")
    @classmethod
    def _executor_spec(cls, value: Any) -> Any:
        return parse_plugin_spec(value, "study.executor") if isinstance(value, str) else value

    @field_serializer("executor")
    def _executor_name(self, ref: PluginRef) -> Any:
        """A bare name when the executor has no options (as study files wrote it before)."""
        return ref.name if not ref.config else {"name": ref.name, "config": dict(ref.config)}


_AUTO: tuple[str, str] | None = None


_CUDA_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_plugins.xla_cuda12",
                 "jax_plugins.xla_cuda13")


def gpu_present() -> bool:
    """An NVIDIA GPU JAX can use, judged without starting JAX: XLA flags can still change,
    and a process that only spawns GPU work does not preallocate the GPU's memory.

    True when ``JAX_PLATFORMS`` allows a GPU, a CUDA plugin of jaxlib is installed and the
    driver exposes a device.
    """
    import glob
    import importlib.util
    import os
    from pathlib import Path

    platforms = os.environ.get("JAX_PLATFORMS", "").lower()
    if platforms and not any(p in platforms for p in ("cuda", "gpu")):
        return False

    def found(name: str) -> bool:
        try:
            return importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:  # a dotted name whose parent package is absent
            return False

    return any(found(m) for m in _CUDA_PLUGINS) and (
        bool(glob.glob("/dev/nvidia[0-9]*")) or Path("/proc/driver/nvidia/gpus").is_dir())


def auto_backend() -> tuple[str, str]:
    """``(backend name, reason)`` of ``backend = "auto"``; computed once per process.

    ``mujoco`` (native MuJoCo, multi-threaded) on a CPU; on a GPU ``warp`` where MuJoCo Warp
    is installed, else ``mjx``.
    """
    global _AUTO
    if _AUTO is None:
        import importlib.util

        if not gpu_present():
            _AUTO = ("mujoco", "CPU")
        elif importlib.util.find_spec("mujoco_warp") is not None:
            _AUTO = ("warp", "GPU with MuJoCo Warp")
        else:
            _AUTO = ("mjx", "GPU without MuJoCo Warp")
    return _AUTO


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``a.b.c=value`` overrides to nested dicts (copies ``data``).

    A plugin field set to a string (``risk=cvar:alpha=0.2``, ``backend=mjx``) takes the
    plugin syntax of :func:`parse_plugin_spec`: the plugin with those options and its
    defaults for the rest.
    """
    return _apply_overrides(data, overrides, PLUGIN_GROUPS)


def validate_run(data: dict[str, Any]) -> RunConfig:
    """Validate a dict into a :class:`RunConfig` (raises :class:`ConfigError`)."""
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_errors(exc, "run config", RunConfig)) from None


__all__ = ["MAX_FILE_BYTES", "MAX_YAML_ALIASES", "MAX_YAML_NODES", "PLUGIN_GROUPS",
           "SEED_MAX", "EpisodeConfig", "ExecutionConfig", "PlannerConfig", "PluginRef",
           "RunConfig", "apply_overrides", "auto_backend", "format_errors", "gpu_present",
           "parse_plugin_spec", "parse_value", "read_file", "validate_run"]
