"""Helpers shared by the commands (:mod:`cavplan.cli` and the ``cli_*`` modules): checks of
command-line arguments, each returning the reason an argument is bad (None if it is fine), so
that the command raises its own one-line error with it before it starts any work; and the one
progress bar of long runs (:func:`progress_bar`)."""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from cavplan.v2x.zenoh_link import endpoint_error, prefix_error

__all__ = [
    "endpoint_error",
    "positive_seconds_error",
    "prefix_error",
    "progress_bar",
    "writable_dir_error",
]


def progress_bar(console: Console | None = None, remaining: bool = False) -> Progress:
    """The commands' progress bar on stderr (``console``, default a new one): description, bar,
    done/total, elapsed time (and the time to go with ``remaining``); shown only on a terminal
    and gone when done."""
    columns = [BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    if remaining:
        columns.append(TimeRemainingColumn())
    return Progress(
        "[progress.description]{task.description}", *columns,
        console=console or Console(stderr=True), transient=True, disable=not sys.stderr.isatty(),
    )  # fmt: skip


def positive_seconds_error(value: float, zero: bool = False) -> str | None:
    """Why ``value`` is not a finite time [s] above 0 (at or above 0 with ``zero``)."""
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero):
        bound = "at or above 0" if zero else "above 0"
        return f"need a finite number of seconds {bound}, not {value}"
    return None


def writable_dir_error(path: Path) -> str | None:
    """Create the directory ``path`` (with its parents) and try a file in it: the reason it
    cannot be written to (the OS's), None if it can."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        return exc.strerror or str(exc)
    return None
