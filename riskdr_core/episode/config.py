"""The episode's config (``[episode]``): closed-loop timing, the number of domains, the
timing model (lock-step or real time), what the planner observes and the true model's
physics options.

:class:`EpisodeConfig` is the one place these options, their defaults and their checks
live; :class:`~riskdr_core.episode.core.EpisodeSpec` takes its defaults from it and is made
from it with :meth:`~riskdr_core.episode.core.EpisodeSpec.from_config`.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from riskdr_core.validation import PluginRef, StrictModel, parse_plugin_spec

CONES = ("pyramidal", "elliptic")
INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")


class TrueModelConfig(StrictModel):
    """The true model's (the plant's) physics options, apart from the planner's model.

    Unset options keep the task model's own values; its timestep is ``episode.exec_dt``.
    """

    iterations: int | None = Field(None, ge=1, le=10_000,
                                   description="constraint solver iterations (MuJoCo "
                                               "opt.iterations)")
    ls_iterations: int | None = Field(None, ge=1, le=10_000,
                                      description="line-search iterations (opt.ls_iterations)")
    noslip_iterations: int | None = Field(None, ge=0, le=10_000,
                                          description="no-slip solver iterations "
                                                      "(opt.noslip_iterations)")
    cone: Literal["pyramidal", "elliptic"] | None = Field(
        None, description="friction cone (opt.cone)")
    integrator: Literal["Euler", "RK4", "implicit", "implicitfast"] | None = Field(
        None, description="integrator (opt.integrator)")

    def is_default(self) -> bool:
        """Whether every option is unset (the task model's own physics)."""
        return all(v is None for v in self.model_dump().values())

    def apply(self, model: Any) -> Any:
        """Set the options on a native ``MjModel`` (in place; returns it)."""
        import mujoco

        opt = model.opt
        for name, value in (("iterations", self.iterations),
                            ("ls_iterations", self.ls_iterations),
                            ("noslip_iterations", self.noslip_iterations)):
            if value is not None:
                setattr(opt, name, value)
        if self.cone is not None:
            opt.cone = int(getattr(mujoco.mjtCone, f"mjCONE_{self.cone.upper()}"))
        if self.integrator is not None:
            opt.integrator = int(getattr(mujoco.mjtIntegrator,
                                         f"mjINT_{self.integrator.upper()}"))
        return model


class EpisodeConfig(StrictModel):
    """Closed-loop execution on the true model."""

    domains: int = Field(4, ge=0, description="R: randomized planner domains (0 = nominal)")
    seconds: float = Field(7.0, gt=0, description="simulated seconds per episode")
    exec_dt: float = Field(0.001, gt=0, description="true model timestep in seconds")
    replan_period: float = Field(0.02, gt=0, description="seconds between replans")
    mode: Literal["lockstep", "realtime"] = Field(
        "lockstep", description="`lockstep`: the plant waits while the planner computes; "
                                "`realtime`: the plant runs on during each replan, with the "
                                "last finished plan (docs/robot.md#real-time-episodes)")
    latency: float | Literal["measured"] = Field(
        "measured", description="realtime: each replan's latency, the measured wall time "
                                "(`measured`) or a simulated one in seconds (reproducible "
                                "on any machine; 0 reproduces lock-step)")
    latency_jitter: float = Field(
        0.0, ge=0, description="realtime, simulated latency: add a delay drawn uniformly "
                               "from [0, latency_jitter] seconds per replan (seeded by the "
                               "trial seed)")
    observers: list[PluginRef] = Field(
        default_factory=list,
        description="realtime: riskdr.observers plugins between the plant and the planner "
                    "(e.g. [\"delay:seconds=0.01\", \"gaussian:qpos_std=0.001\"]), applied "
                    "in order; the planner sees only their output")
    true_model: TrueModelConfig = Field(
        default_factory=TrueModelConfig,
        description="the plant's physics options apart from the planner's model")

    @field_validator("observers", mode="before")
    @classmethod
    def _observer_specs(cls, value: Any) -> Any:
        if isinstance(value, str | dict):
            value = [value]
        if not isinstance(value, list):
            return value
        return [parse_plugin_spec(v, f"episode.observers[{i}]") if isinstance(v, str) else v
                for i, v in enumerate(value)]

    @model_validator(mode="after")
    def _realtime_options(self) -> EpisodeConfig:
        if self.mode == "lockstep":
            used = [k for k, on in (("latency", self.latency != "measured"),
                                    ("observers", bool(self.observers)),
                                    ("latency_jitter", bool(self.latency_jitter))) if on]
            if used:
                raise ValueError(f"episode.{used[0]} needs episode.mode=\"realtime\" (the "
                                 "lock-step loop has no latency and plans on the plant's "
                                 "state; realtime with latency=0 has lock-step timing)")
        if self.latency != "measured" and self.latency < 0:
            raise ValueError(f"episode.latency={self.latency!r} must be >= 0 seconds or "
                             "\"measured\"")
        if self.latency_jitter and self.latency == "measured":
            raise ValueError("episode.latency_jitter needs a simulated episode.latency (a "
                             "number of seconds), not \"measured\"")
        return self

    @model_validator(mode="after")
    def _at_least_one_replan(self) -> EpisodeConfig:
        if self.seconds < self.replan_period * (1 - 1e-9):
            raise ValueError(f"episode.seconds={self.seconds!r} is shorter than one replan "
                             f"(episode.replan_period={self.replan_period!r}); give at least "
                             "one replan period")
        ratio = self.replan_period / self.exec_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"episode.replan_period={self.replan_period!r} must be a multiple "
                             f"of exec_dt (episode.exec_dt={self.exec_dt!r})")
        return self
