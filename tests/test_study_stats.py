"""Paired statistics of studies (pure NumPy): bootstrap CIs, paired differences, success
rates, time to goal, and the reference rule that pairs cells."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskdr_core import ConfigError
from riskdr_core import grid as G  # noqa: N812
from riskdr_core.study import paired, stats

PROPS = settings(max_examples=40, deadline=None)
RESAMPLES = 2000  # the laws hold at any B; keep the tests fast

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
samples = st.lists(finite, min_size=2, max_size=30)


@PROPS
@given(samples, finite)
def test_constant_shift_gives_a_point_interval_at_the_shift(values, shift):
    ref = np.asarray(values)
    d = stats.paired_difference(ref + shift, ref, resamples=RESAMPLES)
    diff = (ref + shift) - ref  # the shift as float arithmetic gives it
    assert d.n == len(values)
    # the differences vary in their last bits, and so do the resample means' sums
    assert d.ci_low - 1e-9 <= d.mean <= d.ci_high + 1e-9
    assert d.ci_low >= diff.min() - 1e-9 and d.ci_high <= diff.max() + 1e-9
    assert d.mean == pytest.approx(shift, abs=1e-9)


@PROPS
@given(samples, samples, st.randoms(use_true_random=False))
def test_invariant_to_seed_order(a, b, rnd):
    n = min(len(a), len(b))
    a, b = np.asarray(a[:n]), np.asarray(b[:n])
    perm = list(range(n))
    rnd.shuffle(perm)
    one = stats.paired_difference(a, b, resamples=RESAMPLES)
    two = stats.paired_difference(a[perm], b[perm], resamples=RESAMPLES)
    assert one == two
    sa, sb = a > 0, b > 0
    assert (stats.success_difference(sa, sb, resamples=RESAMPLES)
            == stats.success_difference(sa[perm], sb[perm], resamples=RESAMPLES))


@PROPS
@given(samples)
def test_interval_is_ordered_within_the_range_and_shrinks_with_n(values):
    v = np.asarray(values)
    lo, hi = stats.bootstrap_ci(v, resamples=RESAMPLES)
    assert v.min() - 1e-9 <= lo <= hi <= v.max() + 1e-9
    # the same sample 16 times over: the spread of the resampled mean drops by 4
    lo16, hi16 = stats.bootstrap_ci(np.tile(v, 16), resamples=RESAMPLES)
    assert hi16 - lo16 <= 0.6 * (hi - lo) + 1e-9 * max(1.0, float(np.abs(v).max()))


def test_bootstrap_is_deterministic_and_matches_the_normal_approximation():
    rng = np.random.default_rng(3)
    v = rng.normal(1.0, 2.0, 400)
    lo, hi = stats.bootstrap_ci(v)
    assert (lo, hi) == stats.bootstrap_ci(v)
    se = v.std(ddof=1) / math.sqrt(v.size)
    assert lo == pytest.approx(v.mean() - 1.96 * se, abs=0.1 * se * 1.96 + 0.02)
    assert hi == pytest.approx(v.mean() + 1.96 * se, abs=0.1 * se * 1.96 + 0.02)
    assert stats.bootstrap_ci(v, seed=1) != (lo, hi)
    lo_m, hi_m = stats.bootstrap_ci(v, "median")
    assert lo_m < np.median(v) < hi_m
    with pytest.raises(ValueError, match="statistic"):
        stats.bootstrap_ci(v, "mode")


def test_nan_safety_and_counts():
    a = [1.0, np.nan, 3.0, 4.0]
    b = [0.5, 1.0, np.inf, 2.0]
    d = stats.paired_difference(a, b, resamples=RESAMPLES)
    assert d.n == 2 and d.mean == pytest.approx(1.25) and d.median == pytest.approx(1.25)
    assert (d.median_value, d.reference_median) == (2.5, 1.25)
    empty = stats.paired_difference([np.nan], [1.0])
    assert empty.n == 0 and math.isnan(empty.mean) and math.isnan(empty.ci_low)
    assert stats.bootstrap_ci([]) != stats.bootstrap_ci([])  # (nan, nan)
    s = stats.success_difference([True, True, False, False], [False, True, False, False],
                                 resamples=RESAMPLES)
    assert (s.n, s.rate, s.reference_rate, s.diff) == (4, 0.5, 0.25, 0.25)
    assert s.ci_low <= 0.25 <= s.ci_high and s.ci_low >= -1 and s.ci_high <= 1
    t = stats.time_to_goal_comparison([1.0, np.nan, 2.0, np.nan], [1.5, 1.0, np.nan, np.nan],
                                      resamples=RESAMPLES)
    assert (t.n, t.reached, t.reference_reached) == (4, 2, 2)
    assert (t.median, t.reference_median) == (1.5, 1.25)
    assert t.diff.n == 1 and t.diff.mean == -0.5
    never = stats.time_to_goal_comparison([np.nan, np.nan], [np.nan, np.nan])
    assert never.reached == 0 and math.isnan(never.median) and never.diff.n == 0
    with pytest.raises(ValueError, match="equal shapes"):
        stats.paired_difference([1.0], [1.0, 2.0])


# ------------------------------------------------------------------------------ reference
def _study(grid, reference=None):
    st_ = {"seeds": 2, "grid": grid}
    if reference is not None:
        st_["reference"] = reference
    return G.load_study({"planner": {"samples": 4, "horizon": 0.1}, "study": st_})


def _names(study):
    cells = G.expand(study)
    by_id = {c.id: c.name for c in cells}
    return {by_id[k]: by_id[v] for k, v in paired.reference_map(study, cells).items()}


def test_reference_rule():
    grid = {"episode.domains": [0, 4], "risk.name": ["mean", "max", "min"]}
    # default: the first value of the risk axis, per R
    assert _names(_study(grid)) == {"R0-max": "R0-mean", "R0-min": "R0-mean",
                                    "R4-max": "R4-mean", "R4-min": "R4-mean"}
    assert _names(_study(grid, {"risk.name": "min"}))["R4-mean"] == "R4-min"
    # two named axes: every cell against one cell; labels work as values
    assert set(_names(_study(grid, {"risk.name": "max", "episode.domains": "R0"})).values()) \
        == {"R0-max"}
    assert _names(_study(grid, {})) == {}
    assert _names(_study({"planner.samples": [4, 8]})) == {}  # no risk axis: none
    # whole plugin specs, given as labels or tables
    spec = {"risk": ["mean", "cvar:alpha=0.2"]}
    assert _names(_study(spec)) == {"cvar_alpha_0.2": "mean"}
    assert _names(_study(spec, {"risk": "cvar:alpha=0.2"})) == {"mean": "cvar_alpha_0.2"}
    assert _names(_study(spec, {"risk": {"name": "cvar", "config": {"alpha": 0.2}}})) == {
        "mean": "cvar_alpha_0.2"}


@pytest.mark.parametrize(("reference", "needles"), [
    ({"risk.nam": "mean"}, ["study.reference", "'risk.nam'", "'risk.name'",
                            "'episode.domains'"]),
    ({"risk.name": "meen"}, ["study.reference.risk.name='meen'", "'mean', 'max'"]),
    ({"episode.domains": 8}, ["study.reference.episode.domains=8", "allowed: 0, 4"]),
])
def test_reference_errors_name_field_and_allowed_values(reference, needles):
    study = _study({"episode.domains": [0, 4], "risk.name": ["mean", "max"]}, reference)
    with pytest.raises(ConfigError) as err:
        paired.reference_map(study, G.expand(study))
    msg = str(err.value)
    assert len(msg.splitlines()) == 1
    for n in needles:
        assert n in msg, msg
