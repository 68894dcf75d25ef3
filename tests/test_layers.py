"""Layers and import cycles, checked on the source (AST), function-local imports included.

* ``riskdr_core``'s modules sit in layers, one per subpackage, and import only their own
  layer and the ones before it::

      base (errors, protocols, plugin, registry, ...) → spc → episode → experiment
           → study → tools → cli

  A name taken from ``riskdr_core`` itself (``from riskdr_core import load_results``) counts
  as an import of the module that defines it (``riskdr_core._LAZY``). A new module must be
  given a layer here (its subpackage gives it one).
* No module of the repository (``riskdr_core``, plugins, tasks, examples, benchmarks) is on
  an import cycle.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

import riskdr_core

ROOT = Path(__file__).resolve().parents[1]
CORE = "riskdr_core"
LAYERS = ("base", "spc", "episode", "experiment", "study", "tools", "cli")
BASE = {"riskdr_core", "riskdr_core.errors", "riskdr_core.protocols", "riskdr_core.plugin",
        "riskdr_core.registry", "riskdr_core.probe", "riskdr_core.validation",
        "riskdr_core.presets", "riskdr_core.task_errors", "riskdr_core.observers",
        "riskdr_core.faults", "riskdr_core.user_paths", "riskdr_core.plugin_listing",
        "riskdr_core.config_files", "riskdr_core.camera"}


def layer_of(module: str) -> int:
    """The layer index of a ``riskdr_core`` module (raises KeyError for an unplaced one)."""
    if module in BASE:
        return 0
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in LAYERS:
        return LAYERS.index(parts[1])
    raise KeyError(module)


# ------------------------------------------------------------------------------ the graph
def source_roots() -> dict[str, Path]:
    """Top-level import name -> directory, for every package of the repository."""
    roots = {CORE: ROOT / CORE}
    for parent in ("plugins", "tasks"):
        for init in (ROOT / parent).glob("*/__init__.py"):
            roots[init.parent.name] = init.parent
    for init in (ROOT / "examples").glob("*/*/__init__.py"):
        roots[init.parent.name] = init.parent
    return roots


def modules() -> dict[str, Path]:
    """Every module of the repository's packages, plus loose scripts (examples,
    benchmarks) under a ``script:`` name."""
    out = {}
    for name, root in source_roots().items():
        for path in root.rglob("*.py"):
            if "templates" in path.relative_to(root).parts:
                continue  # code templates for plugin authors, not modules
            rel = path.relative_to(root).with_suffix("").parts
            mod = ".".join((name, *rel))
            out[mod.removesuffix(".__init__")] = path
    for parent in ("examples", "benchmarks"):
        for path in (ROOT / parent).glob("*.py"):
            out[f"script:{parent}/{path.name}"] = path
    return out


def _targets(node: ast.AST, module: str, is_pkg: bool) -> Iterator[tuple[int, str, list[str]]]:
    if isinstance(node, ast.Import):
        for a in node.names:
            yield node.lineno, a.name, []
    elif isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            pkg = module.split(".")
            pkg = pkg[:len(pkg) - node.level + (1 if is_pkg else 0)]
            base = ".".join([*pkg, *([node.module] if node.module else [])])
        yield node.lineno, base, [a.name for a in node.names]


def _type_only(tree: ast.AST) -> set[int]:
    """Ids of the nodes under ``if TYPE_CHECKING:`` (imports for annotations only, never
    run, so neither a layer climb nor a cycle)."""
    ids: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and (
                (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING")
                or (isinstance(node.test, ast.Attribute) and node.test.attr == "TYPE_CHECKING")):
            for child in node.body:
                ids |= {id(n) for n in ast.walk(child)}
    return ids


def imports(mods: dict[str, Path]) -> dict[str, list[tuple[int, str]]]:
    """``module -> [(line, imported module)]`` within the repository; ``from p import n``
    goes to ``p.n`` where that is a module, a name exported by ``riskdr_core`` to the
    module that defines it, else to ``p``."""
    lazy = dict(riskdr_core._LAZY)
    graph: dict[str, list[tuple[int, str]]] = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        skip = _type_only(tree)
        edges = []
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            for line, target, names in _targets(node, mod, path.name == "__init__.py"):
                found = []
                for n in names:
                    if f"{target}.{n}" in mods:
                        found.append(f"{target}.{n}")
                    elif target == CORE and n in lazy:
                        found.append(lazy[n])
                if len(found) < len(names) or not names:
                    found.append(target)
                edges += [(line, t) for t in found if t in mods and t != mod]
        graph[mod] = edges
    return graph


def cycles(graph: dict[str, list[tuple[int, str]]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for _, w in graph.get(v, []):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[int, str]]]:
    return imports(modules())


# ------------------------------------------------------------------------------ the tests
def test_every_core_module_has_a_layer(graph):
    unplaced = []
    for mod in graph:
        if mod.split(".")[0] == CORE:
            try:
                layer_of(mod)
            except KeyError:
                unplaced.append(mod)
    assert not unplaced, f"give these riskdr_core modules a layer: {unplaced}"


def test_core_imports_point_down_the_layers(graph):
    bad = []
    for mod, edges in graph.items():
        if mod.split(".")[0] != CORE:
            continue
        for line, target in edges:
            if target.split(".")[0] == CORE and layer_of(target) > layer_of(mod):
                bad.append(f"{mod}:{line} ({LAYERS[layer_of(mod)]}) imports {target} "
                           f"({LAYERS[layer_of(target)]})")
    assert not bad, "imports that climb a layer:\n" + "\n".join(bad)


def test_no_import_cycle_in_the_repository(graph):
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_type_only_imports_are_not_edges(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                   "    from riskdr_core.study import run\nimport riskdr_core.errors\n")
    mods = {"riskdr_core.fake": src, "riskdr_core.study.run": src,
            "riskdr_core.errors": src}
    assert [t for _, t in imports(mods)["riskdr_core.fake"]] == ["riskdr_core.errors"]


def test_the_cycle_finder_finds_one():
    graph = {"a": [(1, "b")], "b": [(1, "c")], "c": [(1, "a")], "d": [(1, "a")]}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": [(1, "b")], "b": []}) == []


def test_lazy_names_resolve_to_their_module(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from riskdr_core import load_results\n")
    mods = {"riskdr_core.spc.fake": src, "riskdr_core.study": ROOT / CORE / "study" /
            "__init__.py"}
    edges = imports(mods)["riskdr_core.spc.fake"]
    assert [t for _, t in edges] == ["riskdr_core.study"]


def test_no_core_module_is_over_400_lines():
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / CORE).rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 400}
    assert not long, f"split these modules by concept: {long}"


# ------------------------------------------------------------------- declared contracts
# ``getattr`` / ``hasattr`` with a literal name that riskdr_core may use, each on an object
# that is not a plugin's (a plugin's members are declared fields of its protocol record).
NOT_PLUGIN_ATTRS = {
    ("riskdr_core/cli/main.py", "NoArgsIsHelpError"),  # click's exceptions module
    ("riskdr_core/spc/blocks.py", "hyperparams"),  # optax's inject_hyperparams state
    ("riskdr_core/probe.py", "shape"),  # any value a plugin returned, described in errors
}


def _literal_attribute_reads(tree: ast.AST) -> Iterator[tuple[int, str]]:
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in ("getattr", "hasattr") and len(node.args) >= 2
                and isinstance(node.args[1], ast.Constant)
                and isinstance(node.args[1].value, str)):
            yield node.lineno, node.args[1].value


def test_core_reads_no_undeclared_plugin_attribute():
    """The core reads a plugin object's members as declared fields (``rollout.physics``),
    never by probing (``getattr(rollout.run, "physics", None)``)."""
    bad = []
    for path in sorted((ROOT / CORE).rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        if "templates" in path.parts:
            continue
        for line, name in _literal_attribute_reads(ast.parse(path.read_text())):
            if (rel, name) not in NOT_PLUGIN_ATTRS:
                bad.append(f"{rel}:{line}: getattr/hasattr(..., {name!r})")
    assert not bad, ("declare these members on the protocol record instead of probing "
                     "for them:\n" + "\n".join(bad))
