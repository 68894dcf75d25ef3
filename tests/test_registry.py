"""Entry-point registry: listing, loading, broken / duplicated plugins, third-party install."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import jax.numpy as jnp
import pytest
from typer.testing import CliRunner

import riskdr_core
from riskdr_core.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
BUILTIN = {
    "risk": {"mean", "max", "min", "var", "cvar", "entropic"},
    "weights": {"best", "softmax", "elite"},
    "spc": {"predictive_sampling", "mppi", "cem", "weighted"},
    "tasks": {"pusht", "pusht_floor"},
    "samplers": {"pusht", "pusht_floor", "uniform"},
    "backends": {"mjx", "mujoco"},
    "executors": {"local", "ray"},
}


def test_builtins_are_registered_through_public_groups():
    for group, expected in BUILTIN.items():
        infos = riskdr_core.available(group)
        assert expected <= {i.name for i in infos}
        for i in infos:
            if i.name in expected:
                assert i.distribution == "riskdr" and i.version == riskdr_core.__version__


def test_available_does_not_import_plugins():
    code = ("import sys, riskdr_core; riskdr_core.available(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('riskdr_risk','riskdr_spc','riskdr_pusht','riskdr_backends')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_all_builtins_load_and_pass_their_protocol():
    infos = riskdr_core.inspect_plugins()
    broken = [(i.group, i.name, i.error) for i in infos if i.status != "ok"]
    assert not broken


def test_load_risk_returns_callable_operator():
    op = riskdr_core.load("risk", "mean")
    assert op(jnp.ones((5, 3))).shape == (5,)
    assert riskdr_core.load("riskdr.risk", "max")(jnp.arange(6.0).reshape(2, 3)).tolist() == [
        2.0, 5.0]


def test_unknown_name_suggests_closest():
    with pytest.raises(riskdr_core.PluginNotFoundError) as e:
        riskdr_core.load("risk", "cvra")
    msg = str(e.value)
    assert "risk" in msg and "cvar" in msg and "did you mean 'cvar'" in msg
    assert "mean" in msg  # lists the available names


def test_unknown_group():
    with pytest.raises(riskdr_core.PluginNotFoundError, match="groups are"):
        riskdr_core.load("risks", "mean")


def test_invalid_config_names_field_value_and_rule():
    with pytest.raises(riskdr_core.ConfigError) as e:
        riskdr_core.load("risk", "cvar", alpha=1.5)
    msg = str(e.value)
    assert "alpha=1.5" in msg and "less than or equal to 1" in msg
    with pytest.raises(riskdr_core.ConfigError, match="alhpa: unknown key"):
        riskdr_core.load("risk", "cvar", alhpa=0.1)


# ----------------------------------------------------------------- fake distributions
def _fake_dist(root: Path, dist: str, entry_points: str, modules: dict[str, str],
               requires: str = "") -> None:
    info = root / f"{dist.replace('-', '_')}-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.0\n"
                                   + requires)
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for name, src in modules.items():
        (root / f"{name}.py").write_text(textwrap.dedent(src))


@pytest.fixture
def fake_plugins(tmp_path, monkeypatch):
    _fake_dist(tmp_path, "bad-plugins", """
        [riskdr.risk]
        explodes = bad_import:plugin
        notaplugin = bad_object:thing
        wrongtype = bad_object:builds_wrong
        mean = bad_object:dup_mean
        badshape = bad_object:bad_shape
        nonfinite = bad_object:non_finite
        needsextra = bad_object:dup_mean [fast]
        twice = bad_object:dup_mean
        [riskdr.weights]
        negative = bad_object:negative_weights
        """, {
        "bad_import": "raise RuntimeError('boom at import')\n",
        "bad_object": """
            from riskdr_core import plugin
            thing = 42
            @plugin(summary="builds the wrong type")
            def builds_wrong(config):
                return "not an operator"
            from riskdr_risk.basic import mean as dup_mean
            from riskdr_core import RiskOperator, UpdateWeight
            @plugin(summary="returns (K, R)")
            def bad_shape(config):
                return RiskOperator("badshape", lambda c, p: c * 2.0)
            @plugin(summary="returns NaN")
            def non_finite(config):
                return RiskOperator("nonfinite", lambda c, p: c[:, 0] * float("nan"))
            @plugin(summary="negative weights")
            def negative_weights(config):
                return UpdateWeight("negative", lambda s, p: -s)
            """,
    }, requires="Requires-Dist: not-a-real-package-riskdr; extra == 'fast'\n")
    _fake_dist(tmp_path, "other-plugins", """
        [riskdr.risk]
        twice = other_mod:twice
        """, {"other_mod": "from riskdr_risk.basic import max_ as twice\n"})
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    yield
    for mod in ("bad_import", "bad_object", "other_mod"):
        sys.modules.pop(mod, None)


def test_broken_plugins_are_reported_not_raised(fake_plugins):
    infos = {(i.name, i.distribution): i for i in riskdr_core.inspect_plugins("risk")}
    assert infos[("explodes", "bad-plugins")].status == "broken"
    assert "boom at import" in infos[("explodes", "bad-plugins")].error
    assert "not a riskdr_core.Plugin" in infos[("notaplugin", "bad-plugins")].error
    assert "expected a riskdr_core.RiskOperator" in infos[("wrongtype", "bad-plugins")].error
    # a name two third-party distributions register is broken for both, naming both
    for dist in ("other-plugins", "bad-plugins"):
        err = infos[("twice", dist)].error
        assert "more than one distribution" in err and "other-plugins" in err
        assert "bad-plugins" in err
    # a third party named like a built-in is shadowed; the built-in stays ok
    assert infos[("mean", "riskdr")].status == "ok"
    assert infos[("mean", "bad-plugins")].status == "shadowed"
    assert "built-in 'mean' takes precedence" in infos[("mean", "bad-plugins")].error
    # the rest still load
    assert infos[("cvar", "riskdr")].status == "ok"


def test_duplicate_third_party_name_refuses_to_pick(fake_plugins):
    with pytest.raises(riskdr_core.PluginLoadError, match="more than one distribution"):
        riskdr_core.load("risk", "twice")


def test_builtin_name_takes_precedence(fake_plugins):
    op = riskdr_core.load("risk", "mean")
    assert op(jnp.asarray([[1.0, 3.0]])).tolist() == [2.0]
    from riskdr_risk.basic import mean_aggregate

    assert op.aggregate is mean_aggregate


@pytest.mark.parametrize(("group", "name", "expected"), [
    ("risk", "badshape", "costs of shape (3, 4) gave shape (3, 4), expected (3,)"),
    ("risk", "nonfinite", "non-finite scores"),
    ("weights", "negative", "must be finite, >= 0"),
])
def test_contract_probe_fails_in_one_line(fake_plugins, group, name, expected):
    with pytest.raises(riskdr_core.PluginLoadError) as e:
        riskdr_core.load(group, name)
    msg = str(e.value)
    assert expected in msg and repr(name) in msg and "contract" in msg
    assert "\n" not in msg
    info = {i.name: i for i in riskdr_core.inspect_plugins(group)}[name]
    assert info.status == "broken" and expected in info.error


def test_missing_optional_dependency_is_not_installed_not_broken(fake_plugins):
    info = {i.name: i for i in riskdr_core.inspect_plugins("risk")}["needsextra"]
    assert info.status == "not installed"
    assert info.error == 'optional: pip install "bad-plugins[fast]"'
    assert info.extra == "fast: not-a-real-package-riskdr not installed"
    with pytest.raises(riskdr_core.PluginLoadError, match=r'pip install "bad-plugins\[fast\]"'):
        riskdr_core.load("risk", "needsextra")
    res = CliRunner().invoke(app, ["list-plugins", "--group", "risk"])
    assert res.exit_code == 0
    assert 'pip install "bad-plugins[fast]"' in res.output  # the [extra] is not markup
    assert "not installed" in res.output


def test_import_failure_is_a_plugin_load_error(fake_plugins):
    with pytest.raises(riskdr_core.PluginLoadError, match="failed to import"):
        riskdr_core.load("risk", "explodes")


def test_cli_lists_broken_and_exits_zero(fake_plugins):
    res = CliRunner().invoke(app, ["list-plugins", "--check", "--json", "--group", "risk"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert {"group", "name", "distribution", "version", "status", "summary"} <= set(rows[0])
    assert any(r["name"] == "explodes" and r["status"] == "broken" for r in rows)


# ----------------------------------------------------------------------- CLI basics
def test_cli_version_and_help():
    runner = CliRunner()
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and riskdr_core.__version__ in res.output
    for cmd in ([], ["list-plugins"], ["run"]):
        res = runner.invoke(app, [*cmd, "--help"])
        assert res.exit_code == 0, res.output


def test_cli_table_lists_every_group():
    res = CliRunner().invoke(app, ["list-plugins"])
    assert res.exit_code == 0
    for group in BUILTIN:
        assert group in res.output


def test_cli_unknown_plugin_exit_2_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "riskdr_core.cli.main", "run", "--risk",
                           "maxx", "--seconds", "0.1", "--out", "/tmp/riskdr-never"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "did you mean 'max'" in proc.stderr


# --------------------------------------------------------------- third-party package
def test_third_party_example_installs_and_loads(tmp_path):
    example = ROOT / "examples" / "riskdr-mean-cvar"
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--target", str(target), str(example)],
                   check=True, capture_output=True)
    code = textwrap.dedent("""
        import json, jax.numpy as jnp, riskdr_core
        infos = [i.as_dict() for i in riskdr_core.available("risk") if i.name == "mean_cvar"]
        op = riskdr_core.load("risk", "mean_cvar", alpha=0.5, beta=1.0)
        print(json.dumps({"infos": infos,
                          "value": op(jnp.array([[1.0, 2.0, 3.0, 10.0]])).tolist()}))
        """)
    env = {**__import__("os").environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True)
    data = json.loads(out.stdout.strip().splitlines()[-1])
    assert data["infos"][0]["distribution"] == "riskdr-mean-cvar"
    assert data["infos"][0]["version"] == "0.1.0"
    assert data["value"] == pytest.approx([6.5])  # CVaR_0.5 of [1, 2, 3, 10]


def test_listing_names_each_plugins_extra_and_its_installed_versions():
    """``extra``: the optional extra an entry point needs and the versions installed."""
    from importlib.metadata import version

    infos = {(i.group, i.name): i for i in riskdr_core.available()}
    assert infos[("risk", "mean")].extra == ""
    assert infos[("backends", "warp")].extra == (
        f"warp: warp-lang {version('warp-lang')}, mujoco-warp {version('mujoco-warp')}")
    assert infos[("spc", "cma_es")].extra == f"evosax: evosax {version('evosax')}"
    assert infos[("executors", "ray")].extra.startswith("ray: ray ")
    res = CliRunner().invoke(app, ["list-plugins", "--group", "spc", "--json"])
    rows = {r["name"]: r for r in json.loads(res.output)}
    assert rows["cma_es"]["extra"].startswith("evosax: evosax ") and rows["cem"]["extra"] == ""
