"""The task-authoring helpers of ``riskdr_core``: angles, goal regions, params, samplers,
models. Laws are property tests; the sampler and model helpers run on real task models."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import Field

import riskdr_core as rd
from riskdr_core import ConfigError, PluginConfig

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
errors_st = st.floats(0.0, 10.0, allow_nan=False)
tolerance_st = st.floats(1e-6, 10.0, allow_nan=False)


# ---------------------------------------------------------------------------- wrap_angle
@settings(max_examples=200, deadline=None)
@given(finite)
def test_wrap_angle_lands_in_half_open_interval(a):
    w = float(rd.wrap_angle(np.float64(a)))
    assert -math.pi < w <= math.pi + 1e-6


@settings(max_examples=200, deadline=None)
@given(finite, st.integers(-20, 20))
def test_wrap_angle_ignores_whole_turns(a, k):
    # same angle as a rotation: compare on the circle (cos, sin), float32 rounding allowed
    w1 = float(rd.wrap_angle(np.float32(a)))
    w2 = float(rd.wrap_angle(np.float32(a + 2.0 * math.pi * k)))
    assert math.isclose(math.cos(w1), math.cos(w2), abs_tol=1e-3)
    assert math.isclose(math.sin(w1), math.sin(w2), abs_tol=1e-3)
    # and the wrapped angle is the same rotation as the input
    assert math.isclose(math.cos(w1), math.cos(a), abs_tol=1e-3)
    assert math.isclose(math.sin(w1), math.sin(a), abs_tol=1e-3)


@settings(max_examples=100, deadline=None)
@given(st.floats(-3.1, 3.1))
def test_wrap_angle_keeps_angles_inside(a):
    assert math.isclose(float(rd.wrap_angle(jnp.float32(a))), a, abs_tol=1e-6)


def test_wrap_angle_ends_shape_and_jit():
    assert float(rd.wrap_angle(math.pi)) == pytest.approx(math.pi)
    assert float(rd.wrap_angle(-math.pi)) == pytest.approx(math.pi)
    x = jnp.linspace(-10.0, 10.0, 12).reshape(3, 4)
    w = jax.jit(rd.wrap_angle)(x)
    assert w.shape == (3, 4) and w.dtype == x.dtype
    np.testing.assert_array_equal(np.asarray(w), np.asarray(rd.wrap_angle(x)))
    # differentiable with slope 1 away from the cut
    assert float(jax.grad(rd.wrap_angle)(jnp.float32(4.0))) == pytest.approx(1.0)


# ---------------------------------------------------------------------------- goal_region
@settings(max_examples=200, deadline=None)
@given(errors_st, errors_st, tolerance_st, tolerance_st, st.floats(1.0, 5.0))
def test_goal_region_is_monotone_in_the_tolerances(p, o, tp, to, grow):
    tight = rd.goal_region(position=tp, orientation=to)
    loose = rd.goal_region(position=tp * grow, orientation=to * grow)
    errs = {"position": jnp.asarray(p), "orientation": jnp.asarray(o)}
    if bool(tight(errs)):
        assert bool(loose(errs))
    assert bool(tight(errs)) == (np.float32(p) < np.float32(tp)
                                 and np.float32(o) < np.float32(to))


def test_goal_region_is_strict_ignores_other_errors_and_rejects_non_finite():
    goal = rd.goal_region(position=0.5)
    assert not bool(goal({"position": jnp.asarray(0.5)}))        # on the boundary: outside
    assert bool(goal({"position": jnp.asarray(0.25), "orientation": jnp.asarray(9.0)}))
    for bad in (jnp.nan, jnp.inf):
        assert not bool(goal({"position": jnp.asarray(bad)}))    # diverged: never a goal


def test_goal_region_broadcasts_and_jits():
    goal = jax.jit(rd.goal_region(position=0.1, orientation=0.2))
    errs = {"position": jnp.asarray([0.05, 0.05, 0.5]),
            "orientation": jnp.asarray([0.1, 0.3, 0.1])}
    out = goal(errs)
    assert out.shape == (3,) and out.dtype == jnp.bool_
    assert out.tolist() == [True, False, False]
    vm = jax.vmap(rd.goal_region(position=0.1))({"position": jnp.asarray([0.0, 1.0])})
    assert vm.tolist() == [True, False]


@pytest.mark.parametrize("tolerances", [{}, {"position": 0.0}, {"position": -1.0},
                                        {"position": math.nan}, {"orientation": math.inf},
                                        {"position": True}, {"position": "0.1"}])
def test_goal_region_refuses_bad_tolerances(tolerances):
    with pytest.raises(ConfigError, match="tolerance"):
        rd.goal_region(**tolerances)


def test_goal_region_names_a_missing_error():
    with pytest.raises(KeyError, match="orientation"):
        rd.goal_region(orientation=0.1)({"position": jnp.asarray(0.0)})


# --------------------------------------------------------------------------- config_params
class _Cfg(PluginConfig):
    w_b: float = Field(2.0, ge=0.0)
    w_a: float = Field(0.5, ge=0.0)
    steps: int = 3
    flag: bool = True
    mode: str = "x"


def test_config_params_order_dtype_values():
    params = rd.config_params(_Cfg(w_a=0.25), ("w_b", "w_a", "steps"))
    assert list(params) == ["w_b", "w_a", "steps"]           # the order asked for
    assert {k: float(v) for k, v in params.items()} == {"w_b": 2.0, "w_a": 0.25, "steps": 3.0}
    assert all(v.shape == () and v.dtype == jnp.result_type(float) for v in params.values())


def test_config_params_are_traced_not_baked():
    traces = []

    @jax.jit
    def f(params):
        traces.append(1)
        return params["w_a"] * 2.0 + params["w_b"]

    a = f(rd.config_params(_Cfg(), ("w_a", "w_b")))
    b = f(rd.config_params(_Cfg(w_a=4.0, w_b=1.0), ("w_a", "w_b")))
    assert (float(a), float(b)) == (3.0, 9.0) and len(traces) == 1


@pytest.mark.parametrize(("name", "match"), [("w_c", "no option 'w_c'"),
                                             ("flag", "cannot be a param"),
                                             ("mode", "cannot be a param")])
def test_config_params_refuses_non_numbers_and_unknown_options(name, match):
    with pytest.raises(ConfigError, match=match):
        rd.config_params(_Cfg(), ("w_a", name))


# --------------------------------------------------------------------------- rules_sampler
RULES = ({"field": "body_mass", "rows": ["box"], "mode": "scale", "low": 0.8, "high": 1.2,
          "also_scale": [{"field": "body_inertia"}]},
         {"field": "pair_solref", "cols": [0], "mode": "set", "low": 0.01, "high": 0.03,
          "per": "row"})


@pytest.fixture(scope="module")
def pivot_model():
    return rd.package_model("riskdr_pivot", "pivot.xml", 0.01)


def test_rules_sampler_draws_what_uniform_draws(pivot_model):
    mine = rd.rules_sampler("mine", RULES, summary="box mass, tau")
    ref = rd.load("samplers", "uniform", rules=[dict(r) for r in RULES])
    key = jax.random.PRNGKey(7)
    a, b = mine.sample(key, pivot_model, 5), ref.sample(key, pivot_model, 5)
    assert set(a) == set(b) == {"body_mass", "body_inertia", "pair_solref"}
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    assert (mine.name, mine.summary) == ("mine", "box mass, tau")


def test_rules_sampler_describes_under_its_name():
    text = rd.rules_sampler("mine", RULES, note="a note").describe()
    assert text.startswith("mine: per domain, independently:")
    assert "uniform" not in text and text.endswith("\na note")
    assert text.count("\n") == len(RULES) + 1
    empty = rd.rules_sampler("mine", (), note="a note").describe()
    assert empty == "mine: no randomization (nominal model)"


def test_rules_sampler_refuses_a_bad_rule_in_one_line():
    with pytest.raises(ConfigError, match=r"rules\.0: body_mass: high") as err:
        rd.rules_sampler("mine", [{"field": "body_mass", "mode": "scale", "low": 2.0,
                                   "high": 1.0}])
    assert "\n" not in str(err.value)


# ------------------------------------------------------------- package_model, check_joints
def test_package_model_sets_the_timestep(pivot_model):
    assert isinstance(pivot_model, mujoco.MjModel)
    assert pivot_model.opt.timestep == 0.01
    assert rd.package_model("riskdr_pivot", "pivot.xml", 0.002).opt.timestep == 0.002
    for bad in (0.0, -0.01):
        with pytest.raises(ValueError, match="timestep must be positive"):
            rd.package_model("riskdr_pivot", "pivot.xml", bad)
    with pytest.raises(FileNotFoundError):
        rd.package_model("riskdr_pivot", "no_such.xml")


def test_check_joints(pivot_model):
    joints = ("box_x", "box_z", "box_pitch", "pusher_x", "pusher_z")
    rd.check_joints(pivot_model, joints, nu=2, what="pivot")
    for bad, nu in [(joints[::-1], 2), (joints, 3), (joints[:4], 2),
                    (("nope", *joints[1:]), 2)]:
        with pytest.raises(AssertionError, match="unexpected pivot layout"):
            rd.check_joints(pivot_model, bad, nu=nu, what="pivot")
