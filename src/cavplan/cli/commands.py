"""The ``cavplan`` application: every command registered on :data:`app` (each implemented in its
own module of :mod:`cavplan.cli`), and :func:`main`, which runs it and maps errors to exit codes.

Errors the user can cause (bad snapshot, invalid planning input, unknown options, any
:class:`cavplan.cli.util.UsageError`) print one line ``error: ...`` on stderr and exit with code
2; :func:`main` never shows a traceback for them. Set ``CAVPLAN_TRACEBACK=1`` to get the
traceback of an unexpected (internal) error.
"""

from __future__ import annotations

import os
import sys
from typing import Annotated

import typer
from typer.exceptions import TyperException

from cavplan import __version__
from cavplan.cli.bench import bench, snapshots
from cavplan.cli.benchmark import benchmark_app
from cavplan.cli.campaign import campaign
from cavplan.cli.check import check
from cavplan.cli.experiment import experiment
from cavplan.cli.explain import explain
from cavplan.cli.keys import keys_app
from cavplan.cli.map import junctions, map_app
from cavplan.cli.mec import mec, vehicle
from cavplan.cli.plan import plan
from cavplan.cli.simulate import scenarios, simulate
from cavplan.cli.util import UsageError, set_output
from cavplan.planning.planner import InvalidPlanningInput
from cavplan.planning.snapshot import SnapshotError

EXIT_USAGE = 2  # bad input: snapshot, planning input or command line
EXIT_INTERNAL = 1  # unexpected error (a bug)

try:  # typer < 0.26 raises click's exceptions; newer typer vendors click (TyperException)
    import click

    _CLICK_ERRORS: tuple[type[BaseException], ...] = (click.ClickException,)
    _EXITS: tuple[type[BaseException], ...] = (typer.Exit, click.exceptions.Exit)
    _ABORTS: tuple[type[BaseException], ...] = (typer.Abort, click.exceptions.Abort)
except ImportError:  # pragma: no cover - click is not installed
    _CLICK_ERRORS, _EXITS, _ABORTS = (), (typer.Exit,), (typer.Abort,)

app = typer.Typer(
    name="cavplan",
    help="Motion planning for a connected automated vehicle at an occluded yield junction.",
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    # help texts are plain text: units such as [s] and extras such as cavplan[peers] must not
    # be read as rich markup (which would drop them)
    rich_markup_mode=None,
)


@app.callback(invoke_without_command=True)
def _root(
    ctx: typer.Context,
    show_version: Annotated[
        bool, typer.Option("--version", help="print the version and exit", is_eager=True)
    ] = False,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="no progress and no log messages on stderr")
    ] = False,
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="log what a run does (run metadata, stages)")
    ] = False,
) -> None:
    """Without a command, print the help (the app is a group, so commands can be added)."""
    if show_version:
        typer.echo(f"cavplan {__version__}")
        raise typer.Exit(0)
    if quiet and verbose:
        raise UsageError("--quiet and --verbose exclude each other")
    set_output(quiet=quiet, verbose=verbose)
    if ctx.invoked_subcommand is None:
        typer.echo(ctx.get_help())
        raise typer.Exit(0)


@app.command()
def version() -> None:
    """Print the cavplan version."""
    typer.echo(f"cavplan {__version__}")


# ---------------------------------------------------------------------------- further commands
# Registered here, each implemented in its own module.
app.command()(plan)
app.command()(bench)
app.command()(snapshots)
app.command()(simulate)
app.command()(scenarios)
app.add_typer(keys_app, name="keys")
app.add_typer(map_app, name="map")
app.command()(junctions)
app.add_typer(benchmark_app, name="benchmark")
app.command()(mec)
app.command()(vehicle)
app.command()(experiment)
app.command()(campaign)
app.command()(explain)
app.command()(check)


# ---------------------------------------------------------------------------- entry point


PIPE_COLUMNS = 160  # width of the tables printed to a pipe or a file


def _fail(message: str, code: int = EXIT_USAGE) -> None:
    sys.stdout.flush()
    sys.stderr.write(f"error: {' '.join(str(message).split())}\n")
    sys.stderr.flush()
    sys.exit(code)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``cavplan`` script: runs :data:`app`, maps errors to exit codes.
    Printed to a pipe or a file, the tables are laid out 160 columns wide (rich's default of
    80 would cut their headers and names), unless ``COLUMNS`` says otherwise."""
    from cavplan.studies.metadata import set_command

    set_command(None if argv is None else ["cavplan", *argv])
    pipe = not sys.stdout.isatty() and "COLUMNS" not in os.environ
    if pipe:
        os.environ["COLUMNS"] = str(PIPE_COLUMNS)
    try:
        _run(argv)
    finally:
        set_command(None)
        if pipe:
            os.environ.pop("COLUMNS", None)


def _run(argv: list[str] | None) -> None:
    try:
        rv = app(args=argv, prog_name="cavplan", standalone_mode=False)
    except _EXITS as exc:  # typer.Exit, --help
        sys.exit(exc.exit_code)
    except _ABORTS:
        _fail("aborted", 130)
    except (TyperException, *_CLICK_ERRORS) as exc:  # usage errors (exit code 2) and the like
        _fail(exc.format_message(), getattr(exc, "exit_code", EXIT_USAGE) or EXIT_USAGE)
    except (SnapshotError, InvalidPlanningInput, UsageError) as exc:
        _fail(str(exc))
    except Exception as exc:
        if os.environ.get("CAVPLAN_TRACEBACK"):
            raise
        _fail(f"internal error: {type(exc).__name__}: {exc}", EXIT_INTERNAL)
    sys.exit(rv if isinstance(rv, int) else 0)
