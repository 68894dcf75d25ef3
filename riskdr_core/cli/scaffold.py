"""``riskdr new-plugin``: generate a plugin package skeleton that works as is."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def new_plugin(
    kind: Annotated[str, typer.Argument(
        help="What to generate: risk, weights, spc or task.", show_default=False)],
    name: Annotated[str, typer.Argument(
        help="Plugin name: a lowercase identifier such as mean_max (the package is "
             "riskdr_<name>).", show_default=False)],
    out: Annotated[Path, typer.Option(
        help="Directory to create the package in (as OUT/riskdr-<name>).")] = Path("."),
) -> None:
    """Create a plugin package: pyproject.toml with its entry point, a minimal real
    implementation, a README and a passing pytest file."""
    from riskdr_core.tools import scaffold
    root = scaffold.new_plugin(kind, name, out)
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        typer.echo(f"  {path}")
    typer.echo(f"created {root}: {scaffold.KINDS[kind]}")
    typer.echo(f"next: pip install -e {root} && python -m pytest -q {root}")


def register(app: typer.Typer) -> None:
    app.command("new-plugin", short_help="Write a plugin package to start from.")(new_plugin)
