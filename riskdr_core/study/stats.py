"""Study statistics as pure NumPy functions (no results directory, no I/O)."""

from __future__ import annotations

import warnings

import numpy as np

from riskdr_core.metrics import mean_se

__all__ = ["curve_mean_se", "mean_se"]


def curve_mean_se(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-step mean and SE over seeds of an ``(S, N)`` array (non-finite ignored)."""
    v = np.where(np.isfinite(values), values, np.nan)
    n = np.sum(np.isfinite(v), axis=0)
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        m = np.nanmean(v, axis=0)
        sd = np.nanstd(v, axis=0, ddof=1)
    se = np.where(n > 1, sd / np.sqrt(np.maximum(n, 1)), 0.0)
    return m, se
