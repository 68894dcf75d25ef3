"""``riskdr list-plugins``."""

from __future__ import annotations

import json
from typing import Annotated

import typer

WIDE_TABLE = 150
"""Terminal columns from which ``riskdr list-plugins`` shows every column side by side."""


def list_plugins(
    group: Annotated[str | None, typer.Option(help="Only this group (e.g. risk, spc).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    check: Annotated[bool, typer.Option(
        "--check", help="Import each plugin and build it with its defaults: status ok, or "
                        "broken with the reason (slower: imports JAX, MuJoCo, ...).")] = False,
    no_import: Annotated[bool, typer.Option(
        "--no-import", hidden=True, help="The default (kept for older scripts).")] = False,
) -> None:
    """List registered plugins: group, name, distribution, version, the optional extra it
    needs (with its requirements' installed versions), status, summary.

    Reads entry-point metadata and each plugin's source (no plugin is imported): status
    unchecked, not installed, shadowed, or broken where metadata or the source tells.
    --check imports and builds every plugin.
    """
    from riskdr_core import plugin_listing, registry

    del no_import  # listing never imports a plugin unless --check
    infos = registry.inspect_plugins(group) if check else plugin_listing.list_plugins(group)
    if as_json:
        typer.echo(json.dumps([i.as_dict() for i in infos], indent=2))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()  # the terminal's width (COLUMNS where set)
    # narrower than WIDE_TABLE: distribution, version and extra go under the summary
    wide = console.width >= WIDE_TABLE
    table = Table(title="riskdr plugins")
    for col in (("group", "name", "distribution", "version", "extra", "status", "summary")
                if wide else ("group", "name", "status", "summary")):
        table.add_column(col, overflow="fold", no_wrap=col in ("group", "name"))
    styles = {"broken": "red", "not installed": "yellow", "shadowed": "yellow"}
    notes = []  # narrow: the reasons / install hints below the table, each on one line
    for i in infos:
        style = styles.get(i.status)
        status = f"[{style}]{i.status}[/{style}]" if style else escape(i.status)
        summary = i.summary if style is None else i.error  # the reason / the install hint
        if wide:
            table.add_row(*(escape(x) for x in (i.group, i.name, i.distribution, i.version,
                                                 i.extra)),
                          status, escape(summary))
        else:
            if style is not None:
                notes.append(f"{i.group} {i.name}: {summary}")
                summary = "(see below)"
            origin = escape(f"{i.distribution} {i.version}".strip())
            table.add_row(escape(i.group),
                          escape(i.name) + (f"\n[dim]{origin}[/dim]" if origin else ""), status,
                          escape(summary) + (f"\n[dim]extra {escape(i.extra)}[/dim]"
                                             if i.extra else ""))
    console.print(table)
    for note in notes:
        console.print(note, markup=False, highlight=False, soft_wrap=True)
    if not check:
        typer.echo("status from metadata and source; riskdr list-plugins --check imports and "
                   "builds each plugin")


def register(app: typer.Typer) -> None:
    app.command("list-plugins",
                short_help="List the installed plugins: version, status, summary.")(list_plugins)
