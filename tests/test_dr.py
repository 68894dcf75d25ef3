"""The declarative domain sampler (riskdr_dr, ``riskdr.samplers: uniform``) on real models.

Small MJCF models built here; every draw goes through the registry like a user's config.
"""

from __future__ import annotations

import tomllib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mujoco import mjx

import riskdr_core as rd

XML = """<mujoco>
  <option timestep="0.01" integrator="implicitfast"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 .1"/>
    <camera name="cam" pos="0 -2 1"/>
    <body name="box" pos="0 0 .1">
      <freejoint/>
      <geom name="box_geom" type="box" size=".1 .1 .1" mass="1"/>
    </body>
    <body name="arm" pos="1 0 .5">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom name="link" type="capsule" fromto="0 0 0 .3 0 0" size=".03" mass="0.5"/>
    </body>
  </worldbody>
  <contact>
    <pair name="box_floor" geom1="box_geom" geom2="floor" friction="1 1 .005 .0001 .0001"/>
    <pair name="link_floor" geom1="link" geom2="floor"/>
  </contact>
  <actuator>
    <velocity name="servo" joint="hinge" kv="10"/>
    <motor name="motor" joint="hinge" gear="2"/>
  </actuator>
</mujoco>"""


@pytest.fixture(scope="module")
def mj():
    return mujoco.MjModel.from_xml_string(XML)


@pytest.fixture(scope="module")
def mx(mj):
    return mjx.put_model(mj)


def sampler(*rules):
    return rd.load("samplers", "uniform", rules=list(rules))


def draw(rules, model, num=2, seed=7):
    s = sampler(*rules)
    return {k: np.asarray(v) for k, v in s.sample(jax.random.key(seed), model, num).items()}


# --------------------------------------------------------- the `uniform` schema, bit for bit
# Recorded from the sampler as it was inside the Push-T package, same rules, key(7), num=2.
LEGACY_RULES = [
    dict(field="pair_friction", rows=["box_floor", "link_floor"], cols=[0, 1], low=0.5,
         high=1.5),
    dict(field="pair_solref", cols=[0], low=0.01, high=0.03, per="row"),
    dict(field="body_mass", mode="scale", low=0.8, high=1.2,
         also_scale=[{"field": "body_inertia"}]),
    dict(field="actuator_gainprm", rows=["servo"], cols=[0], mode="scale", low=0.8, high=1.2,
         also_scale=[{"field": "actuator_biasprm", "cols": [2]}]),
    dict(field="geom_friction", rows=[1, "link"], cols=[0, 2], low=0.1, high=0.9,
         per="element"),
    dict(field="geom_friction", rows=["link"], mode="scale", low=1.5, high=2.5, per="field"),
    dict(field="dof_damping", low=0.0, high=1.0, per="field"),
]
LEGACY = {
    "pair_friction": [1.3673704862594604, 1.0563143491744995, 0.8006770610809326,
                      0.8324905633926392],  # [:, :, :2], equal over the two cols
    "pair_solref": [0.023502672091126442, 0.02652352675795555, 0.017879733815789223,
                    0.018486401066184044],  # [:, :, 0]
    "body_mass": [0.0, 0.903376579284668, 0.4071957767009735, 0.0, 0.8733105063438416,
                  0.4986129403114319],
    "actuator_gainprm": [8.925336837768555, 1.0, 9.266158103942871, 1.0],  # [:, :, 0]
    "geom_friction": [1.0, 0.004999999888241291, 9.999999747378752e-05, 0.3387613296508789,
                      0.004999999888241291, 0.12717953324317932, 0.6895250082015991,
                      0.011193699203431606, 1.5310829877853394, 1.0, 0.004999999888241291,
                      9.999999747378752e-05, 0.37186965346336365, 0.004999999888241291,
                      0.36864662170410156, 1.4837334156036377, 0.009952719323337078,
                      0.9404727816581726],
    "dof_damping": [0.8582644462585449, 0.8580098152160645],  # one per domain
    "inertia_box": [0.006022510584443808, 0.00582207040861249],  # body 1, all 3 cols
}


@pytest.mark.parametrize("as_mjx", [True, False])
def test_uniform_is_bit_identical_to_the_recorded_sampler(mj, mx, as_mjx):
    th = draw(LEGACY_RULES, mx if as_mjx else mj)
    f32 = lambda v: np.asarray(v, np.float32)  # noqa: E731
    assert set(th) == {"pair_friction", "pair_solref", "body_mass", "body_inertia",
                       "actuator_gainprm", "actuator_biasprm", "geom_friction", "dof_damping"}
    np.testing.assert_array_equal(th["pair_friction"][:, :, 0].ravel(),
                                  f32(LEGACY["pair_friction"]))
    np.testing.assert_array_equal(th["pair_friction"][:, :, 1], th["pair_friction"][:, :, 0])
    np.testing.assert_array_equal(th["pair_solref"][:, :, 0].ravel(), f32(LEGACY["pair_solref"]))
    np.testing.assert_array_equal(th["body_mass"].ravel(), f32(LEGACY["body_mass"]))
    np.testing.assert_array_equal(th["actuator_gainprm"][:, :, 0].ravel(),
                                  f32(LEGACY["actuator_gainprm"]))
    np.testing.assert_array_equal(th["actuator_biasprm"][:, 0, 2],
                                  -th["actuator_gainprm"][:, 0, 0])
    np.testing.assert_array_equal(th["geom_friction"].ravel(), f32(LEGACY["geom_friction"]))
    np.testing.assert_array_equal(th["dof_damping"],
                                  np.repeat(f32(LEGACY["dof_damping"])[:, None], 7, axis=1))
    np.testing.assert_array_equal(th["body_inertia"][:, 1, :],
                                  np.repeat(f32(LEGACY["inertia_box"])[:, None], 3, axis=1))


def test_toml_schema_and_describe(mx):
    cfg = tomllib.loads("""
        [[rules]]
        field = "pair_friction"
        rows = ["box_floor"]
        cols = [0, 1]
        low = 0.5
        high = 1.5

        [[rules]]
        field = "body_mass"
        mode = "scale"
        dist = "loguniform"
        low = 0.5
        high = 2.0
        also_scale = [{ field = "body_inertia" }]

        [[rules]]
        field = "dof_damping"
        mode = "add"
        dist = "normal"
        mean = 0.0
        std = 0.02
        clip = [-0.1, inf]
    """)
    s = rd.load("samplers", "uniform", **cfg)
    text = s.describe()
    for word in ("pair_friction[rows box_floor; cols 0, 1] = U(0.5, 1.5)",
                 "body_mass[all] *= logU(0.5, 2)", "body_inertia[same rows",
                 "dof_damping[all] += N(0, 0.02²) clipped to [-0.1, inf]"):
        assert word in text
    assert set(s.sample(jax.random.key(0), mx, 2)) == {"pair_friction", "body_mass",
                                                      "body_inertia", "dof_damping"}
    assert "no randomization" in sampler().describe()
    assert sampler().sample(jax.random.key(0), mx, 3) == {}


# -------------------------------------------------------------------- distributions
def test_distribution_supports_and_moments(mx, mj):
    n = 4000
    th = draw([dict(field="dof_damping", dist="uniform", low=0.2, high=0.6, per="field"),
               dict(field="body_mass", rows=[1], dist="loguniform", low=0.1, high=10.0),
               dict(field="body_mass", rows=[2], dist="normal", mean=2.0, std=0.5),
               dict(field="geom_friction", cols=[0], dist="normal", mean=1.0, std=1.0,
                    clip=[0.5, 1.5], per="element")], mx, num=n)
    u = th["dof_damping"][:, 0]
    assert u.min() >= 0.2 and u.max() <= 0.6
    assert abs(u.mean() - 0.4) < 0.01 and abs(u.var() - 0.4 ** 2 / 12) < 0.002
    lu = th["body_mass"][:, 1]
    assert lu.min() >= 0.1 and lu.max() <= 10.0
    logs = np.log(lu)  # log of a log-uniform draw is uniform on [log low, log high]
    assert abs(logs.mean()) < 0.1 and abs(logs.var() - np.log(100.0) ** 2 / 12) < 0.1
    assert abs(np.median(lu) - 1.0) < 0.1
    nm = th["body_mass"][:, 2]
    assert abs(nm.mean() - 2.0) < 0.03 and abs(nm.std() - 0.5) < 0.03
    c = th["geom_friction"][:, :, 0]
    assert c.min() == np.float32(0.5) and c.max() == np.float32(1.5)
    assert 0.3 < (c == np.float32(0.5)).mean() < 0.4  # P(N(1, 1) < 0.5) = 0.31
    # per = "element": the geoms draw independently
    assert abs(np.corrcoef(c[:, 0], c[:, 1])[0, 1]) < 0.1


@settings(max_examples=10, deadline=None)
@given(low=st.floats(1e-3, 1e3), ratio=st.floats(1.0, 1e3), seed=st.integers(0, 2 ** 31 - 1))
def test_loguniform_stays_in_bounds(mx, low, ratio, seed):
    high = low * ratio
    th = draw([dict(field="dof_damping", dist="loguniform", low=low, high=high,
                    per="element")], mx, num=64, seed=seed)
    v = th["dof_damping"]
    assert (v >= np.float32(low)).all() and (v <= np.float32(high)).all()


# ------------------------------------------------------------------------ laws
RULE_LAWS = st.sampled_from([
    dict(field="geom_friction", cols=[0], low=0.3, high=0.9),
    dict(field="body_mass", rows=["box", "arm"], dist="loguniform", low=0.5, high=2.0),
    dict(field="dof_damping", dist="normal", mean=0.1, std=0.05, per="element"),
    dict(field="pair_solref", cols=[0], low=0.01, high=0.03, per="field"),
])


@settings(max_examples=10, deadline=None)
@given(rule=RULE_LAWS, seed=st.integers(0, 2 ** 31 - 1))
def test_scale_by_one_is_identity_and_per_key_deterministic(mx, rule, seed):
    one = dict(field=rule["field"], mode="scale", low=1.0, high=1.0)
    base = draw([rule], mx, seed=seed)
    again = draw([rule], mx, seed=seed)
    scaled = draw([rule, one], mx, seed=seed)
    for k in base:
        np.testing.assert_array_equal(base[k], again[k])
        np.testing.assert_array_equal(base[k], scaled[k])
    other = draw([rule], mx, seed=seed + 1)
    assert not np.array_equal(base[rule["field"]], other[rule["field"]])
    # scaling a nominal field by 1 leaves it nominal
    nominal = np.asarray(getattr(mx, rule["field"]))
    np.testing.assert_array_equal(draw([one], mx, seed=seed)[rule["field"]][0], nominal)


@settings(max_examples=10, deadline=None)
@given(a=st.floats(0.1, 1.0), b=st.floats(0.5, 2.0), seed=st.integers(0, 2 ** 31 - 1))
def test_set_then_scale_composes(mx, a, b, seed):
    set_rule = dict(field="geom_friction", rows=["link"], cols=[0], low=a, high=a + 0.5)
    th = draw([set_rule, dict(field="geom_friction", rows=["link"], cols=[0], mode="scale",
                              low=b, high=b)], mx, seed=seed)
    only = draw([set_rule], mx, seed=seed)
    np.testing.assert_allclose(th["geom_friction"][:, 2, 0], only["geom_friction"][:, 2, 0] * b,
                               rtol=1e-6)
    added = draw([set_rule, dict(field="geom_friction", rows=["link"], cols=[0], mode="add",
                                 low=b, high=b)], mx, seed=seed)
    np.testing.assert_allclose(added["geom_friction"][:, 2, 0],
                               only["geom_friction"][:, 2, 0] + b, rtol=1e-6)
    assert (only["geom_friction"][:, 2, 0] >= np.float32(a)).all()


@settings(max_examples=10, deadline=None)
@given(per=st.sampled_from(["element", "row", "field"]), seed=st.integers(0, 2 ** 31 - 1))
def test_per_shares_draws(mx, per, seed):
    th = draw([dict(field="geom_friction", cols=[0, 1], low=0.0, high=1.0, per=per)], mx,
              num=3, seed=seed)["geom_friction"][:, :, :2]
    nominal = np.asarray(mx.geom_friction)
    if per == "field":
        np.testing.assert_array_equal(th, np.broadcast_to(th[:, :1, :1], th.shape))
    elif per == "row":
        np.testing.assert_array_equal(th, np.broadcast_to(th[:, :, :1], th.shape))
        assert len(np.unique(th[:, :, 0])) == th[:, :, 0].size
    else:
        assert len(np.unique(th)) == th.size
    full = draw([dict(field="geom_friction", cols=[0, 1], low=0.0, high=1.0, per=per)], mx,
                num=3, seed=seed)["geom_friction"]
    np.testing.assert_array_equal(full[:, :, 2], np.broadcast_to(nominal[:, 2], (3, 3)))


@settings(max_examples=10, deadline=None)
@given(modes=st.lists(st.sampled_from(["set", "scale", "add"]), min_size=1, max_size=3),
       seed=st.integers(0, 2 ** 31 - 1))
def test_coupled_inertia_follows_mass(mx, mj, modes, seed):
    params = {"set": dict(low=0.2, high=3.0), "scale": dict(low=0.5, high=2.0),
              "add": dict(low=-0.1, high=0.4)}
    rules = [dict(field="body_mass", rows=["box", "arm"], mode=m, per="row",
                  also_scale=[{"field": "body_inertia"}], **params[m]) for m in modes]
    th = draw(rules, mx, num=8, seed=seed)
    mass, inertia = th["body_mass"], th["body_inertia"]
    # inertia / mass stays the nominal ratio for every body, whatever the modes
    ratio = mj.body_inertia[1:] / mj.body_mass[1:, None]
    np.testing.assert_allclose(inertia[:, 1:] / mass[:, 1:, None],
                               np.broadcast_to(ratio, (8, 2, 3)), rtol=2e-5)
    assert (mass[:, 0] == 0).all() and (inertia[:, 0] == 0).all()  # the world body


def test_actuator_bias_follows_gain(mx):
    for mode, kw in (("scale", dict(low=0.5, high=1.5)), ("set", dict(low=5.0, high=20.0)),
                     ("add", dict(low=-2.0, high=2.0))):
        th = draw([dict(field="actuator_gainprm", rows=["servo"], cols=[0], mode=mode,
                        also_scale=[{"field": "actuator_biasprm", "cols": [2]}], **kw)],
                  mx, num=50)
        g, b = th["actuator_gainprm"], th["actuator_biasprm"]
        np.testing.assert_allclose(b[:, 0, 2], -g[:, 0, 0], rtol=1e-6)
        np.testing.assert_array_equal(g[:, 1], np.broadcast_to(mx.actuator_gainprm[1], (50, 10)))
        np.testing.assert_array_equal(b[:, :, [0, 1, *range(3, 10)]], 0.0)


# ------------------------------------------------------------------ jit, vmap, physics
def test_jit_and_vmap_over_keys(mx):
    s = sampler(LEGACY_RULES[2], LEGACY_RULES[4],
                dict(field="dof_damping", dist="normal", mean=1.0, std=0.1))
    eager = s.sample(jax.random.key(3), mx, 4)
    jitted = jax.jit(s.sample, static_argnums=2)(jax.random.key(3), mx, 4)
    keys = jax.random.split(jax.random.key(3), 2)
    batched = jax.vmap(lambda k: s.sample(k, mx, 4))(keys)
    one = s.sample(keys[1], mx, 4)
    for f in eager:
        np.testing.assert_allclose(np.asarray(jitted[f]), np.asarray(eager[f]), rtol=1e-6)
        assert batched[f].shape == (2, *eager[f].shape)
        np.testing.assert_allclose(np.asarray(batched[f][1]), np.asarray(one[f]), rtol=1e-6)


def test_theta_applied_to_mjmodel_changes_the_physics(mj):
    th = draw([dict(field="body_mass", rows=["arm"], mode="scale", low=2.0, high=2.0,
                    also_scale=[{"field": "body_inertia"}]),
               dict(field="dof_damping", rows=[6], mode="set", low=1.0, high=1.0)], mj, num=1)
    m = mujoco.MjModel.from_xml_string(XML)
    for k, v in th.items():
        getattr(m, k)[...] = v[0]
    np.testing.assert_allclose(m.body_mass[2], 2 * mj.body_mass[2], rtol=1e-6)
    np.testing.assert_allclose(m.body_inertia[2], 2 * mj.body_inertia[2], rtol=1e-6)
    assert m.dof_damping[6] == 1.0 and m.dof_damping[5] == mj.dof_damping[5]

    def accel(model):  # the arm at rest without gravity, torqued: qacc = tau / I_hinge
        model = mujoco.MjModel.from_xml_string(XML) if model is None else model
        model.opt.gravity[:] = 0.0
        d = mujoco.MjData(model)
        d.qfrc_applied[6] = 0.01
        mujoco.mj_forward(model, d)
        return d.qacc[6]
    np.testing.assert_allclose(accel(m), 0.5 * accel(None), rtol=1e-5)


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize("rule, msg", [
    (dict(field="geom_frictoin", low=0.0, high=1.0),
     "rules[0].field 'geom_frictoin': no such float field; did you mean 'geom_friction'?"),
    (dict(field="geom_type", low=0.0, high=1.0),
     "rules[0].field 'geom_type' has dtype int32: only float fields"),
    (dict(field="pair_friction", rows=["nope"], low=0.0, high=1.0),
     "rules[0].rows: no pair named 'nope'; known: box_floor, link_floor"),
    (dict(field="pair_friction", rows=[9], low=0.0, high=1.0),
     "rules[0].rows: row 9 out of range for 'pair_friction' with 2 rows"),
    (dict(field="qpos0", rows=["hinge"], low=0.0, high=1.0),
     "rules[0].rows: rows of 'qpos0' cannot be given by name"),
    (dict(field="dof_damping", rows=["hing"], low=0.0, high=1.0),
     "rules[0].rows: no joint named 'hing'; known: hinge"),
    (dict(field="geom_friction", cols=[3], low=0.0, high=1.0),
     "rules[0].cols: col 3 out of range for 'geom_friction' with 3 cols (0..2)"),
    (dict(field="body_mass", cols=[0], low=0.0, high=1.0), "rules[0].cols: 'body_mass' is 1-D"),
    (dict(field="pair_friction", mode="scale", per="element", low=1.0, high=2.0,
          also_scale=[{"field": "pair_solref"}]), "rules[0].also_scale: needs one factor per row"),
    (dict(field="geom_friction", mode="set", low=1.0, high=2.0,
          also_scale=[{"field": "geom_solref"}]), "(one col)"),
    (dict(field="body_mass", mode="scale", low=1.0, high=2.0,
          also_scale=[{"field": "jnt_stiffness"}]),
     "rules[0].also_scale[0].field 'jnt_stiffness' has 2 rows, 'body_mass' has 3"),
    (dict(field="body_mass", mode="scale", low=1.0, high=2.0,
          also_scale=[{"field": "body_inertia", "cols": [5]}]), "rules[0].also_scale[0].cols"),
])
def test_model_errors_are_one_line(mx, rule, msg):
    ok = dict(field="dof_damping", low=0.0, high=1.0)
    with pytest.raises(rd.ConfigError) as err:
        sampler(ok, rule).sample(jax.random.key(0), mx, 2)
    text = str(err.value).replace("rules[1]", "rules[0]")
    assert msg in text and "\n" not in text


JOINTS = """<mujoco><worldbody>
  <body name="a"><freejoint name="free"/><geom size="0.1"/>
    <body name="b" pos="0.3 0 0"><joint name="ball" type="ball" damping="0.2"/>
      <geom size="0.05"/>
      <body name="c" pos="0.2 0 0"><joint name="hinge" axis="0 0 1" frictionloss="0.3"/>
        <geom size="0.02"/></body></body></body>
</worldbody></mujoco>"""


@pytest.mark.parametrize("kind", ["MjModel", "mjx.Model"])
def test_dof_rows_by_joint_name(kind):
    """A joint's name selects its dofs' rows of a ``dof_*`` field: six for a free joint,
    three for a ball, one for a hinge; the other rows keep their nominal values."""
    m = mujoco.MjModel.from_xml_string(JOINTS)
    model = m if kind == "MjModel" else mjx.put_model(m)
    rules = [dict(field="dof_damping", rows=["ball"], mode="set", low=1.0, high=2.0),
             dict(field="dof_frictionloss", rows=["hinge", "free"], mode="scale", low=2.0,
                  high=3.0, per="field"),
             dict(field="dof_armature", rows=["hinge"], mode="set", low=0.01, high=0.02)]
    theta = jax.jit(lambda k: sampler(*rules).sample(k, model, 3))(jax.random.key(1))
    damping = np.asarray(theta["dof_damping"])
    assert damping.shape == (3, 10)
    assert np.all((damping[:, 6:9] >= 1.0) & (damping[:, 6:9] <= 2.0))
    np.testing.assert_array_equal(damping[:, [*range(6), 9]], 0.0)
    friction = np.asarray(theta["dof_frictionloss"])
    assert np.all((friction[:, 9] >= 0.6) & (friction[:, 9] <= 0.9))  # 0.3 x U(2, 3)
    np.testing.assert_array_equal(friction[:, :9], 0.0)  # scale of a zero stays zero
    armature = np.asarray(theta["dof_armature"])
    assert np.all((armature[:, 9] >= 0.01) & (armature[:, 9] <= 0.02))
    np.testing.assert_array_equal(armature[:, :9], 0.0)


def test_three_d_field_is_refused(mx):
    assert np.ndim(mx.cam_mat0) == 3  # MJX keeps camera frames as (ncam, 3, 3)
    with pytest.raises(rd.ConfigError, match=r"rules\[0\].field 'cam_mat0' has shape "
                                             r"\(1, 3, 3\): only 1-D and 2-D"):
        sampler(dict(field="cam_mat0", low=0.0, high=1.0)).sample(jax.random.key(0), mx, 2)


@pytest.mark.parametrize("rule, err", [
    ({"field": "pair_friction", "low": 2.0, "high": 1.0}, "high"),
    ({"field": "body_mass", "low": 1.0, "high": 2.0, "bogus": 1}, "unknown key"),
    ({"field": "body_mass", "low": 1.0, "high": 2.0, "per": "domain"}, "per"),
    ({"field": "body_mass", "low": 1.0, "high": 2.0, "mode": "mul"}, "mode"),
    ({"field": "body_mass", "low": 1.0, "high": float("inf")}, "finite"),
    ({"field": "body_mass", "dist": "loguniform", "low": 0.0, "high": 1.0}, "0 < low"),
    ({"field": "body_mass", "dist": "normal", "low": 0.0, "high": 1.0}, "needs mean and std"),
    ({"field": "body_mass", "dist": "normal", "mean": 1.0, "std": -1.0}, "std"),
    ({"field": "body_mass", "mean": 1.0, "std": 1.0}, "needs high and low"),
    ({"field": "body_mass", "low": 0.0, "high": 1.0, "clip": [0, 1]}, "not clip"),
    ({"field": "body_mass", "dist": "normal", "mean": 1.0, "std": 1.0, "clip": [2, 1]},
     "min <= max"),
    ({"field": "body_mass", "low": 1.0, "high": 2.0,
      "also_scale": [{"field": "body_mass"}]}, "distinct"),
])
def test_rule_schema_errors(rule, err):
    with pytest.raises(rd.ConfigError, match=err) as exc:
        rd.load("samplers", "uniform", rules=[rule])
    assert "\n" not in str(exc.value) and "rules.0" in str(exc.value)


def test_traced_model_values(mx):
    # the model can be a jit argument: only its names and shapes are static
    s = sampler(dict(field="body_mass", rows=["box"], mode="scale", low=2.0, high=2.0))
    out = jax.jit(lambda m: s.sample(jax.random.key(0), m, 2)["body_mass"])(mx)
    np.testing.assert_allclose(np.asarray(out[:, 1]), 2 * np.asarray(mx.body_mass[1]))
    assert jnp.issubdtype(out.dtype, jnp.floating)


def test_docs_examples_load():
    from pathlib import Path

    page = (Path(__file__).parents[1] / "docs" / "dr.md").read_text()
    blocks = [b.split("```")[0] for b in page.split("```toml\n")[1:]]
    assert len(blocks) >= 4
    for block in blocks:
        data = tomllib.loads(block)
        rules = data["sampler"]["config"]["rules"] if "sampler" in data else data["rules"]
        assert rd.load("samplers", "uniform", rules=rules).describe().count("\n") == len(rules)
