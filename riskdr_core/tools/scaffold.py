"""``riskdr new-plugin``: generate a working plugin package.

:func:`new_plugin` writes ``OUT/riskdr-<name>/``::

    pyproject.toml          distribution riskdr-<name>, its entry point(s) in riskdr's groups
    README.md               install, test, use
    riskdr_<name>/          the plugin: a small but real implementation (see KINDS)
    tests/test_<name>.py    pytest: protocol, numerics, registration

Kinds and what the generated plugin does:

* ``risk``: ``ρ(c) = (1 − β) mean_r c_r + β max_r c_r`` with a traced ``beta``;
* ``weights``: linear-rank weights ``g_k = max(0, 1 − r_k / (ρK))`` with a traced ``ρ``;
* ``spc``: Eq. (3) (:func:`riskdr_core.make_weighted`) with a softmax weight whose temperature is
  relative to the spread of the scores (``exp(−(s − min s) / (λ (max s − min s)))``);
* ``task``: a point mass driven by two velocity servos to the origin, with its own MJCF
  model, costs, initial states and a domain sampler written as rules of the generic
  ``uniform`` sampler (registered under ``riskdr.tasks`` and ``riskdr.samplers``).

Install it (``pip install -e OUT/riskdr-<name>``) and it works everywhere by name.
"""

from __future__ import annotations

import keyword
import re
from importlib import resources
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


def _template(*parts: str) -> str | None:
    """The text of a template shipped in ``riskdr_core/templates`` (``None`` if absent)."""
    path = resources.files("riskdr_core").joinpath("templates", *parts)
    return path.read_text(encoding="utf-8") if path.is_file() else None


def render(kind: str, name: str) -> dict[str, str]:
    """The generated files of a plugin package: relative path -> text (writes nothing).

    Templates are package data (``riskdr_core/templates/<kind>/*.tmpl`` and the shared
    ``pyproject_*.toml.tmpl`` / ``README.md.tmpl``), filled with :class:`string.Template`.
    """
    check_kind(kind)
    check_name(name)
    pkg = f"riskdr_{name}"
    camel = "".join(p.capitalize() for p in name.split("_"))
    subs = {"name": name, "pkg": pkg, "dist": f"riskdr-{name.replace('_', '-')}",
            "Camel": camel, "kind": kind, "what": KINDS[kind]}
    pyproject = (_template("pyproject_head.toml.tmpl") + _template(kind, "entry_points.toml.tmpl")
                 + _template("pyproject_tail.toml.tmpl")
                 + (_template(kind, "package_data.toml.tmpl") or ""))
    files = {
        "pyproject.toml": pyproject,
        "README.md": _template("README.md.tmpl") + _template(kind, "README.md.tmpl"),
        f"{pkg}/__init__.py": _template(kind, "module.py.tmpl"),
        f"tests/test_{name}.py": _template(kind, "test.py.tmpl"),
    }
    xml = _template(kind, "model.xml.tmpl")
    if xml is not None:
        files[f"{pkg}/model.xml"] = xml
    return {path: Template(text).substitute(subs) for path, text in files.items()}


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
