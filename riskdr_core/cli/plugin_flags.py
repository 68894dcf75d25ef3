"""Plugin options as command-line flags, declared by the plugins' own config schemas.

A field of a built-in plugin's config model becomes a flag of the commands that take the
plugin's group when the field declares one: ``Field(..., json_schema_extra={"cli":
"--workers"})`` (the ``ray`` executor's ``--workers``, ``cvar``'s ``--alpha``). The flag sets
that option of the chosen plugin, its help is the field's description, its value is
checked by the plugin's model, and a flag the chosen plugin does not take is refused in one
line naming the plugins that take it. Several plugins may declare one flag for the same
option (``var`` and ``cvar``: ``--alpha``).

Only riskdr's own plugins are read here, from their source (nothing is imported when the
CLI starts; a third party's code never runs on ``riskdr --help``). Any plugin's options,
built-in or not, also go through the plugin syntax (``--risk name:key=value``,
``--executor name:key=value``) or ``--set``.
"""

from __future__ import annotations

import ast
import functools
import inspect
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import typer

from riskdr_core.errors import ConfigError

GROUPS: dict[str, tuple[str, str, str]] = {
    "risk": ("--risk", "risk operator", "operators"),
    "spc": ("--algorithm", "SPC algorithm", "algorithms"),
    "executors": ("--executor", "executor", "executors"),
}
"""Group -> (the flag choosing its plugin, its noun, the plural) for the commands' flags."""

_SCALARS = (bool, int, float, str)


@dataclass(frozen=True)
class PluginFlag:
    """A flag some built-in plugins of ``group`` declare for their option ``field``."""

    flag: str  # "--ray-address"
    group: str  # "executors"
    field: str  # "address"
    owners: tuple[str, ...]  # the plugins that declare it: ("ray",)
    kind: type  # the value's type on the command line
    description: str

    @property
    def param(self) -> str:
        """The command function's parameter name (``ray_address``)."""
        return self.flag.lstrip("-").replace("-", "_")

    @property
    def help(self) -> str:
        choose = GROUPS[self.group][0]
        text = self.description.rstrip(".")
        owners = "/".join(self.owners[:3]) + (f" (+{len(self.owners) - 3} more)"
                                              if len(self.owners) > 3 else "")
        return f"With {choose} {owners}: {text}."


def _kind(annotation: Any) -> type:
    args = [a for a in typing.get_args(annotation) if a is not type(None)] or [annotation]
    return args[0] if len(args) == 1 and args[0] in _SCALARS else str


def _literal(node: ast.AST | None, default: Any = None) -> Any:
    try:
        return ast.literal_eval(node) if node is not None else default
    except ValueError:  # not a literal (an f-string, a name): not a flag's text
        return default


def _fields(classes: dict[str, ast.ClassDef], name: str) -> dict[str, ast.AnnAssign]:
    """The annotated fields of class ``name``, its bases' (of the same module) first."""
    cls = classes.get(name)
    if cls is None:
        return {}
    out: dict[str, ast.AnnAssign] = {}
    for base in cls.bases:
        if isinstance(base, ast.Name):
            out |= _fields(classes, base.id)
    for stmt in cls.body:
        if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
            out[stmt.target.id] = stmt
    return out


def static_flags(source: str, factory: str) -> list[tuple[str, str, type, str]]:
    """``(flag, field, kind, description)`` of each field that the config model of the
    ``@plugin(Config, ...)`` factory ``factory`` in ``source`` declares a flag for
    (``Field(..., json_schema_extra={"cli": "--flag"})``), read from the source alone."""
    tree = ast.parse(source)
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    config = None
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == factory:
            for dec in node.decorator_list:
                name = (dec.func.id if isinstance(dec.func, ast.Name) else dec.func.attr
                        if isinstance(dec.func, ast.Attribute) else None
                        ) if isinstance(dec, ast.Call) else None
                if name == "plugin" and dec.args and isinstance(dec.args[0], ast.Name):
                    config = dec.args[0].id
    out = []
    for name, stmt in _fields(classes, config or "").items():
        call = stmt.value
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)
                and call.func.id == "Field"):
            continue
        kw = {k.arg: k.value for k in call.keywords if k.arg}
        extra = _literal(kw.get("json_schema_extra"), {})
        flag = extra.get("cli") if isinstance(extra, dict) else None
        if isinstance(flag, str):
            kinds = [k for k in _SCALARS if k.__name__ in ast.unparse(stmt.annotation)]
            out.append((flag, name, kinds[0] if len(kinds) == 1 else str,
                        _literal(kw.get("description"), name) or name))
    return out


@functools.cache
def declared_flags(group: str) -> tuple[PluginFlag, ...]:
    """The flags riskdr's own plugins of ``group`` declare, read from their source (the
    CLI starts without importing a plugin; a plugin whose source cannot be read declares
    none, and one whose optional dependencies are missing still declares its flags, so
    that using them names what to install)."""
    from riskdr_core import registry
    from riskdr_core.plugin_listing import module_source

    found: dict[str, PluginFlag] = {}
    for info in registry.available(group):
        if info.distribution != registry.BUILTIN_DIST:
            continue
        module, _, factory = info.value.partition(":")
        located = module_source(module.strip())
        if located is None:
            continue
        source = located[0]
        try:
            flags = static_flags(source, factory.split()[0] if factory else "")
        except SyntaxError:  # a broken built-in shows in `riskdr list-plugins`, not here
            continue
        for flag, name, kind, description in flags:
            if flag in found:
                prev = found[flag]
                assert prev.field == name, f"{flag}: one flag for two options"
                found[flag] = PluginFlag(flag, group, name, (*prev.owners, info.name),
                                         prev.kind, prev.description)
            else:
                found[flag] = PluginFlag(flag, group, name, (info.name,), kind, description)
    return tuple(found.values())


def check_flags(given: dict[PluginFlag, Any], group: str, name: str) -> dict[str, Any]:
    """The options ``given`` flags of ``group`` set on plugin ``name`` (``{field: value}``).

    Raises:
      ConfigError: a flag the plugin does not take (one line: the flags, the plugin, the
        plugins that take them).
    """
    from riskdr_core import registry

    flags = [f for f, v in given.items() if f.group == group and v is not None]
    if not flags:
        return {}
    fields = registry.config_model(group, name).model_fields
    missing = [f for f in flags if f.field not in fields]
    if missing:
        choose, noun, plural = GROUPS[group]
        takes = sorted(set.intersection(*(set(f.owners) for f in missing)))
        opts = ", ".join(f.flag for f in missing)
        names = " or ".join(f.field for f in missing)
        example = f" (e.g. {choose} {takes[0]})" if takes else ""
        raise ConfigError(f"{opts}: {noun} {name!r} has no {names} option; {plural} that "
                          f"take it: {', '.join(takes) or 'none'}{example}")
    return {f.field: v for f, v in given.items() if f in flags}


def with_plugin_flags(groups: Sequence[str], *, before: str
                      ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Add the flags the built-in plugins of ``groups`` declare to a typer command, in front
    of its parameter ``before``; the command gets them as ``plugin_options``
    (``{PluginFlag: value}``, the flags given)."""

    def wrap(command: Callable[..., Any]) -> Callable[..., Any]:
        flags = [f for g in groups for f in declared_flags(g)]
        sig = inspect.signature(command)
        # Annotations as objects, not the strings of ``from __future__ import
        # annotations``: a ``__signature__`` is read as given (typer < 0.29 takes a
        # parameter's Option/Argument from the signature and would lose them all).
        try:
            hints = typing.get_type_hints(command, include_extras=True)
        except NameError:  # a name only imported for type checkers: as written
            hints = dict(command.__annotations__)
        params = [p.replace(annotation=hints.get(p.name, p.annotation))
                  for p in sig.parameters.values() if p.name != "plugin_options"]
        extra = {f.param: Annotated[f.kind | None, typer.Option(f.flag, help=f.help)]
                 for f in flags}
        at = next(i for i, p in enumerate(params) if p.name == before)
        params[at:at] = [inspect.Parameter(n, inspect.Parameter.POSITIONAL_OR_KEYWORD,
                                           default=None, annotation=a)
                         for n, a in extra.items()]

        @functools.wraps(command)
        def run(**kwargs: Any) -> Any:
            given = {f: kwargs.pop(f.param, None) for f in flags}
            return command(**kwargs, plugin_options={f: v for f, v in given.items()
                                                     if v is not None})

        run.__signature__ = sig.replace(parameters=params)  # type: ignore[attr-defined]
        run.__annotations__ = {k: v for k, v in hints.items()
                               if k != "plugin_options"} | extra
        return run

    return wrap
