"""Study statistics as pure NumPy functions (no results directory, no I/O).

Paired comparisons: two cells of a study run the same seeds, so trial ``s`` of a cell and
trial ``s`` of its reference share the true model and the start state. Their per-seed
differences ``d_s = x_s - x_ref,s`` remove the seed-to-seed spread that the two cells have in
common. :func:`paired_difference` gives the mean and median of ``d`` with a percentile
bootstrap CI; :func:`success_difference` the two success rates and the CI of their
difference; :func:`time_to_goal_comparison` the number of seeds reaching the goal and the
times of those that do.

The bootstrap is deterministic: a fixed ``seed`` and a canonical (sorted) order of the
pairs, so the result does not depend on the order of the seeds.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from riskdr_core.episode.metrics import mean_se

__all__ = [
    "BOOTSTRAP_LEVEL",
    "BOOTSTRAP_RESAMPLES",
    "PairedDifference",
    "SuccessDifference",
    "TimeToGoal",
    "bootstrap_ci",
    "curve_mean_se",
    "mean_se",
    "paired_difference",
    "proportion_ci",
    "success_difference",
    "time_to_goal_comparison",
]

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_LEVEL = 0.95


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


def proportion_ci(successes: int, n: int, level: float = BOOTSTRAP_LEVEL
                  ) -> tuple[float, float]:
    """Wilson score interval of a success rate ``successes / n`` (unlike a bootstrap, it
    does not collapse to a point at 0 % or 100 %); ``(nan, nan)`` for ``n = 0``."""
    if n <= 0:
        return float("nan"), float("nan")
    from statistics import NormalDist

    z = NormalDist().inv_cdf((1 + level) / 2)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def _percentiles(stats: np.ndarray, level: float) -> tuple[float, float]:
    lo, hi = np.quantile(stats, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def bootstrap_ci(values: Any, statistic: str = "mean", *,
                 resamples: int = BOOTSTRAP_RESAMPLES, level: float = BOOTSTRAP_LEVEL,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean (or median) of ``values``.

    Args:
      values: ``(n,)`` numbers; non-finite entries are dropped.
      statistic: ``"mean"`` or ``"median"``.
      resamples: bootstrap resamples ``B`` (each draws ``n`` values with replacement).
      level: coverage of the interval, in (0, 1).
      seed: seed of the resampling (NumPy ``default_rng``).

    Returns:
      ``(low, high)``; ``(nan, nan)`` without finite values. The values are sorted first,
      so the interval does not depend on their order.
    """
    if statistic not in ("mean", "median"):
        raise ValueError(f"statistic must be 'mean' or 'median', not {statistic!r}")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), not {level}")
    v = np.sort(np.asarray(values, float).ravel())
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v[0] == v[-1]:
        return float(v[0]), float(v[0])
    idx = np.random.default_rng(seed).integers(0, v.size, size=(int(resamples), v.size))
    sample = v[idx]
    stats = sample.mean(axis=1) if statistic == "mean" else np.median(sample, axis=1)
    return _percentiles(stats, level)


@dataclass(frozen=True)
class PairedDifference:
    """Per-seed differences ``d = x - x_ref`` of one metric, over the seeds where both are
    finite.

    Attributes:
      n: pairs used (both values finite).
      mean / ci_low / ci_high: mean of ``d`` and its percentile bootstrap CI.
      median: median of ``d``.
      median_value / reference_median: medians of ``x`` and ``x_ref`` over the same pairs.
    """

    n: int
    mean: float
    ci_low: float
    ci_high: float
    median: float
    median_value: float
    reference_median: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def paired_difference(values: Any, reference: Any, *, resamples: int = BOOTSTRAP_RESAMPLES,
                      level: float = BOOTSTRAP_LEVEL, seed: int = 0) -> PairedDifference:
    """Paired differences of ``values (S,)`` against ``reference (S,)`` (same seeds, same
    order); pairs with a non-finite side are dropped."""
    a, b = np.asarray(values, float).ravel(), np.asarray(reference, float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal shapes, got {a.shape} and {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if a.size == 0:
        nan = float("nan")
        return PairedDifference(0, nan, nan, nan, nan, nan, nan)
    d = np.sort(a - b)  # a canonical order: the sums do not depend on the seeds' order
    lo, hi = bootstrap_ci(d, resamples=resamples, level=level, seed=seed)
    mean = float(np.clip(d.mean(), d[0], d[-1]))  # within the range despite round-off
    return PairedDifference(int(a.size), mean, lo, hi, float(np.median(d)),
                            float(np.median(a)), float(np.median(b)))


@dataclass(frozen=True)
class SuccessDifference:
    """Success rates of a cell and its reference over ``n`` paired seeds.

    Attributes:
      n: seeds.
      rate / reference_rate: fractions of successful trials.
      diff / ci_low / ci_high: ``rate - reference_rate`` and its paired bootstrap CI (seeds
        resampled jointly).
    """

    n: int
    rate: float
    reference_rate: float
    diff: float
    ci_low: float
    ci_high: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def success_difference(success: Any, reference: Any, *,
                       resamples: int = BOOTSTRAP_RESAMPLES, level: float = BOOTSTRAP_LEVEL,
                       seed: int = 0) -> SuccessDifference:
    """Paired success rates of ``success (S,)`` and ``reference (S,)`` (booleans)."""
    a = np.asarray(success, bool).ravel().astype(float)
    b = np.asarray(reference, bool).ravel().astype(float)
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal shapes, got {a.shape} and {b.shape}")
    if a.size == 0:
        nan = float("nan")
        return SuccessDifference(0, nan, nan, nan, nan, nan)
    lo, hi = bootstrap_ci(a - b, resamples=resamples, level=level, seed=seed)
    return SuccessDifference(int(a.size), float(a.mean()), float(b.mean()),
                             float(a.mean() - b.mean()), lo, hi)


@dataclass(frozen=True)
class TimeToGoal:
    """Time to goal [s] of a cell and its reference (``NaN`` = never reached).

    Attributes:
      reached / reference_reached: seeds that reached the goal, of ``n``.
      median / reference_median: median time over the seeds that reached it (``NaN`` if
        none did).
      both: seeds where both reached the goal; ``diff`` (the paired difference over those)
        is :class:`PairedDifference`.
    """

    n: int
    reached: int
    reference_reached: int
    median: float
    reference_median: float
    diff: PairedDifference

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["diff"] = self.diff.as_dict()
        return d


def _nanmedian(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def time_to_goal_comparison(times: Any, reference: Any, *,
                            resamples: int = BOOTSTRAP_RESAMPLES,
                            level: float = BOOTSTRAP_LEVEL, seed: int = 0) -> TimeToGoal:
    """Times to goal ``(S,)`` of a cell and its reference, ``NaN`` where never reached."""
    a, b = np.asarray(times, float).ravel(), np.asarray(reference, float).ravel()
    diff = paired_difference(a, b, resamples=resamples, level=level, seed=seed)
    return TimeToGoal(int(a.size), int(np.isfinite(a).sum()), int(np.isfinite(b).sum()),
                      _nanmedian(a), _nanmedian(b), diff)
