"""``riskdr report``: a study's results as one self-contained HTML page."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def report(
    results: Annotated[Path, typer.Argument(help="A study results directory.")],
    out: Annotated[Path | None, typer.Option(
        help="HTML file to write (default: RESULTS/report.html).")] = None,
    videos: Annotated[bool, typer.Option(
        "--videos", help="Re-simulate each cell's best and worst seed and embed an animated "
                         "strip of each (headless rendering; skipped with a note without GL)."
    )] = False,
) -> None:
    """Write one self-contained report.html (figures embedded, no network fetches): config,
    environment, figures, summary, paired differences, per-cell outcomes, trials."""
    from riskdr_core.tools.report import write_report

    path = write_report(results, out, videos=videos, log=typer.echo)
    typer.echo(f"wrote {path}")


def register(app: typer.Typer) -> None:
    app.command("report", short_help="Write a study's self-contained report.html.")(report)
