"""The ``riskdr`` command: a thin typer shell over library functions.

Each command group lives in its own module and is registered here. User errors
(:class:`riskdr_core.RiskdrError`, and an OS error on a path such as a name too long for the
filesystem) print one line and exit with status 2, no traceback; running
out of host or device memory prints one line (with what to lower) and exits with status 1.
"""

from __future__ import annotations

import os
import sys
from typing import Annotated

import typer

from riskdr_core.errors import RiskdrError

HELP_WIDTH = 120
"""Columns of ``--help`` when stdout is not a terminal (piped, captured): not 80."""

app = typer.Typer(
    name="riskdr",
    help="Risk-aware domain randomization for sampling-based predictive control.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # click's plain help: option names in a column of at most 30 characters, descriptions
    # wrapped in the rest of the terminal's width (rich's six-column panels left them
    # about 19 characters at 80 columns) and flags without a value placeholder
    rich_markup_mode=None,
    context_settings={"max_content_width": HELP_WIDTH},
)


def _version(value: bool) -> None:
    if value:
        from riskdr_core import __version__

        typer.echo(f"riskdr {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Risk-aware domain randomization for sampling-based predictive control."""


def _register() -> None:
    from riskdr_core.cli import bench, plugins, report, run, scaffold, serve, study, view

    for module in (plugins, run, study, report, view, serve, bench, scaffold):
        module.register(app)


_register()


def fail(message: str) -> None:
    """Print a one-line error and exit with status 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def main() -> None:
    """Console-script entry point."""
    if "COLUMNS" not in os.environ and not sys.stdout.isatty():
        # help and tables would fall back to 80 columns; a pipe or a log is not a terminal
        os.environ["COLUMNS"] = str(HELP_WIDTH)
    # click's exceptions as typer raises them (typer may vendor its own click)
    errors = sys.modules[typer.BadParameter.__module__]
    usage_error, click_exception = errors.UsageError, errors.ClickException
    no_args = getattr(errors, "NoArgsIsHelpError", ())
    try:
        code = app(standalone_mode=False)
    except no_args as exc:  # `riskdr` alone: its help, as before
        typer.echo(exc.ctx.get_help() if exc.ctx is not None else str(exc), err=True)
        sys.exit(2)
    except usage_error as exc:  # a bad option value, a missing argument: one line
        where = exc.ctx.command_path if exc.ctx is not None else "riskdr"
        typer.echo(f"error: {exc.format_message()} (see {where} --help)", err=True)
        sys.exit(2)
    except click_exception as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except RiskdrError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except OSError as exc:  # a path the OS refused (name too long, ...) past the checks
        if exc.filename is None:
            raise
        from riskdr_core.user_paths import os_reason, shown

        typer.echo(f"error: {shown(exc.filename)}: {os_reason(exc)}", err=True)
        sys.exit(2)
    except (MemoryError, RuntimeError) as exc:  # out of host or device memory: one line
        from riskdr_core.experiment.memory import OOM_ADVICE, out_of_memory

        reason = out_of_memory(exc)
        if reason is None:
            raise
        typer.echo(f"error: out of memory ({reason}); {OOM_ADVICE}", err=True)
        sys.exit(1)
    except (KeyboardInterrupt, typer.Abort):
        typer.echo("interrupted", err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
