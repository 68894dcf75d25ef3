"""The public API is the whole contract: import rules, checked on the source (AST).

* ``riskdr_core`` imports no plugin or task package;
* a plugin, task or example (built-in or example package, scaffold templates rendered to a
  temporary directory, tutorial code) imports no other plugin or task package: plugins reach
  each other by name through ``riskdr_core.load``;
* nothing outside ``riskdr_core`` (tests excepted: they test internals) imports a
  ``_private`` name of ``riskdr_core`` or a module that is not public. Public: the names in
  ``riskdr_core.__all__`` and the modules of the API reference (``docs/reference/api``).

Plugin and task packages are found from ``pyproject.toml`` (package dirs, entry points), the
``plugins/`` and ``tasks/`` directories and the example packages, so new ones are covered
without editing this file.
"""

from __future__ import annotations

import ast
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

import riskdr_core
from riskdr_core.tools import scaffold

ROOT = Path(__file__).resolve().parents[1]
CORE = "riskdr_core"


# ------------------------------------------------------------------------------ discovery
def _entry_point_roots(pyproject: dict) -> set[str]:
    groups = pyproject.get("project", {}).get("entry-points", {})
    return {target.split(":")[0].split(".")[0]
            for group, eps in groups.items() if group.startswith("riskdr.")
            for target in eps.values()}


def _packages_in(directory: Path) -> set[str]:
    return {p.parent.name for p in directory.glob("*/__init__.py")}


def plugin_packages() -> dict[str, Path]:
    """Every plugin / task package (name -> directory), from metadata and directories."""
    found: dict[str, Path] = {}
    main = tomllib.loads((ROOT / "pyproject.toml").read_text())
    for name, rel in main.get("tool", {}).get("setuptools", {}).get("package-dir", {}).items():
        if name.split(".")[0] != CORE:
            found[name.split(".")[0]] = ROOT / rel
    for name in _entry_point_roots(main):
        if name != CORE:
            found.setdefault(name, ROOT)
    for parent in ("plugins", "tasks"):
        for name in _packages_in(ROOT / parent):
            found.setdefault(name, ROOT / parent / name)
    for pyproject in (ROOT / "examples").glob("*/pyproject.toml"):
        meta = tomllib.loads(pyproject.read_text())
        names = _entry_point_roots(meta) | _packages_in(pyproject.parent)
        for name in names:
            found.setdefault(name, pyproject.parent / name)
    assert CORE not in found
    return found


def public_modules() -> set[str]:
    """``riskdr_core`` submodules of the API reference (``::: riskdr_core.X``)."""
    mods = set()
    for page in (ROOT / "docs" / "reference" / "api").glob("*.md"):
        mods |= set(re.findall(r"^::: (riskdr_core(?:\.\w+)+)\s*$", page.read_text(), re.M))
    return mods


# ------------------------------------------------------------------------------ the checker
@dataclass(frozen=True)
class Violation:
    where: str
    line: int
    what: str

    def __str__(self) -> str:
        return f"{self.where}:{self.line}: {self.what}"


def _imports(tree: ast.AST) -> list[tuple[int, str, list[str]]]:
    """``(line, module, names)`` for every import (names empty for ``import m``)."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module, [a.name for a in node.names]))
    return out


def _core_aliases(tree: ast.AST, public: set[str]) -> set[str]:
    """Local names bound to ``riskdr_core`` or one of its modules."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == CORE:
                    names.add(a.asname or a.name.split(".")[0])
        elif (isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
              and node.module.split(".")[0] == CORE):
            names |= {a.asname or a.name for a in node.names
                      if f"{node.module}.{a.name}" in public}
    return names


def check_source(source: str, where: str, *, own: str | None, plugins: set[str],
                 public: set[str], exported: set[str], core: bool = False,
                 private_rule: bool = True) -> list[Violation]:
    """The rules above for one file. ``own``: the plugin package the file belongs to."""
    tree = ast.parse(source, filename=where)
    bad: list[Violation] = []
    for line, module, names in _imports(tree):
        root = module.split(".")[0]
        if root in plugins and root != own:
            who = "riskdr_core" if core else (own or where)
            bad.append(Violation(where, line, f"{who} imports plugin package {module!r}"))
        if core or not private_rule or root != CORE:
            continue
        submodules = names and all(f"{module}.{n}" in public for n in names)
        if module != CORE and module not in public and not submodules:
            bad.append(Violation(where, line, f"imports non-public module {module!r}"))
        for name in names:
            if name.startswith("_"):
                bad.append(Violation(where, line, f"imports private {module}.{name}"))
            elif module == CORE and name not in exported and f"{CORE}.{name}" not in public:
                bad.append(Violation(where, line, f"imports {name!r}, which riskdr_core "
                                                  "does not export"))
    if private_rule and not core:
        aliases = _core_aliases(tree, public)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                bad.append(Violation(where, node.lineno,
                                     f"uses private {node.value.id}.{node.attr}"))
    return bad


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def rules() -> dict:
    plugins = plugin_packages()
    return {"plugins": set(plugins), "dirs": plugins, "public": public_modules(),
            "exported": set(riskdr_core.__all__)}


def _kw(rules: dict) -> dict:
    return {"plugins": rules["plugins"], "public": rules["public"],
            "exported": rules["exported"]}


def _owner(path: Path, dirs: dict[str, Path]) -> str | None:
    for name, d in dirs.items():
        if d != ROOT and d.is_dir() and path.is_relative_to(d):
            return name
    return None


# ------------------------------------------------------------------------------ the tests
def test_discovery_finds_the_built_ins_and_examples(rules):
    assert {"riskdr_risk", "riskdr_spc", "riskdr_backends", "riskdr_pusht",
            "riskdr_cartpole", "riskdr_rank_spc", "riskdr_mean_cvar"} <= rules["plugins"]
    assert {"riskdr_core.spc.rollout", "riskdr_core.spc.domains",
            "riskdr_core.spc.blocks"} <= rules["public"]
    for name in ("Rollout", "costs_from_states", "batch_model", "apply_theta", "full_state",
                 "as_params", "Params", "PRNGKey", "make_weighted", "masked_scores", "ranks"):
        assert name in rules["exported"] and hasattr(riskdr_core, name), name


def test_core_imports_no_plugin(rules):
    bad = []
    for path in sorted((ROOT / CORE).rglob("*.py")):
        bad += check_source(path.read_text(), str(path.relative_to(ROOT)), own=None,
                            core=True, **_kw(rules))
    assert not bad, "\n".join(map(str, bad))


def test_plugins_tasks_examples_use_only_the_public_api(rules):
    bad = []
    files = [p for d in ("plugins", "tasks", "examples") for p in (ROOT / d).rglob("*.py")]
    assert len(files) > 15
    for path in sorted(files):
        bad += check_source(path.read_text(), str(path.relative_to(ROOT)),
                            own=_owner(path, rules["dirs"]), **_kw(rules))
    assert not bad, "\n".join(map(str, bad))


def test_benchmarks_use_no_private_core_names(rules):
    bad = []
    for path in sorted((ROOT / "benchmarks").rglob("*.py")):
        found = check_source(path.read_text(), str(path.relative_to(ROOT)), own=None,
                             **_kw(rules))
        bad += [v for v in found if "plugin package" not in v.what]  # scripts may
    assert not bad, "\n".join(map(str, bad))


@pytest.mark.parametrize("kind", sorted(scaffold.KINDS))
def test_scaffold_templates_use_only_the_public_api(rules, kind, tmp_path):
    files = scaffold.render(kind, "rules_probe")
    for rel, text in files.items():  # rendered to a temp dir, as a user gets them
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    bad = []
    for path in sorted(tmp_path.rglob("*.py")):
        bad += check_source(path.read_text(), str(path.relative_to(tmp_path)),
                            own="riskdr_rules_probe", **_kw(rules))
    assert not bad, "\n".join(map(str, bad))


def test_tutorial_code_uses_only_the_public_api(rules):
    bad = []
    for page in sorted((ROOT / "docs" / "tutorials").glob("*.md")):
        for i, block in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(), re.S)):
            bad += check_source(block, f"{page.relative_to(ROOT)}[{i}]", own=None,
                                **_kw(rules))
    assert not bad, "\n".join(map(str, bad))


@pytest.mark.parametrize(("source", "core", "expect"), [
    ("from riskdr_backends.mujoco_backend import apply_theta", True, "plugin package"),
    ("def f():\n    import riskdr_pusht.sampler\n", True, "plugin package"),
    ("from riskdr_pusht.sampler import Rule", False, "plugin package"),
    ("from riskdr_core.protocols import _as_params", False, "private"),
    ("from riskdr_core import _LAZY", False, "private"),
    ("from riskdr_core.cli.main import main", False, "non-public module"),
    ("from riskdr_core import nonexistent_thing", False, "does not export"),
    ("import riskdr_core as rd\nrd._LAZY", False, "private rd._LAZY"),
    ("from riskdr_core.experiment import build\nbuild._model(1, 2)", False, "private build._model"),
])
def test_the_checker_catches_violations(rules, source, core, expect):
    bad = check_source(source, "probe.py", own="riskdr_probe", core=core, **_kw(rules))
    assert any(expect in v.what for v in bad), bad


def test_the_checker_allows_the_public_api(rules):
    ok = ("import riskdr_core as rd\nfrom riskdr_core import Rollout, load, make_weighted\n"
          "from riskdr_core.experiment.config import validate_run\nfrom riskdr_probe.x import y\n"
          "rd.load('risk', 'mean')\nrd.__version__\n")
    assert check_source(ok, "probe.py", own="riskdr_probe", **_kw(rules)) == []
