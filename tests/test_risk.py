"""Risk operators: a conformance suite over every registered ``risk`` plugin, plus property
tests and hand-worked examples of the built-ins (mean, max, min, var, cvar, entropic)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import riskdr_core as rd

RISK_NAMES = rd.names("risk")
BUILTINS = ["mean", "max", "min", "var", "cvar", "entropic"]
SHAPES = [(1, 1), (3, 1), (1, 2), (4, 5), (2, 16)]

PROPS = settings(max_examples=50, deadline=None)


# ------------------------------------------------------------------------------ helpers
def rand_costs(shape, seed=0, scale=10.0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape) * scale, jnp.float32)


def tol(*arrays):
    """float32-tolerant absolute tolerance scaled to the magnitude of the inputs."""
    mag = max(float(np.max(np.abs(np.asarray(a)), initial=0.0)) for a in arrays)
    return 1e-4 + 1e-5 * mag


def close(a, b, *scale):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    atol = tol(a, b, *scale)
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=atol)


def perturb(params):
    """The same pytree with every float leaf changed (kept in a valid range for builtins)."""
    return jax.tree.map(lambda x: jnp.asarray(x) * 0.9, params)


_OPS: dict[str, rd.RiskOperator] = {}


def _op(name):
    if name not in _OPS:
        _OPS[name] = rd.load("risk", name)
    return _OPS[name]


@jax.jit
def _all_builtins(costs, alpha, gamma, sign):
    """Every built-in at once: one compile per cost shape for all property tests."""
    p = {"mean": {}, "max": {}, "min": {}, "var": {"alpha": alpha, "sign": sign},
         "cvar": {"alpha": alpha, "sign": sign}, "entropic": {"gamma": gamma}}
    return {name: _op(name).aggregate(costs, p[name]) for name in BUILTINS}


def agg(name, costs, alpha=0.25, gamma=1.0, sign=1.0):
    """A built-in's ``aggregate`` with explicit params (jitted, shared compile)."""
    f32 = jnp.float32
    out = _all_builtins(jnp.asarray(costs, f32), f32(alpha), f32(gamma), f32(sign))
    return out[name]


UPPER, LOWER = 1.0, -1.0

costs_st = hnp.arrays(
    np.float32,
    st.tuples(st.integers(1, 2), st.integers(1, 8)),
    elements=st.floats(-1e3, 1e3, width=32, allow_nan=False, allow_infinity=False),
)
alpha_st = st.floats(1 / 64, 1.0, width=32)
gamma_st = st.floats(-5.0, 5.0, width=32)
sign_st = st.sampled_from([UPPER, LOWER])


# ---------------------------------------------------------------- conformance (all plugins)
def test_builtins_registered():
    assert set(BUILTINS) <= set(RISK_NAMES)


TUTORIAL = "tutorial:mean_cvar"
"""The risk-plugin tutorial's operator (``examples/riskdr-mean-cvar``), built from its source:
the suite holds it to the rules the tutorial states, installed or not."""


def _tutorial_operator() -> rd.RiskOperator:
    import importlib.util
    from pathlib import Path

    path = (Path(__file__).resolve().parents[1] / "examples" / "riskdr-mean-cvar"
            / "riskdr_mean_cvar" / "__init__.py")
    spec = importlib.util.spec_from_file_location("riskdr_mean_cvar_tutorial", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.mean_cvar()


@pytest.fixture(params=[*RISK_NAMES, TUTORIAL], scope="module")
def op(request):
    return _tutorial_operator() if request.param == TUTORIAL else rd.load("risk", request.param)


_JIT_CACHE: dict[int, object] = {}


def run(op, costs, params=None):
    """``op(costs)`` through one jitted ``aggregate`` per operator (eager JAX is slow)."""
    key = id(op.aggregate)
    if key not in _JIT_CACHE:
        _JIT_CACHE[key] = jax.jit(op.aggregate)
    return _JIT_CACHE[key](jnp.asarray(costs), op.params if params is None else params)


def test_is_risk_operator(op):
    assert isinstance(op, rd.RiskOperator)
    assert isinstance(op.name, str) and op.name
    for leaf in jax.tree.leaves(op.params):
        assert jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.floating), \
            "float hyper-parameters must be float arrays in params"


@pytest.mark.parametrize("shape", SHAPES)
def test_shape_and_jit(op, shape):
    costs = rand_costs(shape, seed=sum(shape))
    jitted = run(op, costs)
    assert jitted.shape == (shape[0],)
    if shape == (4, 5):  # eager JAX compiles every primitive per shape: check one
        close(jitted, op(costs), costs)


def test_param_change_does_not_retrace(op):
    traces = []

    def f(costs, params):
        traces.append(1)  # Python side effect: runs once per trace
        return op.aggregate(costs, params)

    jf = jax.jit(f)
    costs = rand_costs((3, 6))
    a = jf(costs, op.params)
    b = jf(costs, perturb(op.params))
    jax.block_until_ready((a, b))
    assert len(traces) == 1


def test_vmap_over_params(op):
    costs = rand_costs((3, 6), seed=1)
    p1, p2 = op.params, perturb(op.params)
    batch = jax.tree.map(lambda x, y: jnp.stack([jnp.asarray(x), jnp.asarray(y)]), p1, p2)
    if not jax.tree.leaves(batch):  # no params: nothing to map over, vmap must still work
        out = jax.vmap(lambda c: op.aggregate(c, op.params))(jnp.stack([costs, costs]))
        assert out.shape == (2, 3)
        return
    out = jax.vmap(op.aggregate, in_axes=(None, 0))(costs, batch)
    assert out.shape == (2, 3)
    close(out[0], run(op, costs, p1), costs)
    close(out[1], run(op, costs, p2), costs)


def test_permutation_invariant(op):
    costs = rand_costs((4, 7), seed=2)
    perm = np.random.default_rng(3).permutation(7)
    close(run(op, costs[:, perm]), run(op, costs), costs)


@pytest.mark.parametrize("shape", SHAPES)
def test_between_min_and_max(op, shape):
    costs = rand_costs(shape, seed=10 + sum(shape))
    out = np.asarray(run(op, costs))
    t = tol(costs)
    assert np.all(out >= np.asarray(costs.min(axis=1)) - t)
    assert np.all(out <= np.asarray(costs.max(axis=1)) + t)


def test_single_domain_is_identity(op):
    costs = rand_costs((5, 1), seed=4)
    close(run(op, costs), costs[:, 0], costs)


def test_nan_domain_scores_plus_inf(op):
    """The rule: a tape with a NaN domain cost scores exactly ``+inf`` (not NaN, never a
    good score), and the other tapes keep finite scores."""
    costs = jnp.asarray([[jnp.nan, 1.0, 2.0], [1.0, 2.0, 3.0]], jnp.float32)
    out = np.asarray(run(op, costs))
    assert out[0] == math.inf, f"{op.name}: a NaN domain cost gave {out[0]}, not +inf"
    assert np.isfinite(out[1])


def test_call_rejects_wrong_rank(op):
    with pytest.raises(ValueError, match=r"\(K, R\)"):
        op(jnp.ones(3))


# ------------------------------------------------------------------- property tests
@PROPS
@given(costs_st, alpha_st, gamma_st, sign_st)
def test_prop_between_min_and_max(costs, alpha, gamma, sign):
    lo, hi, t = costs.min(axis=1), costs.max(axis=1), tol(costs)
    outs = [agg("mean", costs), agg("max", costs), agg("min", costs),
            agg("var", costs, alpha=alpha, sign=sign), agg("cvar", costs, alpha=alpha, sign=sign),
            agg("entropic", costs, gamma=gamma)]
    for out in outs:
        out = np.asarray(out)
        assert np.all(out >= lo - t) and np.all(out <= hi + t)


@PROPS
@given(costs_st, sign_st)
def test_prop_neutral_parameter_is_mean(costs, sign):
    mean = agg("mean", costs)
    close(mean, costs.mean(axis=1), costs)
    close(agg("cvar", costs, alpha=1.0, sign=sign), mean, costs)
    close(agg("entropic", costs, gamma=0.0), mean, costs)
    close(agg("entropic", costs, gamma=1e-9), mean, costs)
    close(agg("entropic", costs, gamma=-1e-9), mean, costs)


@PROPS
@given(costs_st)
def test_prop_entropic_small_gamma_expansion(costs):
    # ρ_γ ≈ mean + γ var / 2, accurate for |γ| spread ≪ 1 (on both sides of the switch)
    spread = float(costs.max() - costs.min()) + 1e-3
    mean, var = costs.mean(axis=1), costs.var(axis=1)
    for g in (3e-5, 1e-4, 3e-4, 1e-3, -1e-3, -1e-4):
        gamma = g / spread
        close(agg("entropic", costs, gamma=gamma), mean + 0.5 * gamma * var, costs)


@PROPS
@given(costs_st, st.lists(alpha_st, min_size=2, max_size=2))
def test_prop_cvar_monotone_in_alpha(costs, alphas):
    a1, a2 = sorted(alphas)
    t = tol(costs)
    up1, up2 = agg("cvar", costs, alpha=a1, sign=UPPER), agg("cvar", costs, alpha=a2, sign=UPPER)
    lo1, lo2 = agg("cvar", costs, alpha=a1, sign=LOWER), agg("cvar", costs, alpha=a2, sign=LOWER)
    assert np.all(np.asarray(up1) >= np.asarray(up2) - t)  # upper: decreases towards the mean
    assert np.all(np.asarray(lo1) <= np.asarray(lo2) + t)  # lower: increases towards the mean


@PROPS
@given(costs_st, st.lists(gamma_st, min_size=2, max_size=2))
def test_prop_entropic_monotone_in_gamma(costs, gammas):
    g1, g2 = sorted(gammas)
    e1, e2 = agg("entropic", costs, gamma=g1), agg("entropic", costs, gamma=g2)
    assert np.all(np.asarray(e1) <= np.asarray(e2) + tol(costs))


@PROPS
@given(costs_st, st.floats(0.0, 1.0))
def test_prop_extreme_alpha(costs, frac):
    R = costs.shape[1]
    alpha = max(frac / R, 1e-6)  # α ≤ 1/R
    hi, lo = costs.max(axis=1), costs.min(axis=1)
    close(agg("cvar", costs, alpha=alpha, sign=UPPER), hi, costs)
    close(agg("cvar", costs, alpha=alpha, sign=LOWER), lo, costs)
    close(agg("var", costs, alpha=alpha, sign=UPPER), hi, costs)
    close(agg("var", costs, alpha=alpha, sign=LOWER), lo, costs)
    close(agg("var", costs, alpha=1.0, sign=UPPER), lo, costs)
    close(agg("var", costs, alpha=1.0, sign=LOWER), hi, costs)


@PROPS
@given(costs_st, alpha_st)
def test_prop_var_below_cvar(costs, alpha):
    t = tol(costs)
    v, c = agg("var", costs, alpha=alpha, sign=UPPER), agg("cvar", costs, alpha=alpha, sign=UPPER)
    assert np.all(np.asarray(c) >= np.asarray(v) - t)
    v, c = agg("var", costs, alpha=alpha, sign=LOWER), agg("cvar", costs, alpha=alpha, sign=LOWER)
    assert np.all(np.asarray(c) <= np.asarray(v) + t)


@PROPS
@given(costs_st, alpha_st)
def test_prop_var_is_empirical_quantile(costs, alpha):
    R = costs.shape[1]
    k = min(max(math.ceil(round(alpha * R, 4)), 1), R)  # 1-based rank, round-off tolerant
    worst_first = -np.sort(-costs, axis=1)
    close(agg("var", costs, alpha=alpha, sign=UPPER), worst_first[:, k - 1], costs)
    close(agg("var", costs, alpha=alpha, sign=LOWER), np.sort(costs, axis=1)[:, k - 1], costs)


@PROPS
@given(costs_st, alpha_st)
def test_prop_cvar_is_tail_mean(costs, alpha):
    # reference in float64: mean of the αR worst costs, the boundary one weighted fractionally
    R = costs.shape[1]
    t = alpha * R
    w = np.clip(t - np.arange(R), 0.0, 1.0)
    worst_first = -np.sort(-costs.astype(np.float64), axis=1)
    ref = worst_first @ w / w.sum()
    close(agg("cvar", costs, alpha=alpha, sign=UPPER), ref, costs)


@PROPS
@given(costs_st, st.floats(-1e3, 1e3), alpha_st, gamma_st, sign_st)
def test_prop_shift_equivariance(costs, b, alpha, gamma, sign):
    b32 = np.float32(b)
    shifted = costs + b32
    cases = [("mean", {}), ("max", {}), ("min", {}), ("var", dict(alpha=alpha, sign=sign)),
             ("cvar", dict(alpha=alpha, sign=sign)), ("entropic", dict(gamma=gamma))]
    for name, p in cases:
        close(agg(name, shifted, **p), agg(name, costs, **p) + b32, costs, shifted)


@PROPS
@given(costs_st, st.floats(1e-2, 1e2), alpha_st, gamma_st, sign_st)
def test_prop_scale_equivariance(costs, s, alpha, gamma, sign):
    s32 = np.float32(s)
    scaled = costs * s32
    cases = [("mean", {}), ("max", {}), ("min", {}), ("var", dict(alpha=alpha, sign=sign)),
             ("cvar", dict(alpha=alpha, sign=sign))]
    for name, p in cases:
        close(agg(name, scaled, **p), s32 * agg(name, costs, **p), scaled)
    # entropic is not scale equivariant, but ρ_γ(s c) = s ρ_{γ s}(c)
    close(agg("entropic", scaled, gamma=gamma / s32),
          s32 * agg("entropic", costs, gamma=gamma), scaled)


@PROPS
@given(costs_st, alpha_st)
def test_prop_lower_tail_is_mirrored_upper(costs, alpha):
    for name in ("var", "cvar"):
        close(agg(name, costs, alpha=alpha, sign=LOWER),
              -agg(name, -costs, alpha=alpha, sign=UPPER), costs)
    close(agg("min", costs), -agg("max", -costs), costs)


@PROPS
@given(costs_st, gamma_st)
def test_prop_entropic_mirror(costs, gamma):
    close(agg("entropic", costs, gamma=-gamma), -agg("entropic", -costs, gamma=gamma), costs)


# ------------------------------------------------------------------ worked examples
EXAMPLE = jnp.asarray([[1.0, 2.0, 3.0, 10.0], [10.0, 3.0, 1.0, 2.0]])


@pytest.mark.parametrize(("name", "config", "expected"), [
    ("mean", {}, 4.0),
    ("max", {}, 10.0),
    ("min", {}, 1.0),
    ("cvar", dict(alpha=0.5), 6.5),
    ("cvar", dict(alpha=0.375), (10 + 0.5 * 3) / 1.5),
    ("cvar", dict(alpha=0.25), 10.0),
    ("cvar", dict(alpha=1.0), 4.0),
    ("cvar", dict(alpha=0.5, tail="lower"), 1.5),
    ("cvar", dict(alpha=0.375, tail="lower"), (1 + 0.5 * 2) / 1.5),
    ("var", dict(alpha=0.5), 3.0),
    ("var", dict(alpha=0.25), 10.0),
    ("var", dict(alpha=0.26), 3.0),
    ("var", dict(alpha=1.0), 1.0),
    ("var", dict(alpha=0.5, tail="lower"), 2.0),
    ("entropic", dict(gamma=0.0), 4.0),
    ("entropic", dict(gamma=1.0), math.log((math.e + math.e**2 + math.e**3 + math.e**10) / 4)),
    ("entropic", dict(gamma=-2.0),
     -0.5 * math.log((math.exp(-2) + math.exp(-4) + math.exp(-6) + math.exp(-20)) / 4)),
])
def test_worked_example(name, config, expected):
    op = rd.load("risk", name, **config)
    out = jax.jit(op.aggregate)(EXAMPLE, op.params)
    close(out, jnp.full((2,), expected), EXAMPLE)


def test_var_rank_round_off():
    # 0.3 · 10 = 3.0000000000000004 in float64 (and 3.0000001 in float32): rank 3, not 4
    costs = jnp.arange(10.0)[None, ::-1]
    assert float(rd.load("risk", "var", alpha=0.3)(costs)[0]) == 7.0
    assert float(rd.load("risk", "var", alpha=0.3, tail="lower")(costs)[0]) == 2.0
    from riskdr_risk import var_rank
    ranks = [int(var_rank(a, 10)) for a in (0.1, 0.2, 0.3, 0.7, 0.9, 1.0, 0.31, 0.01)]
    assert ranks == [1, 2, 3, 7, 9, 10, 4, 1]


def test_cvar_weights():
    from riskdr_risk import tail_weights
    np.testing.assert_allclose(tail_weights(0.375, 4), [1.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(tail_weights(1.0, 3), [1.0, 1.0, 1.0])
    assert float(tail_weights(0.0, 3).sum()) > 0  # never 0 / 0


def test_entropic_extreme_gamma_is_stable():
    costs = jnp.asarray([[0.0, 1.0, 1e3], [-1e3, 5.0, 7.0]])
    hi = run(rd.load("risk", "entropic", gamma=1e3), costs)
    lo = run(rd.load("risk", "entropic", gamma=-1e3), costs)
    assert np.all(np.isfinite(hi)) and np.all(np.isfinite(lo))
    close(hi, costs.max(axis=1) - math.log(3) / 1e3, costs)
    close(lo, costs.min(axis=1) + math.log(3) / 1e3, costs)


def test_gradients_finite():
    costs = rand_costs((3, 5), seed=7)
    for name, p in [("cvar", "alpha"), ("var", "alpha"), ("entropic", "gamma")]:
        op = rd.load("risk", name)

        def f(c, x, op=op, p=p):
            return op.aggregate(c, {**op.params, p: x}).sum()

        grad = jax.jit(jax.grad(f, argnums=(0, 1)))
        for x in (0.0, 1e-12, 0.3, 1.0) if name == "entropic" else (0.3, 1.0):
            gc, gx = grad(costs, jnp.float32(x))
            assert np.all(np.isfinite(gc)) and np.isfinite(gx)
    # d/dγ at γ = 0 is var / 2
    op = rd.load("risk", "entropic", gamma=0.0)
    g = jax.jit(jax.grad(lambda x: op.aggregate(costs, {"gamma": x}).sum()))(jnp.float32(0.0))
    close(g, costs.var(axis=1).sum() / 2, costs)


def test_non_finite_costs():
    costs = jnp.asarray([[jnp.nan, 1.0], [jnp.inf, 1.0], [1.0, 2.0]])
    # a NaN domain is never ignored, not even by the optimistic operators
    assert float(rd.load("risk", "min")(costs)[0]) == math.inf
    for name, config in [("mean", {}), ("max", {}), ("min", {}), ("cvar", {}), ("var", {}),
                         ("cvar", dict(tail="lower")), ("var", dict(tail="lower")),
                         ("entropic", {}), ("entropic", dict(gamma=-1.0)),
                         ("entropic", dict(gamma=0.0))]:
        out = np.asarray(run(rd.load("risk", name, **config), costs))
        assert out[0] == math.inf, (name, config)
        assert not np.isnan(out[1]), (name, config)  # +inf is an ordinary worst cost
    # ... so risk-seeking operators may ignore an exploded domain, risk-averse ones may not
    assert float(rd.load("risk", "cvar", tail="lower")(costs)[1]) == 1.0
    assert float(rd.load("risk", "cvar")(costs)[1]) == math.inf
    assert float(rd.load("risk", "entropic", gamma=-1.0)(costs)[1]) == pytest.approx(
        1.0 + math.log(2.0))


def test_integer_costs_promoted():
    out = rd.load("risk", "cvar", alpha=0.5)(jnp.asarray([[1, 2, 3, 10]]))
    assert jnp.issubdtype(out.dtype, jnp.floating)
    close(out, jnp.asarray([6.5]), out)


# ------------------------------------------------------------------------- configs
@pytest.mark.parametrize(("name", "config", "field"), [
    ("cvar", dict(alpha=0.0), "alpha"),
    ("cvar", dict(alpha=1.5), "alpha"),
    ("cvar", dict(alpha=-0.1), "alpha"),
    ("cvar", dict(alpha=float("nan")), "alpha"),
    ("cvar", dict(tail="middle"), "tail"),
    ("cvar", dict(alhpa=0.1), "alhpa"),
    ("var", dict(alpha=0.0), "alpha"),
    ("var", dict(tail="both"), "tail"),
    ("entropic", dict(gamma=float("inf")), "gamma"),
    ("entropic", dict(gamma="big"), "gamma"),
    ("mean", dict(alpha=0.1), "alpha"),
])
def test_bad_config(name, config, field):
    with pytest.raises(rd.ConfigError, match=field):
        rd.load("risk", name, **config)


def test_config_defaults_and_params():
    cvar = rd.load("risk", "cvar")
    assert float(cvar.params["alpha"]) == 0.25 and float(cvar.params["sign"]) == 1.0
    lower = rd.load("risk", "cvar", alpha=0.1, tail="lower")
    assert float(lower.params["sign"]) == -1.0
    assert lower.aggregate is cvar.aggregate  # both tails share one compiled function
    assert float(rd.load("risk", "entropic").params["gamma"]) == 1.0
    assert rd.load("risk", "mean").params == {}


# --------------------------------------------------- extreme float32 costs and R = 0
F32_MAX = float(np.finfo(np.float32).max)
TINY = float(np.float32(1e-30))
huge_costs_st = hnp.arrays(
    np.float32,
    st.tuples(st.integers(1, 2), st.integers(1, 8)),
    # no subnormals: XLA flushes them to zero on the CPU (a 1e-45 cost comes back as 0)
    elements=st.floats(-F32_MAX, F32_MAX, width=32, allow_nan=False, allow_infinity=False,
                       allow_subnormal=False),
)


@PROPS
@given(huge_costs_st, alpha_st, gamma_st | st.floats(-TINY, TINY, width=32), sign_st)
def test_prop_between_min_and_max_over_all_finite_float32(costs, alpha, gamma, sign):
    """min <= rho <= max exactly, for any finite float32 costs (no overflow to inf)."""
    lo, hi = costs.min(axis=1), costs.max(axis=1)
    for name in BUILTINS:
        out = np.asarray(agg(name, costs, alpha=alpha, gamma=gamma, sign=sign))
        assert np.all(np.isfinite(out)), (name, costs, out)
        assert np.all(out >= lo) and np.all(out <= hi), (name, costs, out)


def test_mean_and_entropic_do_not_overflow_at_1e38():
    costs = jnp.full((2, 4), 1e38, jnp.float32).at[1].set(jnp.float32(3e38))
    for name in ("mean", "entropic"):
        np.testing.assert_allclose(np.asarray(_op(name)(costs)), [1e38, 3e38], rtol=1e-6)


@pytest.mark.parametrize("name", BUILTINS)
def test_no_domains_is_refused_consistently(name):
    """R = 0 (the nominal model) reaches an operator as one domain; (K, 0) is an error."""
    with pytest.raises(ValueError, match=r"at least one domain|R >= 1"):
        _op(name)(jnp.zeros((3, 0)))
    with pytest.raises(ValueError, match="at least one domain"):
        jax.jit(lambda c: _op(name).aggregate(c, _op(name).params))(jnp.zeros((3, 0)))
