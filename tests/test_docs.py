"""The docs' generated reference pages (docs/hooks.py) cover the code, and the site builds
with ``mkdocs build --strict`` where mkdocs is installed (the ``docs`` extra)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def hooks():
    spec = importlib.util.spec_from_file_location("riskdr_docs_hooks", ROOT / "docs" / "hooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_configuration_page_covers_models_and_plugins(hooks):
    from riskdr_core import registry
    from riskdr_core.experiment import config, grid
    page = hooks.configuration_md()
    for model in (config.RunConfig, config.PlannerConfig, config.EpisodeConfig,
                  config.PluginRef, grid.StudySpec):
        for name in model.model_fields:
            assert f"| `{name}` |" in page, (model.__name__, name)
    for info in registry.available():
        if info.distribution == "riskdr":
            assert f"#### `{info.name}`" in page, info
    # the run file with every default is valid TOML and a valid run config
    block = page.split("## A run file with every default")[1].split("```toml\n")[1]
    config.validate_run(tomllib.loads(block.split("```")[0]))


def test_cli_page_covers_every_command(hooks):
    import typer

    from riskdr_core.cli.main import app

    page = hooks.cli_md()
    root = typer.main.get_command(app)
    ctx = typer.Context(root, info_name="riskdr")
    for name in root.list_commands(ctx):
        assert f"### `riskdr {name}`" in page
    assert "`--set PATH=VALUE`" in page and "riskdr new-plugin [OPTIONS]" in page


OPTIONAL_MODULES = ("evosax", "warp", "mujoco_warp", "ray", "riskdr_evosax.strategies",
                    "riskdr_backends.warp_backend", "riskdr_ray.executor")


def _optional_entry_points():
    import importlib.metadata as md

    return [ep for ep in md.distribution("riskdr").entry_points if ep.extras]


def test_optional_plugins_are_documented_without_importing_them():
    """The configuration page reads plugins that need an extra from their source: neither
    the plugin modules nor the extras' packages are imported (so `.[docs]` alone builds)."""
    code = ("import importlib.util, sys\n"
            "spec = importlib.util.spec_from_file_location('h', 'docs/hooks.py')\n"
            "h = importlib.util.module_from_spec(spec); spec.loader.exec_module(h)\n"
            "page = h.configuration_md()\n"
            f"bad = [m for m in {OPTIONAL_MODULES!r} if m in sys.modules]\n"
            "assert not bad, bad\n"
            "print(page.count('Needs the optional dependencies'))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr[-4000:]
    assert int(out.stdout.split()[-1]) == len(_optional_entry_points())


@pytest.mark.parametrize("ep", _optional_entry_points(), ids=lambda ep: ep.name)
def test_static_plugin_matches_the_imported_one(hooks, ep):
    """Read from the source, an optional plugin's summary and options are what importing it
    gives (checked where its extra is installed)."""
    from riskdr_core import registry

    group = ep.group.removeprefix(registry.PREFIX)
    if registry.missing_extra(ep) is not None:
        pytest.skip(f"needs the {','.join(ep.extras)} extra")
    real = registry.load_plugin(group, ep.name)
    static = hooks.static_plugin(ep)
    assert static.summary == real.summary
    assert static.config.__name__ == real.config.__name__
    assert hooks.field_table(static.config, {}) == hooks.field_table(real.config, {})
    assert static.config().model_dump() == real.config().model_dump()


def test_toml_writer_round_trips(hooks):
    data = {"name": "x", "config": {"a": 1.5, "b": [1, 2], "t": {"u": "v"},
                                    "rules": [{"f": "g", "c": [{"k": 1}]}]}}
    assert tomllib.loads(hooks.toml_table("s", data)) == {"s": data}


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason="needs the docs extra")
def test_mkdocs_build_strict(tmp_path):
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                          str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert out.returncode == 0, out.stderr[-4000:]
    assert (tmp_path / "site" / "reference" / "configuration" / "index.html").is_file()
    assert (tmp_path / "site" / "reference" / "cli" / "index.html").is_file()


@pytest.mark.parametrize("page", ["cli", "configuration"])
def test_committed_reference_pages_are_current(hooks, page):
    """docs/reference/{cli,configuration}.md are committed so that links work in a checkout;
    regenerate with `python docs/hooks.py PAGE > docs/reference/PAGE.md`."""
    make = {"cli": hooks.cli_md, "configuration": hooks.configuration_md}[page]
    committed = (ROOT / "docs" / "reference" / f"{page}.md").read_text()
    assert committed.strip() == make().strip(), (
        f"docs/reference/{page}.md is stale: python docs/hooks.py {page} > "
        f"docs/reference/{page}.md")
