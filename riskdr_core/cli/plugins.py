"""``riskdr list-plugins``."""

from __future__ import annotations

import json
from typing import Annotated

import typer


def list_plugins(
    group: Annotated[str | None, typer.Option(help="Only this group (e.g. risk, spc).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    no_import: Annotated[bool, typer.Option(
        "--no-import", help="Read entry-point metadata only (no plugin is imported, so "
                            "summaries and broken plugins are not shown).")] = False,
) -> None:
    """List registered plugins: group, name, distribution, version, the optional extra it
    needs (with its requirements' installed versions), status, summary."""
    from riskdr_core import registry

    infos = registry.available(group) if no_import else registry.inspect_plugins(group)
    if as_json:
        typer.echo(json.dumps([i.as_dict() for i in infos], indent=2))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="riskdr plugins")
    for col in ("group", "name", "distribution", "version", "extra", "status", "summary"):
        table.add_column(col, overflow="fold")
    styles = {"broken": "red", "not installed": "yellow", "shadowed": "yellow"}
    for i in infos:
        style = styles.get(i.status)
        status = f"[{style}]{i.status}[/{style}]" if style else escape(i.status)
        summary = i.summary if style is None else i.error  # the reason / the install hint
        table.add_row(*(escape(x) for x in (i.group, i.name, i.distribution, i.version,
                                             i.extra)),
                      status, escape(summary))
    Console(width=160).print(table)


def register(app: typer.Typer) -> None:
    app.command("list-plugins")(list_plugins)
