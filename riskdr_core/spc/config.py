"""The planner's config (``[planner]``): static sizes and the risk aggregation mode.

:class:`PlannerConfig` is the one place the planner's options, their defaults and their
checks live; :class:`~riskdr_core.spc.planner.PlannerSpec` (the static record the
planner is built from) takes its defaults from it and is made from it with
:meth:`~riskdr_core.spc.planner.PlannerSpec.from_config`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from riskdr_core.spc.spline import MIN_KNOTS
from riskdr_core.validation import StrictModel


class PlannerConfig(StrictModel):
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
    shard_rollouts: bool = Field(
        False, description="split each replan's K x R rollouts over the local devices "
                           "along the K tapes (jax.shard_map; K padded to a multiple of "
                           "the devices; the tape update stays replicated); jittable "
                           "backends only (mjx, warp). In a study it uses the first "
                           "study.devices devices and replaces the seed split; results "
                           "match one device to float round-off")

    @model_validator(mode="after")
    def _sizes_fit(self) -> PlannerConfig:
        if round(self.horizon / self.dt) < 1:
            raise ValueError(f"planner.horizon={self.horizon!r} s is shorter than one planner "
                             f"step (planner.dt={self.dt!r} s)")
        need = MIN_KNOTS[self.interpolation]
        if self.knots < need:
            raise ValueError(f"planner.knots={self.knots!r}: {self.interpolation} splines "
                             f"need at least {need} knots")
        return self
