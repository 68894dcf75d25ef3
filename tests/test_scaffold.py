"""``riskdr new-plugin``: every kind generates a package that installs, passes its own tests
and shows up in ``riskdr list-plugins``; bad kinds, names and directories are ConfigErrors.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import pytest

from riskdr_core import ConfigError
from riskdr_core import scaffold as S  # noqa: N812

# test-only: MJX compiles of the task kind's closed-loop test are ~2x faster unoptimized
FAST_XLA = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


# ------------------------------------------------------------------------------ errors
@pytest.mark.parametrize("name", ["Mean", "1abc", "mean-max", "class", "", "a b", "x_",
                                  "über"])
def test_bad_names(name, tmp_path):
    with pytest.raises(ConfigError, match="lowercase Python identifier"):
        S.new_plugin("risk", name, tmp_path)
    assert not any(tmp_path.iterdir())


def test_bad_kind(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown plugin kind 'backend'; kinds: risk, "
                                          r"weights, spc, task"):
        S.new_plugin("backend", "foo", tmp_path)


def test_existing_directory(tmp_path):
    root = S.package_dir("taken_dir", tmp_path)
    root.mkdir()
    S.new_plugin("risk", "taken_dir", tmp_path)  # an empty directory is fine
    with pytest.raises(ConfigError, match="already exists and is not an empty directory"):
        S.new_plugin("risk", "taken_dir", tmp_path)
    f = S.package_dir("a_file", tmp_path)
    f.write_text("x")
    with pytest.raises(ConfigError, match="not an empty directory"):
        S.new_plugin("spc", "a_file", tmp_path)


@pytest.mark.parametrize(("kind", "name", "group"), [("risk", "mean", "risk"),
                                                     ("spc", "mppi", "spc"),
                                                     ("task", "pusht", "tasks")])
def test_registered_name_is_refused(kind, name, group, tmp_path):
    with pytest.raises(ConfigError, match=f"a {group} plugin named '{name}' is already "
                                          "registered by riskdr"):
        S.new_plugin(kind, name, tmp_path)


def test_cli_errors_exit_2(tmp_path, capsys, cli_main):
    code, _, err = cli_main(["new-plugin", "risk", "Bad-Name", "--out", str(tmp_path)], capsys)
    assert code == 2 and "lowercase Python identifier" in err and "Traceback" not in err
    code, _, err = cli_main(["new-plugin", "nope", "foo", "--out", str(tmp_path)], capsys)
    assert code == 2 and "unknown plugin kind 'nope'" in err


def test_cli_creates(tmp_path, capsys, cli_main):
    code, out, _ = cli_main(["new-plugin", "risk", "cli_made", "--out", str(tmp_path)],
                            capsys)
    assert code == 0 and "created" in out and "pip install -e" in out
    assert (tmp_path / "riskdr-cli-made" / "riskdr_cli_made" / "__init__.py").is_file()


# ------------------------------------------------------------------------------ files
@pytest.mark.parametrize("kind", list(S.KINDS))
def test_rendered_files(kind):
    files = S.render(kind, "my_thing")
    assert {"pyproject.toml", "README.md", "riskdr_my_thing/__init__.py",
            "tests/test_my_thing.py"} <= set(files)
    meta = tomllib.loads(files["pyproject.toml"])
    assert meta["project"]["name"] == "riskdr-my-thing"
    eps = meta["project"]["entry-points"]
    for group in S.GROUPS[kind]:
        assert "my_thing" in eps[f"riskdr.{group}"]
    for path, text in files.items():
        if path.endswith(".py"):
            compile(text, path, "exec")  # valid Python
        assert "$" not in text, f"unsubstituted placeholder in {path}"


# ------------------------------------------------------------------------------ end to end
def _install(src, target):
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--target", str(target), str(src)],
                   check=True, capture_output=True, text=True)


@pytest.mark.parametrize(("kind", "name"), [("risk", "scaf_risk"), ("weights", "scaf_weight"),
                                            ("spc", "scaf_spc"), ("task", "scaf_task")])
def test_generated_package_installs_tests_and_lists(kind, name, tmp_path):
    root = S.new_plugin(kind, name, tmp_path / "src")
    target = tmp_path / "site"
    _install(root, target)
    env = {**os.environ, "PYTHONPATH": str(target),
           "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " " + FAST_XLA).strip()}
    test = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                          cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert test.returncode == 0, test.stdout[-3000:] + test.stderr[-3000:]
    assert " passed" in test.stdout
    for group in S.GROUPS[kind]:
        listing = subprocess.run([sys.executable, "-m", "riskdr_core.cli.main", "list-plugins",
                                  "--check", "--group", group, "--json"], env=env,
                                 capture_output=True, text=True, timeout=120)
        assert listing.returncode == 0, listing.stderr[-2000:]
        rows = [r for r in json.loads(listing.stdout) if r["name"] == name]
        assert len(rows) == 1, listing.stdout
        assert rows[0]["distribution"] == f"riskdr-{name.replace('_', '-')}"
        assert rows[0]["version"] == "0.1.0"
        assert rows[0]["status"] == "ok", rows[0]["error"]
