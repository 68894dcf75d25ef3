"""Plugin discovery through ``importlib.metadata`` entry points.

One entry-point group per protocol (``riskdr.risk``, ``riskdr.weights``, ``riskdr.spc``,
``riskdr.samplers``, ``riskdr.tasks``, ``riskdr.backends``, ``riskdr.executors``). The
built-ins register through exactly these groups. :func:`available` reads metadata only
(nothing is imported); :func:`load` imports only the named plugin, checks it against its
protocol and validates its pydantic config, and probes the built object (:mod:`riskdr_core.probe`);
:func:`inspect_plugins` imports every plugin to report broken ones.

Names. A name registered by riskdr itself (the built-ins) always means the built-in: a
third-party plugin of the same group and name is listed as ``shadowed`` and never loaded.
Two third-party distributions registering one name are refused (riskdr picks none).
Optional dependencies: an entry point that names extras (``warp = "mod:warp [warp]"``) is
``not installed``, with its ``pip install`` hint, while those extras' packages are missing.

Faults. A plugin that fails to import (an exception, ``sys.exit()``, a Ctrl-C during a slow
import) or whose build raises is a :class:`~riskdr_core.errors.PluginLoadError` with a
one-line message naming it, the error and its file and line
(:func:`riskdr_core.faults.describe_exception`); :func:`inspect_plugins` lists it as
``broken``. :func:`as_plugin_error` turns what a third-party plugin's code raised while a
run called it into a one-line :class:`~riskdr_core.errors.PluginRunError`.
"""

from __future__ import annotations

import difflib
import importlib.metadata as md
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from riskdr_core.errors import (
    ConfigError,
    PluginLoadError,
    PluginNotFoundError,
    PluginRunError,
    RiskdrError,
)
from riskdr_core.faults import describe_exception, fault_site
from riskdr_core.plugin import Plugin
from riskdr_core.protocols import PROTOCOLS

PREFIX = "riskdr."
GROUPS: tuple[str, ...] = tuple(PROTOCOLS)


@dataclass(frozen=True)
class PluginInfo:
    """Metadata of one registered plugin (read without importing it)."""

    group: str
    name: str
    value: str
    distribution: str
    version: str
    status: str = "unchecked"  # "ok", "broken", "not installed", "shadowed" or "unchecked"
    summary: str = ""
    error: str = ""
    # the optional extra(s) it needs and their installed requirements, e.g.
    # "evosax: evosax 0.3.2" ("" for a plugin that needs none)
    extra: str = ""

    def as_dict(self) -> dict[str, str]:
        return dict(group=self.group, name=self.name, value=self.value,
                    distribution=self.distribution, version=self.version,
                    status=self.status, summary=self.summary, error=self.error,
                    extra=self.extra)


def _group(group: str) -> str:
    short = group.removeprefix(PREFIX)
    if short not in PROTOCOLS:
        raise PluginNotFoundError(
            f"unknown plugin group {group!r}; groups are: {', '.join(GROUPS)}"
            + _suggest(short, GROUPS))
    return short


def plugin_label(group: str, name: str) -> str:
    """How messages name a plugin: ``riskdr.backends plugin 'warp'``."""
    return f"{PREFIX}{group} plugin {name!r}"


def _suggest(name: str, names: Any) -> str:
    close = difflib.get_close_matches(name, list(names), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _entry_points(group: str) -> list[tuple[md.EntryPoint, str, str]]:
    out = []
    seen: set[tuple[str, str, str]] = set()
    for ep in md.entry_points(group=PREFIX + group):
        dist = ep.dist.metadata["Name"] if ep.dist is not None else "?"
        version = ep.dist.version if ep.dist is not None else "?"
        key = (ep.name, ep.value, dist)
        if key in seen:  # the same distribution seen twice on sys.path
            continue
        seen.add(key)
        out.append((ep, dist, version))
    return out


def available(group: str | None = None) -> list[PluginInfo]:
    """Registered plugins (of one group, or all), from metadata only: imports nothing.

    Returns:
      ``PluginInfo`` records with ``group``, ``name``, ``distribution`` and ``version``,
      sorted by group then name.
    """
    groups = [_group(group)] if group else list(GROUPS)
    infos = [PluginInfo(g, ep.name, ep.value, dist, ver, extra=describe_extra(ep))
             for g in groups for ep, dist, ver in _entry_points(g)]
    return sorted(infos, key=lambda i: (GROUPS.index(i.group), i.name, i.distribution))


def names(group: str) -> list[str]:
    """Sorted unique plugin names of a group."""
    return sorted({i.name for i in available(group)})


BUILTIN_DIST = "riskdr"
"""The distribution of the built-in plugins: its names take precedence over a third party's."""


def _find(group: str, name: str) -> tuple[md.EntryPoint, str, str]:
    matches = [(ep, d, v) for ep, d, v in _entry_points(group) if ep.name == name]
    builtin = [m for m in matches if m[1] == BUILTIN_DIST]
    if builtin:  # a built-in name always means the built-in (see shadowed())
        matches = builtin[:1]
    if not matches:
        known = names(group)
        raise PluginNotFoundError(
            f"no {PREFIX}{group} plugin named {name!r}; available: {', '.join(known) or 'none'}"
            + _suggest(name, known))
    if len({(ep.value, d) for ep, d, _ in matches}) > 1:
        who = "; ".join(f"{d} {v} ({ep.value})" for ep, d, v in matches)
        raise PluginLoadError(
            f"{plugin_label(group, name)} is registered by more than one distribution: {who}; "
            "uninstall one of them (riskdr picks none silently)")
    return matches[0]


def _extra_requirements(ep: md.EntryPoint) -> list[str]:
    """Package names the extras an entry point names require (``[]`` if it names none)."""
    if not ep.extras or ep.dist is None:
        return []
    out = []
    for req in ep.dist.requires or []:
        spec, _, marker = req.partition(";")
        extra = re.search(r"""extra\s*==\s*["']([^"']+)["']""", marker)
        pkg = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", spec)
        if extra is not None and extra.group(1) in ep.extras and pkg is not None:
            out.append(pkg.group(1))
    return list(dict.fromkeys(out))


def describe_extra(ep: md.EntryPoint) -> str:
    """``"evosax: evosax 0.3.2"``: the extras an entry point names and the installed version
    of each of their requirements ("not installed" where missing); ``""`` if it names none."""
    if not ep.extras:
        return ""
    parts = []
    for pkg in _extra_requirements(ep):
        try:
            parts.append(f"{pkg} {md.version(pkg)}")
        except md.PackageNotFoundError:
            parts.append(f"{pkg} not installed")
    return f"{','.join(ep.extras)}: {', '.join(parts)}" if parts else ",".join(ep.extras)


def missing_extra(ep: md.EntryPoint) -> str | None:
    """The install hint of an entry point whose optional dependencies are missing, else None.

    An entry point may name extras of its distribution (``warp = "pkg.mod:warp [warp]"`` in
    ``pyproject.toml``); when a requirement of such an extra is not installed the plugin is
    "not installed", not broken.
    """
    for pkg in _extra_requirements(ep):
        try:
            md.distribution(pkg)
        except md.PackageNotFoundError:
            assert ep.dist is not None  # _extra_requirements is empty without it
            return f'pip install "{ep.dist.metadata["Name"]}[{",".join(ep.extras)}]"'
    return None


def load_plugin(group: str, name: str, *, check_extras: bool = True) -> Plugin:
    """Import the named plugin's :class:`Plugin` declaration (no config applied).

    ``check_extras=False`` imports it even while the optional dependencies its entry point
    names are missing (for its config model: a plugin module that imports them only when
    it builds still imports); :func:`load` always checks them.

    Raises:
      PluginNotFoundError: no such plugin.
      PluginLoadError: it is not installed, its import fails (also by ``sys.exit()`` or
        ``KeyboardInterrupt``), or it is not a :class:`Plugin`.
    """
    group = _group(group)
    ep, dist, _ = _find(group, name)
    hint = missing_extra(ep) if check_extras else None
    if hint is not None:
        raise PluginLoadError(f"{plugin_label(group, name)} is not installed: it needs "
                              f"optional dependencies; install them with: {hint}")
    try:
        obj = ep.load()
    # a plugin that fails to import must not crash riskdr: not even one that calls
    # sys.exit() at import, or a slow import cut short with Ctrl-C
    except (Exception, SystemExit, KeyboardInterrupt) as exc:
        raise PluginLoadError(
            f"{plugin_label(group, name)} from {dist} failed to import ({ep.value}): "
            f"{describe_exception(exc)}") from exc
    if not isinstance(obj, Plugin):
        raise PluginLoadError(
            f"{plugin_label(group, name)} from {dist}: {ep.value} is a {type(obj).__name__}, "
            "not a riskdr_core.Plugin (decorate its build function with @riskdr_core.plugin)")
    return obj


def format_validation_error(where: str, exc: ValidationError, model: type | None = None
                            ) -> str:
    """One line per problem: field, value given and what is allowed (an unknown key lists
    ``model``'s fields)."""
    from riskdr_core.validation import format_errors

    return format_errors(exc, f"config for {where}", model)


def load(group: str, name: str, **config: Any) -> Any:
    """Load a plugin by group and name and build it with its validated config.

    Example: ``op = riskdr_core.load("risk", "cvar", alpha=0.2)``; then ``op(costs)`` maps
    costs of shape ``(K, R)`` to ``(K,)``.

    Raises:
      PluginNotFoundError: no such plugin (the message lists available names).
      PluginLoadError: the plugin fails to import, its build raises, it breaks its protocol
        or is duplicated.
      ConfigError: the config does not validate (names field, value and what is allowed).
    """
    group = _group(group)
    spec = load_plugin(group, name)
    config_model = spec.config
    try:
        cfg = config_model(**config)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(plugin_label(group, name), exc,
                                                  config_model)) from None
    try:
        obj = spec.build(cfg)
    except RiskdrError:  # the plugin's own message for the user (e.g. a missing file)
        raise
    except (Exception, SystemExit) as exc:  # its build function failed: name it, one line
        raise PluginLoadError(f"{plugin_label(group, name)} failed to build: "
                              f"{describe_exception(exc)}") from exc
    protocol = PROTOCOLS[group]
    if not isinstance(obj, protocol):
        raise PluginLoadError(
            f"{plugin_label(group, name)} built a {type(obj).__name__}, expected a "
            f"riskdr_core.{protocol.__name__}")
    from riskdr_core.probe import probe

    problem = probe(group, obj)
    if problem:
        raise PluginLoadError(f"{plugin_label(group, name)} breaks the "
                              f"riskdr_core.{protocol.__name__} contract: {problem}")
    return obj


def config_model(group: str, name: str) -> type:
    """The pydantic config model of a plugin (imports it)."""
    return load_plugin(group, name).config


def inspect_plugins(group: str | None = None) -> list[PluginInfo]:
    """Like :func:`available`, but imports each plugin and reports broken ones.

    A plugin whose import fails, whose object is not a ``Plugin``, whose default config does
    not build a protocol object that passes its probe (:mod:`riskdr_core.probe`), or whose
    name two third-party distributions register is returned with ``status="broken"`` and the
    reason in ``error``; nothing raises. A plugin whose optional dependencies (the extras
    its entry point names) are missing is ``"not installed"`` with the install hint in
    ``error``; a third-party plugin named like a built-in is ``"shadowed"`` (the built-in
    wins).
    """
    out = []
    infos = available(group)
    counts: dict[tuple[str, str], int] = {}
    for info in infos:
        counts[(info.group, info.name)] = counts.get((info.group, info.name), 0) + 1
    builtins = {(i.group, i.name) for i in infos if i.distribution == BUILTIN_DIST}
    for info in infos:
        status, summary, error = "ok", "", ""
        if (info.group, info.name) in builtins and info.distribution != BUILTIN_DIST:
            out.append(PluginInfo(info.group, info.name, info.value, info.distribution,
                                  info.version, "shadowed", "", (
                                      f"riskdr's built-in {info.name!r} takes precedence; "
                                      f"register it under another name"), info.extra))
            continue
        ep = next((ep for ep, d, _ in _entry_points(info.group)
                   if ep.name == info.name and d == info.distribution), None)
        hint = missing_extra(ep) if ep is not None else None
        if hint is not None:
            out.append(PluginInfo(info.group, info.name, info.value, info.distribution,
                                  info.version, "not installed", "",
                                  f"optional: {hint}", info.extra))
            continue
        try:
            if counts[(info.group, info.name)] > 1:
                _find(info.group, info.name)  # raises with both distributions named
            spec = load_plugin(info.group, info.name)
            summary = spec.summary
            load(info.group, info.name)
        except (Exception, SystemExit) as exc:  # report, never crash the listing
            status, error = "broken", str(exc)
        out.append(PluginInfo(info.group, info.name, info.value, info.distribution,
                              info.version, status, summary, error, info.extra))
    return out


def fault_plugin(exc: BaseException, names: Sequence[tuple[str, str]] = ()) -> str | None:
    """``"riskdr.risk plugin 'x'"``: the third-party plugin whose code
    raised ``exc`` (:func:`riskdr_core.faults.fault_site`), or None where the innermost
    frame outside JAX, NumPy and MuJoCo is riskdr's own (a bug of riskdr keeps its traceback).

    ``names``: the ``(group, name)`` plugins the failed run used; a module that registers
    several plugins is named by those of them (all of them if none).
    """
    site = fault_site(exc)
    if site is None:
        return None
    where = Path(site[0]).resolve()
    found = []
    for info in available():  # the plugins whose (imported) top-level package holds it
        module = sys.modules.get(info.value.partition(":")[0].strip().split(".")[0])
        spec = module.__spec__ if module is not None else None
        if spec is None or spec.origin is None:
            continue
        roots = [Path(r).resolve() for r in spec.submodule_search_locations or ()]
        if Path(spec.origin).resolve() == where or any(r in where.parents for r in roots):
            if info.distribution == BUILTIN_DIST:
                return None
            found.append((info.group, info.name))
    if not found:
        return None
    used = [f for f in found if f in set(names)] or found
    return " or ".join(plugin_label(g, n) for g, n in used)


def as_plugin_error(exc: Exception, names: Sequence[tuple[str, str]] = (),
                    during: str = "the run") -> Exception:
    """``exc`` as a one-line :class:`~riskdr_core.errors.PluginRunError` naming the plugin
    (:func:`fault_plugin`) when a third-party plugin's code raised it; else ``exc`` itself
    (a :class:`~riskdr_core.errors.RiskdrError` already speaks to the user, and riskdr's own
    failures keep their traceback)."""
    if isinstance(exc, RiskdrError):
        return exc
    who = fault_plugin(exc, names)
    if who is None:
        return exc
    err = PluginRunError(f"{who} failed during {during}: {describe_exception(exc)}")
    err.__cause__ = exc
    return err
