"""The episode's config (``[episode]``): closed-loop timing and the number of domains.

:class:`EpisodeConfig` is the one place these options, their defaults and their checks
live; :class:`~riskdr_core.episode.core.EpisodeSpec` takes its defaults from it and is made
from it with :meth:`~riskdr_core.episode.core.EpisodeSpec.from_config`.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from riskdr_core.validation import StrictModel


class EpisodeConfig(StrictModel):
    """Closed-loop execution on the true model."""

    domains: int = Field(4, ge=0, description="R: randomized planner domains (0 = nominal)")
    seconds: float = Field(7.0, gt=0, description="simulated seconds per episode")
    exec_dt: float = Field(0.001, gt=0, description="true model timestep in seconds")
    replan_period: float = Field(0.02, gt=0, description="seconds between replans")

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
