"""Spline tapes: the time grid, knot influence and the warm-start shift."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from riskdr_core.spc import spline

KINDS = ["zero", "linear", "cubic"]


@pytest.mark.parametrize("kind", KINDS)
def test_every_knot_influences_the_grid(kind):
    # Table I: 6 knots over 0.5 s, queried on the 10 ms planner grid (50 steps).
    M = spline.grid_matrix(6, 0.5, kind, 0.01, 50)
    assert M.shape == (50, 6)
    assert (np.abs(M).sum(axis=0) > 0.05).all(), "some knot never affects the rollout"
    np.testing.assert_allclose(M.sum(axis=1), 1.0, atol=1e-5)  # constants are reproduced


def test_zero_order_segments():
    M = spline.grid_matrix(5, 0.5, "zero", 0.01, 50)
    # 5 equal segments of 10 steps each, on the dt grid (t = k * dt, no round-off drift)
    np.testing.assert_array_equal(M.argmax(axis=1), np.repeat(np.arange(5), 10))


@pytest.mark.parametrize("kind", ["linear", "cubic"])
def test_interpolates_knots(kind):
    n, T = 6, 0.5
    knots = np.random.default_rng(0).normal(size=(n, 2))
    B = spline.basis(n, T, kind, spline.knot_times(n, T, kind))
    np.testing.assert_allclose(B @ knots, knots, atol=1e-6)


def test_linear_is_linear_between_knots():
    knots = np.array([[0.0], [1.0]])
    B = spline.basis(2, 1.0, "linear", np.array([0.25, 0.5]))
    np.testing.assert_allclose(B @ knots, [[0.25], [0.5]])


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=25, deadline=None)
@given(shift=st.floats(0.0, 0.45))
def test_shift_puts_new_knots_on_old_tape(kind, shift):
    n, T = 6, 0.5
    knots = np.random.default_rng(1).normal(size=(n, 2))
    new = spline.shift_matrix(n, T, kind, shift) @ knots
    old_at_new_knots = spline.basis(n, T, kind, spline.knot_times(n, T, kind) + shift) @ knots
    np.testing.assert_allclose(new, old_at_new_knots, atol=1e-5)


@pytest.mark.parametrize("kind", ["zero", "linear"])
def test_aligned_shift_reproduces_overlap(kind):
    n, T, dt = 6, 0.5, 0.01
    spacing = T / n if kind == "zero" else T / (n - 1)
    knots = np.random.default_rng(2).normal(size=(n, 1))
    new = spline.shift_matrix(n, T, kind, spacing) @ knots
    t = np.arange(0, T - spacing, dt / 2)
    old_vals = spline.basis(n, T, kind, t + spacing) @ knots
    new_vals = spline.basis(n, T, kind, t) @ new
    np.testing.assert_allclose(new_vals, old_vals, atol=1e-5)


def test_cubic_shift_reproduces_overlap_away_from_the_end():
    # A natural cubic spline resampled on shifted knots matches the old one closely on the
    # overlap (exactly at the knots, within a small error between them).
    n, T = 6, 0.5
    t_dense = np.linspace(0, T, 200)
    knots = np.sin(2 * np.pi * spline.knot_times(n, T, "cubic") / T)[:, None]
    shift = 0.02
    new = spline.shift_matrix(n, T, "cubic", shift) @ knots
    t = t_dense[t_dense < T - shift - 0.1]
    err = spline.basis(n, T, "cubic", t) @ new - spline.basis(n, T, "cubic", t + shift) @ knots
    assert np.abs(err).max() < 0.05


def test_shift_holds_last_value():
    knots = np.arange(4.0)[:, None]
    new = spline.shift_matrix(4, 1.0, "linear", 2.0) @ knots
    np.testing.assert_allclose(new, 3.0)


@pytest.mark.parametrize(("kind", "n"), [("linear", 1), ("cubic", 1), ("zero", 0)])
def test_too_few_knots(kind, n):
    with pytest.raises(ValueError, match="at least"):
        spline.knot_times(n, 0.5, kind)
