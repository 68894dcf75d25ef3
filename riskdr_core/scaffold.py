"""``riskdr new-plugin``: generate a working plugin package.

:func:`new_plugin` writes ``OUT/riskdr-<name>/``::

    pyproject.toml          distribution riskdr-<name>, its entry point(s) in riskdr's groups
    README.md               install, test, use
    riskdr_<name>/          the plugin: a small but real implementation (see KINDS)
    tests/test_<name>.py    pytest: protocol, numerics, registration

Kinds and what the generated plugin does:

* ``risk``: ``ρ(c) = (1 − β) mean_r c_r + β max_r c_r`` with a traced ``beta``;
* ``weights``: linear-rank weights ``g_k = max(0, 1 − r_k / (ρK))`` with a traced ``ρ``;
* ``spc``: Eq. (3) (``riskdr_spc.make_weighted``) with a softmax weight whose temperature is
  relative to the spread of the scores (``exp(−(s − min s) / (λ (max s − min s)))``);
* ``task``: a point mass driven by two velocity servos to the origin, with its own MJCF
  model, costs, initial states and a domain sampler written as rules of the generic
  ``uniform`` sampler (registered under ``riskdr.tasks`` and ``riskdr.samplers``).

Install it (``pip install -e OUT/riskdr-<name>``) and it works everywhere by name.
"""

from __future__ import annotations

import keyword
import re
from pathlib import Path
from string import Template

from riskdr_core.errors import ConfigError

KINDS: dict[str, str] = {
    "risk": "risk operator (riskdr.risk): a weighted mean-max mixture",
    "weights": "SPC update weight (riskdr.weights): linear-rank weights",
    "spc": "SPC algorithm (riskdr.spc): Eq. (3) with a scale-free softmax weight",
    "task": "task + domain sampler (riskdr.tasks, riskdr.samplers): a point mass",
}
"""Kinds of plugin :func:`new_plugin` can generate, with a one-line description."""

GROUPS: dict[str, tuple[str, ...]] = {"risk": ("risk",), "weights": ("weights",),
                                      "spc": ("spc",), "task": ("tasks", "samplers")}

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def check_name(name: str) -> None:
    """Raise :class:`ConfigError` unless ``name`` can name a plugin and a Python package."""
    if not _NAME.match(name) or keyword.iskeyword(name) or name.endswith("_"):
        raise ConfigError(
            f"plugin name {name!r} is not a lowercase Python identifier (letters, digits and "
            "underscores, starting with a letter, e.g. 'mean_max'); it names the entry "
            "point and the package riskdr_<name>")


def check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ConfigError(f"unknown plugin kind {kind!r}; kinds: {', '.join(KINDS)}")


def _check_free(kind: str, name: str) -> None:
    from riskdr_core import registry

    for group in GROUPS[kind]:
        taken = [i for i in registry.available(group) if i.name == name]
        if taken:
            who = taken[0]
            raise ConfigError(
                f"a {group} plugin named {name!r} is already registered by "
                f"{who.distribution} {who.version}; choose another name (or uninstall it)")


def package_dir(name: str, out: str | Path = ".") -> Path:
    """Where :func:`new_plugin` writes the package of ``name``."""
    return Path(out) / f"riskdr-{name.replace('_', '-')}"


def render(kind: str, name: str) -> dict[str, str]:
    """The generated files of a plugin package: relative path -> text (writes nothing)."""
    check_kind(kind)
    check_name(name)
    pkg = f"riskdr_{name}"
    camel = "".join(p.capitalize() for p in name.split("_"))
    subs = {"name": name, "pkg": pkg, "dist": f"riskdr-{name.replace('_', '-')}",
            "Camel": camel, "kind": kind, "what": KINDS[kind]}
    t = _TEMPLATES[kind]
    files = {
        "pyproject.toml": _PYPROJECT[kind],
        "README.md": _README + t["readme"],
        f"{pkg}/__init__.py": t["module"],
        f"tests/test_{name}.py": t["test"],
    }
    files.update(t.get("extra", {}))
    out = {}
    for path, text in files.items():
        out[Template(path).substitute(subs)] = Template(text).substitute(subs)
    return out


def new_plugin(kind: str, name: str, out: str | Path = ".") -> Path:
    """Generate a plugin package of ``kind`` named ``name`` in ``out``; returns its directory.

    Raises:
      ConfigError: unknown kind, a name that is not a lowercase identifier, a name already
        registered in the kind's group, or a target directory that exists and is not empty.
    """
    files = render(kind, name)
    _check_free(kind, name)
    root = package_dir(name, out)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ConfigError(f"{str(root)!r} already exists and is not an empty directory; "
                          "remove it or pass another --out")
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


# ----------------------------------------------------------------------------- templates
_PYPROJECT_HEAD = """\
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "$dist"
version = "0.1.0"
description = "A riskdr plugin: $what"
requires-python = ">=3.11"
dependencies = ["riskdr"]

[project.optional-dependencies]
test = ["pytest>=8"]

"""

_PYPROJECT_TAIL = """
[tool.setuptools]
packages = ["$pkg"]

[tool.pytest.ini_options]
testpaths = ["tests"]
"""

_PYPROJECT = {
    "risk": _PYPROJECT_HEAD + """\
# riskdr finds the plugin through this entry point (no import until a config names it).
[project.entry-points."riskdr.risk"]
$name = "$pkg:$name"
""" + _PYPROJECT_TAIL,
    "weights": _PYPROJECT_HEAD + """\
# riskdr finds the plugin through this entry point (no import until a config names it).
[project.entry-points."riskdr.weights"]
$name = "$pkg:$name"
""" + _PYPROJECT_TAIL,
    "spc": _PYPROJECT_HEAD + """\
# riskdr finds the plugin through this entry point (no import until a config names it).
[project.entry-points."riskdr.spc"]
$name = "$pkg:$name"
""" + _PYPROJECT_TAIL,
    "task": _PYPROJECT_HEAD + """\
# A task and its default domain sampler, under the same name in two groups.
[project.entry-points."riskdr.tasks"]
$name = "$pkg:task"

[project.entry-points."riskdr.samplers"]
$name = "$pkg:sampler"
""" + _PYPROJECT_TAIL + """
[tool.setuptools.package-data]
$pkg = ["*.xml"]
""",
}

_README = """\
# $dist

A riskdr plugin ($what), generated by `riskdr new-plugin $kind $name`.

```bash
pip install -e . && python -m pytest -q       # install (registers the entry point), test
riskdr list-plugins --json | grep $name       # it is registered
```

"""

_RISK_MODULE = '''\
r"""$name: a risk operator for riskdr.

``ρ(c) = (1 − β) · mean_r c_r + β · max_r c_r`` over the ``R`` per-domain total costs of
each tape: ``β = 0`` is the mean (risk-neutral), ``β = 1`` the worst case (risk-averse).
``β`` is a traced param (``params["beta"]``): changing it never recompiles and it can be
``vmap``-ed over. A tape with a NaN domain cost scores ``+inf`` (ranks last).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from pydantic import Field
from riskdr_core import PluginConfig, RiskOperator, plugin


class ${Camel}Config(PluginConfig):
    """Config of ``$name``."""

    beta: float = Field(0.5, ge=0.0, le=1.0, description="weight β of the worst case")


def aggregate(costs: jax.Array, params: dict) -> jax.Array:
    """``(K, R) -> (K,)``: ``(1 − β) mean + β max`` over the domain axis."""
    c = jnp.asarray(costs, jnp.result_type(float))
    beta = jnp.asarray(params["beta"], c.dtype)
    out = (1.0 - beta) * jnp.mean(c, axis=-1) + beta * jnp.max(c, axis=-1)
    return jnp.where(jnp.any(jnp.isnan(c), axis=-1), jnp.inf, out)


@plugin(${Camel}Config, summary="(1 − β)·mean + β·max over domains")
def $name(config: ${Camel}Config) -> RiskOperator:
    """(1 − β)·mean + β·max over domains."""
    return RiskOperator(name="$name", aggregate=aggregate,
                        params={"beta": jnp.asarray(config.beta, jnp.float32)},
                        summary=f"(1 − β)·mean + β·max, β = {config.beta:g}")
'''

_RISK_TEST = '''\
"""Tests of the $name risk operator (run after `pip install -e .`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import riskdr_core as rd

from $pkg import aggregate


def test_registered_and_loadable():
    assert "$name" in rd.names("risk"), "not registered: run `pip install -e .` first"
    op = rd.load("risk", "$name", beta=0.25)
    assert float(op.params["beta"]) == 0.25
    with pytest.raises(rd.ConfigError):
        rd.load("risk", "$name", beta=2.0)


def test_limits_and_bounds():
    costs = jax.random.uniform(jax.random.PRNGKey(0), (16, 5))
    mean, worst = costs.mean(1), costs.max(1)
    np.testing.assert_allclose(aggregate(costs, {"beta": 0.0}), mean, rtol=1e-6)
    np.testing.assert_allclose(aggregate(costs, {"beta": 1.0}), worst, rtol=1e-6)
    mid = aggregate(costs, {"beta": 0.5})
    assert mid.shape == (16,)
    assert bool(jnp.all((mid >= costs.min(1) - 1e-6) & (mid <= worst + 1e-6)))
    perm = costs[:, ::-1]
    np.testing.assert_allclose(aggregate(perm, {"beta": 0.5}), mid, rtol=1e-6)
    op = rd.load("risk", "$name", beta=1.0)
    assert op(jnp.array([[3.0]])).tolist() == [3.0]  # R = 1: the cost itself


def test_params_are_traced():
    traces = []

    @jax.jit
    def f(costs, params):
        traces.append(1)
        return aggregate(costs, params)

    costs = jnp.ones((4, 3))
    for beta in (0.1, 0.5, 0.9):
        f(costs, {"beta": jnp.float32(beta)})
    assert len(traces) == 1
    batched = jax.vmap(aggregate, in_axes=(None, 0))(costs, {"beta": jnp.linspace(0, 1, 3)})
    assert batched.shape == (3, 4)


def test_nan_scores_inf():
    out = aggregate(jnp.array([[1.0, jnp.nan], [1.0, 2.0]]), {"beta": 0.5})
    assert out[0] == jnp.inf and jnp.isfinite(out[1])
'''

_RISK_README = """\
$name maps per-domain total costs `(K, R)` to `(1 − β)·mean + β·max`, shape `(K,)`:

```bash
riskdr run --risk $name --set risk.config.beta=0.3 --domains 4 --seconds 2 --out runs/$name
```

```toml
# in a study file: compare it with the built-ins (one compile per R for all of them)
[study.grid]
"episode.domains" = [4, 16]
risk = ["mean", "max", "$name:beta=0.5"]
```
"""

_WEIGHTS_MODULE = '''\
r"""$name: an SPC update weight g for riskdr.

Linear-rank weights: with ``r_k`` the rank of score ``s_k`` (0 = lowest) and ``ρ`` the
fraction of samples that get a positive weight::

    g_k = max(0, 1 − r_k / max(ρK, 1))

Only the order of the scores matters. Non-finite scores get weight 0. ``ρ`` is a traced param
(``params["elite_fraction"]``). Use it with the built-in ``weighted`` algorithm:
``algorithm = {name = "weighted", config = {weight = "$name"}}``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from pydantic import Field
from riskdr_core import PluginConfig, UpdateWeight, plugin
from riskdr_spc.weights import masked_scores, ranks


class ${Camel}Config(PluginConfig):
    """Config of ``$name``."""

    elite_fraction: float = Field(0.25, gt=0.0, le=1.0,
                                  description="ρ: fraction of samples with a positive weight")


def weights(scores: jax.Array, params: dict) -> jax.Array:
    """``(K,) -> (K,)`` non-negative weights, 1 for the best sample."""
    key, finite = masked_scores(scores)
    width = jnp.maximum(jnp.asarray(params["elite_fraction"], key.dtype) * key.shape[0], 1.0)
    w = 1.0 - ranks(key).astype(key.dtype) / width
    return jnp.where(finite, jnp.maximum(w, 0.0), 0.0)


@plugin(${Camel}Config, summary="linear-rank weights of the ρK best samples")
def $name(config: ${Camel}Config) -> UpdateWeight:
    """Linear-rank weights of the ρK best samples."""
    return UpdateWeight(name="$name", weights=weights,
                        params={"elite_fraction": jnp.asarray(config.elite_fraction,
                                                              jnp.float32)},
                        summary="linear-rank weights")
'''

_WEIGHTS_TEST = '''\
"""Tests of the $name update weight (run after `pip install -e .`)."""

import jax
import jax.numpy as jnp
import numpy as np
import riskdr_core as rd

from $pkg import weights


def test_registered_and_loadable():
    assert "$name" in rd.names("weights"), "not registered: run `pip install -e .` first"
    g = rd.load("weights", "$name", elite_fraction=0.5)
    assert float(g.params["elite_fraction"]) == 0.5


def test_rank_weights():
    s = jnp.array([3.0, 1.0, 2.0, 10.0])
    w = weights(s, {"elite_fraction": 0.5})  # width 2: ranks 0, 1 get 1, 0.5
    np.testing.assert_allclose(w, [0.0, 1.0, 0.5, 0.0])
    assert bool(jnp.all(weights(s * 7 + 1, {"elite_fraction": 0.5}) == w))  # order only


def test_non_finite():
    w = weights(jnp.array([jnp.nan, 1.0, jnp.inf]), {"elite_fraction": 1.0})
    assert w[0] == 0 and w[2] == 0 and w[1] > 0
    assert bool(jnp.all(weights(jnp.full(3, jnp.nan), {"elite_fraction": 1.0}) == 0))


def test_with_the_weighted_algorithm():
    algo = rd.load("spc", "weighted", weight="$name", sigma=0.1)
    state = algo.init(jnp.zeros((3, 2)), algo.params)
    samples = algo.ask(jax.random.PRNGKey(0), state, algo.params, 8)
    scores = jnp.sum((samples - 1.0) ** 2, axis=(1, 2))
    new, info = algo.tell(state, samples, scores, algo.params)
    assert info.weights.shape == (8,) and abs(float(info.weights.sum()) - 1.0) < 1e-5
    assert float(jnp.sum((new.mean - 1.0) ** 2)) < float(jnp.sum((state.mean - 1.0) ** 2))
'''

_WEIGHTS_README = """\
$name is an update weight g of Eq. (3); pair it with any risk operator through the built-in
`weighted` algorithm:

```bash
riskdr run --algorithm weighted --set algorithm.config.weight=$name --out runs/$name
```
"""

_SPC_MODULE = '''\
r"""$name: an SPC algorithm for riskdr.

The weighted update of Eq. (3) (``riskdr_spc.make_weighted``) with a softmax weight whose
temperature is relative to the spread of the scores::

    g_k = exp(−(s_k − min s) / (λ · (max s − min s)))

so ``λ`` is unitless (the same ``λ`` works for any cost scale); non-finite scores get 0.
``σ`` and ``λ`` are traced params (``params["sigma"]``, ``params["weight"]["temperature"]``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from pydantic import Field
from riskdr_core import PluginConfig, SPCAlgorithm, UpdateWeight, plugin
from riskdr_spc import make_weighted
from riskdr_spc.weights import masked_scores


class ${Camel}Config(PluginConfig):
    """Config of ``$name``."""

    sigma: float = Field(0.4, ge=0.0, description="sampling std σ of the control knots")
    temperature: float = Field(0.1, gt=0.0,
                               description="λ, relative to the spread of the scores")


def weights(scores: jax.Array, params: dict) -> jax.Array:
    """``(K,) -> (K,)`` softmax weights with a scale-free temperature."""
    key, finite = masked_scores(scores)
    lo = jnp.min(key)
    hi = jnp.max(jnp.where(finite, key, -jnp.inf))
    spread = jnp.where(jnp.isfinite(hi - lo) & (hi > lo), hi - lo, 1.0)
    lam = jnp.asarray(params["temperature"], key.dtype) * spread
    w = jnp.exp(-jnp.where(finite, key - lo, 0.0) / lam)
    return jnp.where(finite, w, 0.0)


def make_weight(temperature: float) -> UpdateWeight:
    return UpdateWeight(name="${name}_softmax", weights=weights,
                        params={"temperature": jnp.asarray(temperature, jnp.float32)})


@plugin(${Camel}Config, summary="Eq. (3) with a scale-free softmax weight")
def $name(config: ${Camel}Config) -> SPCAlgorithm:
    """Eq. (3) with a scale-free softmax weight."""
    return make_weighted(make_weight(config.temperature), sigma=config.sigma, name="$name",
                         summary="softmax-weighted average, temperature relative to spread")
'''

_SPC_TEST = '''\
"""Tests of the $name SPC algorithm (run after `pip install -e .`)."""

import jax
import jax.numpy as jnp
import numpy as np
import riskdr_core as rd


def load(**config):
    assert "$name" in rd.names("spc"), "not registered: run `pip install -e .` first"
    return rd.load("spc", "$name", **config)


def test_ask_shapes_and_nominal_first():
    algo = load(sigma=0.3)
    mean = jnp.ones((4, 2))
    state = algo.init(mean, algo.params)
    samples = algo.ask(jax.random.PRNGKey(0), state, algo.params, 16)
    assert samples.shape == (16, 4, 2)
    np.testing.assert_array_equal(samples[0], mean)


def test_converges_on_a_quadratic():
    algo = load(sigma=0.3, temperature=0.1)
    target = jnp.linspace(-1.0, 1.0, 8).reshape(4, 2)

    def step(state, key):
        samples = algo.ask(key, state, algo.params, 32)
        scores = jnp.sum((samples - target) ** 2, axis=(1, 2))
        return algo.tell(state, samples, scores, algo.params)[0], None

    state = algo.init(jnp.zeros((4, 2)), algo.params)
    final, _ = jax.lax.scan(step, state, jax.random.split(jax.random.PRNGKey(1), 60))
    assert float(jnp.sum((final.mean - target) ** 2)) < 0.1 * float(jnp.sum(target ** 2))


def test_params_are_traced_and_nonfinite_keeps_state():
    algo = load()
    traces = []

    @jax.jit
    def tell(state, samples, scores, params):
        traces.append(1)
        return algo.tell(state, samples, scores, params)

    state = algo.init(jnp.zeros((2, 1)), algo.params)
    samples = algo.ask(jax.random.PRNGKey(0), state, algo.params, 4)
    for lam in (0.05, 0.5):
        params = {**algo.params, "weight": {"temperature": jnp.float32(lam)}}
        tell(state, samples, jnp.arange(4.0), params)
    assert len(traces) == 1
    new, _ = tell(state, samples, jnp.full(4, jnp.nan), algo.params)
    np.testing.assert_array_equal(new.mean, state.mean)
'''

_SPC_README = """\
$name is an SPC algorithm (Eq. (3) with a scale-free softmax weight):

```bash
riskdr run --algorithm $name --set algorithm.config.temperature=0.2 --out runs/$name
```
"""

_TASK_MODULE = '''\
r"""$name: a point-mass task for riskdr, with its own domain sampler.

A point mass on two slide joints is driven by two velocity servos (``|u| <= 1`` m/s) to the
origin. ``qpos = qvel = [x, y]``, ``ctrl = [vx, vy]``. Costs::

    running  = w_p |p|² + w_v |v|² + w_u |u|²
    terminal = w_terminal w_p |p|²

Errors: ``position = |p|``, ``orientation = 0`` (none). The sampler (``riskdr.samplers:
$name``, the task's default) randomizes, per domain: the mass (×U(0.5, 2), inertia along),
each joint's damping (U(0, 1)) and each servo's gain kv (×U(0.8, 1.2), bias along). It is a
generic ``uniform`` sampler (loaded by name) with these rules as defaults, so a config can
replace them (``[sampler] config = { rules = [...] }``).
"""

from __future__ import annotations

from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
import riskdr_core as rd
from pydantic import Field
from riskdr_core import DomainSampler, PluginConfig, Task, plugin


def make_model(timestep: float = 0.01) -> mujoco.MjModel:
    """The nominal model with ``opt.timestep = timestep``."""
    xml = resources.files("$pkg").joinpath("model.xml").read_text()
    model = mujoco.MjModel.from_xml_string(xml)
    model.opt.timestep = float(timestep)
    return model


class ${Camel}Config(PluginConfig):
    """Options of the task: float weights are traced params, the rest is static."""

    w_p: float = Field(1.0, ge=0.0, description="position weight")
    w_v: float = Field(0.01, ge=0.0, description="velocity weight")
    w_u: float = Field(0.01, ge=0.0, description="control weight")
    w_terminal: float = Field(1.0, ge=0.0, description="terminal cost factor")
    start_range: float = Field(0.5, gt=0.0, description="initial x, y ~ U(-r, r) [m]")
    tolerance: float = Field(0.02, gt=0.0, description="goal: |p| below [m]")


def running_cost(qpos, qvel, ctrl, params):
    return (params["w_p"] * jnp.sum(qpos ** 2) + params["w_v"] * jnp.sum(qvel ** 2)
            + params["w_u"] * jnp.sum(ctrl ** 2))


def terminal_cost(qpos, qvel, params):
    del qvel
    return params["w_terminal"] * params["w_p"] * jnp.sum(qpos ** 2)


def errors(qpos, qvel):
    del qvel
    return {"position": jnp.linalg.norm(qpos), "orientation": jnp.zeros(())}


@plugin(${Camel}Config, summary="point mass to the origin (velocity servos)")
def task(config: ${Camel}Config) -> Task:
    """Point mass to the origin (velocity servos)."""
    r, tol = config.start_range, config.tolerance

    def initial_state(key):
        return jax.random.uniform(key, (2,), minval=-r, maxval=r), jnp.zeros((2,))

    def goal_reached(errs):
        return errs["position"] < tol

    params = {k: jnp.asarray(getattr(config, k), jnp.float32)
              for k in ("w_p", "w_v", "w_u", "w_terminal")}
    return Task(name="$name", make_model=make_model, running_cost=running_cost,
                terminal_cost=terminal_cost, initial_state=initial_state, errors=errors,
                goal_reached=goal_reached, params=params, default_sampler="$name",
                summary="point mass to the origin", render_camera="top")


# rules of riskdr's generic `uniform` sampler (its schema: riskdr's docs, dr.md)
RULES = (
    {"field": "body_mass", "rows": ["mass"], "mode": "scale", "low": 0.5, "high": 2.0,
     "also_scale": [{"field": "body_inertia"}]},
    {"field": "dof_damping", "mode": "set", "low": 0.0, "high": 1.0, "per": "row"},
    {"field": "actuator_gainprm", "cols": [0], "mode": "scale", "low": 0.8, "high": 1.2,
     "also_scale": [{"field": "actuator_biasprm", "cols": [2]}]},
)


class ${Camel}SamplerConfig(PluginConfig):
    """The uniform sampler's rules, with this task's as defaults."""

    rules: tuple[dict, ...] = Field(RULES, description="randomization rules")


@plugin(${Camel}SamplerConfig, summary="$name DR: mass, damping, servo gain")
def sampler(config: ${Camel}SamplerConfig) -> DomainSampler:
    """$name DR: mass, damping, servo gain."""
    inner = rd.load("samplers", "uniform", rules=list(config.rules))
    return DomainSampler(name="$name", sample=inner.sample,
                         summary="mass, damping, servo gain",
                         describe=lambda: "$name:" + inner.describe().removeprefix("uniform:"))
'''

_TASK_XML = """\
<mujoco model="$name">
  <!-- A point mass on two slide joints, driven by velocity servos. No contacts. -->
  <option timestep="0.01" integrator="implicitfast"/>
  <visual>
    <global offwidth="320" offheight="240"/>
  </visual>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light pos="0 0 2"/>
    <camera name="top" pos="0 0 2" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" size="1 1 0.1" rgba="0.85 0.85 0.9 1"/>
    <geom name="goal" type="cylinder" size="0.02 0.001" rgba="0.2 0.8 0.2 0.6"/>
    <body name="mass" pos="0 0 0.03">
      <joint name="x" type="slide" axis="1 0 0" damping="0.1"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.1"/>
      <geom name="mass" type="sphere" size="0.03" mass="0.5" rgba="0.2 0.4 0.8 1"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="5" ctrllimited="true" ctrlrange="-1 1"/>
    <velocity name="vy" joint="y" kv="5" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""

_TASK_TEST = '''\
"""Tests of the $name task and sampler (run after `pip install -e .`)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import riskdr_core as rd
from riskdr_core.domains import apply_to_mjmodel, select
from riskdr_core.planner import control_limits


def load():
    assert "$name" in rd.names("tasks"), "not registered: run `pip install -e .` first"
    return rd.load("tasks", "$name"), rd.load("samplers", "$name")


def test_model_costs_and_initial_state():
    task, _ = load()
    model = task.make_model(0.01)
    low, high = control_limits(model)
    assert low.shape == high.shape == (model.nu,)
    qpos, qvel = jax.jit(task.initial_state)(jax.random.PRNGKey(0))
    assert qpos.shape == (model.nq,) and qvel.shape == (model.nv,)
    assert bool(jnp.all(jnp.abs(qpos) <= 0.5))
    c = jax.jit(task.running_cost)(qpos, qvel, jnp.zeros(model.nu), task.params)
    assert c.shape == () and bool(jnp.isfinite(c))
    assert float(task.terminal_cost(jnp.zeros(2), qvel, task.params)) == 0.0
    assert bool(task.goal_reached(task.errors(jnp.zeros(2), qvel)))


def test_sampler_draws_within_bounds_and_applies():
    task, sampler = load()
    model = task.make_model(0.01)
    theta = sampler.sample(jax.random.PRNGKey(1), model, 8)
    assert set(theta) == {"body_mass", "body_inertia", "dof_damping", "actuator_gainprm",
                          "actuator_biasprm"}
    scale = np.asarray(theta["body_mass"])[:, 1] / model.body_mass[1]
    assert np.all((scale >= 0.5) & (scale <= 2.0))
    kv = np.asarray(theta["actuator_gainprm"])[:, :, 0]
    np.testing.assert_allclose(np.asarray(theta["actuator_biasprm"])[:, :, 2], -kv, rtol=1e-6)
    one = apply_to_mjmodel(task.make_model(0.01), select(theta, 0))
    data = mujoco.MjData(one)
    data.ctrl[:] = 1.0
    for _ in range(50):
        mujoco.mj_step(one, data)
    assert np.all(np.isfinite(data.qpos)) and np.all(data.qpos > 0.05)


def test_closed_loop_moves_towards_the_goal():
    from riskdr_core.build import build_episode
    from riskdr_core.config import validate_run
    from riskdr_core.episode import seed_keys

    cfg = validate_run({"task": {"name": "$name"},
                        "planner": {"samples": 16, "horizon": 0.3, "knots": 3},
                        "episode": {"domains": 2, "seconds": 1.0, "replan_period": 0.05}})
    episode = build_episode(cfg)  # one jitted episode, vmapped over the seeds
    result = episode.compiled_run()(seed_keys([1, 2]), episode.planner.default_params())
    start = np.asarray(result.records.position_error)[:, 0]
    assert np.all(np.asarray(result.final_position_error) < 0.5 * start)
'''

_TASK_README = """\
$name is a task (a point mass driven to the origin) with its own domain sampler:

```bash
riskdr run --task $name --domains 4 --seconds 2 --out runs/$name
riskdr run --task $name --sampler uniform --out runs/nominal   # no rules: no DR
```

Edit `$pkg/model.xml`, the costs and `RULES` in `$pkg/__init__.py` to make it yours;
the rule schema is the `uniform` sampler's (see the configuration reference).
"""

_TEMPLATES: dict[str, dict] = {
    "risk": {"module": _RISK_MODULE, "test": _RISK_TEST, "readme": _RISK_README},
    "weights": {"module": _WEIGHTS_MODULE, "test": _WEIGHTS_TEST, "readme": _WEIGHTS_README},
    "spc": {"module": _SPC_MODULE, "test": _SPC_TEST, "readme": _SPC_README},
    "task": {"module": _TASK_MODULE, "test": _TASK_TEST, "readme": _TASK_README,
             "extra": {"$pkg/model.xml": _TASK_XML}},
}
