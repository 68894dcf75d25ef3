"""``riskdr list-plugins`` without importing the plugins: entry-point metadata and the
summary each plugin declares in its source.

:func:`list_plugins` reads what :func:`riskdr_core.registry.available` reads (names,
distributions, versions, the extras an entry point needs) and, from each plugin module's
source parsed with :mod:`ast` (nothing of it runs, so no JAX, MuJoCo, evosax or Ray is
imported), the ``summary=`` of its ``@plugin(...)`` decorator or its docstring's first
line. The status is what metadata tells: ``not installed`` (an extra's package is
missing), ``shadowed`` (a third-party name of a built-in), ``broken`` (two third-party
distributions register one name, or the module does not parse), else ``unchecked``;
:func:`riskdr_core.registry.inspect_plugins` (``riskdr list-plugins --check``) imports and
builds each plugin to tell ``ok`` from ``broken``.
"""

from __future__ import annotations

import ast
import importlib.metadata as md
import importlib.util
from pathlib import Path

from riskdr_core import registry
from riskdr_core.registry import BUILTIN_DIST, PREFIX, PluginInfo

_HOPS = 4  # `from a import b as c` followed this many times at most


def module_source(module: str) -> tuple[str, Path] | None:
    """The source and path of ``module``, found without importing it or its packages."""
    top, *rest = module.split(".")
    try:
        spec = importlib.util.find_spec(top)  # a top-level name: locates, imports nothing
    except (ImportError, ValueError):
        return None
    if spec is None:
        return None
    roots = list(spec.submodule_search_locations or ())
    if rest:  # pkg.mod: pkg/mod.py or pkg/mod/__init__.py
        candidates = [Path(r, *rest[:-1], f"{rest[-1]}.py") for r in roots]
        candidates += [Path(r, *rest, "__init__.py") for r in roots]
    elif roots:  # a package
        candidates = [Path(r, "__init__.py") for r in roots]
    else:  # a top-level module
        candidates = [Path(spec.origin)] if spec.origin and spec.origin.endswith(".py") else []
    for path in candidates:
        if path.is_file():
            try:
                return path.read_text(encoding="utf-8"), path
            except (OSError, UnicodeDecodeError):
                return None
    return None


def _version_call(node: ast.AST) -> str | None:
    """The installed version for ``version("pkg")`` (any ``*.version``), from metadata."""
    if not (isinstance(node, ast.Call) and len(node.args) == 1 and not node.keywords
            and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
        return None
    func = node.func
    name = func.id if isinstance(func, ast.Name) else (
        func.attr if isinstance(func, ast.Attribute) else "")
    if name != "version":
        return None
    try:
        return md.version(node.args[0].value)
    except md.PackageNotFoundError:
        return "?"


def _text(node: ast.AST | None, names: dict[str, ast.AST]) -> str | None:
    """A summary expression's text: a literal, or an f-string of module-level names bound to
    literals or to ``version("pkg")``; None for anything else."""
    if node is None:
        return None
    if isinstance(node, ast.JoinedStr):
        parts = []
        for v in node.values:
            if isinstance(v, ast.Constant):
                parts.append(str(v.value))
            elif isinstance(v, ast.FormattedValue) and isinstance(v.value, ast.Name):
                bound = names.get(v.value.id)
                text = None if bound is None else (_version_call(bound) or _text(bound, {}))
                if text is None:
                    return None
                parts.append(text)
            else:
                return None
        return "".join(parts)
    try:
        value = ast.literal_eval(node)
    except ValueError:
        return None
    return value if isinstance(value, str) else None


def _is_plugin_call(node: ast.AST) -> bool:
    func = node.func if isinstance(node, ast.Call) else node
    return (isinstance(func, ast.Name) and func.id == "plugin") or (
        isinstance(func, ast.Attribute) and func.attr == "plugin")


def static_summary(module: str, attr: str) -> tuple[str, str]:
    """``(summary, problem)`` of the plugin ``module:attr`` read from its source: the
    ``summary=`` of its ``@plugin(...)`` (else its docstring's first line); ``problem`` is
    ``""``, or why the module cannot be imported as written (a syntax error). A summary
    that only running the module would give is ``""``."""
    for _ in range(_HOPS):
        found = module_source(module)
        if found is None:
            return "", ""
        text, path = found
        try:
            tree = ast.parse(text, filename=str(path))
        except SyntaxError as exc:
            return "", f"{path.name} line {exc.lineno}: SyntaxError: {exc.msg}"
        except (ValueError, RecursionError) as exc:  # NUL bytes; nesting past the parser's
            return "", f"{path.name}: {type(exc).__name__}: {exc}"
        names = {t.id: n.value for n in tree.body if isinstance(n, ast.Assign)
                 for t in n.targets if isinstance(t, ast.Name)}
        follow = None
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name == attr:
                for dec in node.decorator_list:
                    if _is_plugin_call(dec):
                        kw = {k.arg: k.value for k in (
                            dec.keywords if isinstance(dec, ast.Call) else [])}
                        summary = _text(kw.get("summary"), names)
                        if summary is None and "summary" not in kw:
                            summary = (ast.get_docstring(node) or "").strip().split("\n")[0]
                        return summary or "", ""
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                for alias in node.names:
                    if (alias.asname or alias.name) == attr:
                        follow = (node.module, alias.name)
        if follow is None:
            return "", ""
        module, attr = follow
    return "", ""


def _entry_point(info: PluginInfo, scanned: dict[str, list[md.EntryPoint]]
                 ) -> md.EntryPoint | None:
    """The entry point of ``info`` (``scanned``: each group's, read once)."""
    if info.group not in scanned:
        scanned[info.group] = list(md.entry_points(group=PREFIX + info.group))
    for ep in scanned[info.group]:
        if ep.name == info.name and ep.value == info.value and (
                ep.dist is None or ep.dist.metadata["Name"] == info.distribution):
            return ep
    return None


def list_plugins(group: str | None = None) -> list[PluginInfo]:
    """Every registered plugin (of one group, or all) with its summary and the status
    metadata tells (see the module docstring); imports no plugin, nothing raises."""
    infos = registry.available(group)
    builtins = {(i.group, i.name) for i in infos if i.distribution == BUILTIN_DIST}
    owners: dict[tuple[str, str], set[tuple[str, str]]] = {}
    for i in infos:
        if i.distribution != BUILTIN_DIST:
            owners.setdefault((i.group, i.name), set()).add((i.value, i.distribution))
    out, scanned = [], {}
    for i in infos:
        key = (i.group, i.name)
        module, _, rest = i.value.partition(":")
        summary, problem = static_summary(module.strip(), rest.split("[")[0].strip())
        status, error = "unchecked", ""
        ep = _entry_point(i, scanned)
        hint = registry.missing_extra(ep) if ep is not None else None
        if key in builtins and i.distribution != BUILTIN_DIST:
            status, summary = "shadowed", ""
            error = (f"riskdr's built-in {i.name!r} takes precedence; register it under "
                     "another name")
        elif hint is not None:
            status, error = "not installed", f"optional: {hint}"
        elif key not in builtins and len(owners.get(key, ())) > 1:
            who = "; ".join(f"{d} ({v})" for v, d in sorted(owners[key], key=lambda x: x[1]))
            status, error = "broken", (f"{registry.plugin_label(i.group, i.name)} is "
                                       f"registered by more than one distribution: {who}")
        elif problem:
            status, error = "broken", f"failed to import ({i.value}): {problem}"
        out.append(PluginInfo(i.group, i.name, i.value, i.distribution, i.version, status,
                              summary, error, i.extra))
    return out


__all__ = ["list_plugins", "module_source", "static_summary"]
