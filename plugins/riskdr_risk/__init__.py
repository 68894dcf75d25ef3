"""Built-in risk operators of riskdr: aggregate per-domain total costs ``(K, R) -> (K,)``.

Load them through the registry (``riskdr_core.load("risk", "cvar", alpha=0.1)``) or call
the plugins directly (``riskdr_risk.cvar(alpha=0.1)``). The pure ``*_aggregate(costs,
params)`` functions are exported too. See ``docs/risk.md`` for the formulas.
"""

from riskdr_risk.basic import max_, max_aggregate, mean, mean_aggregate, min_, min_aggregate
from riskdr_risk.entropic import EntropicConfig, entropic, entropic_aggregate
from riskdr_risk.quantile import (
    TailConfig,
    cvar,
    cvar_aggregate,
    tail_weights,
    var,
    var_aggregate,
    var_rank,
)

__all__ = [
    "EntropicConfig",
    "TailConfig",
    "cvar",
    "cvar_aggregate",
    "entropic",
    "entropic_aggregate",
    "max_",
    "max_aggregate",
    "mean",
    "mean_aggregate",
    "min_",
    "min_aggregate",
    "tail_weights",
    "var",
    "var_aggregate",
    "var_rank",
]
