"""Helpers shared by the commands (the modules of :mod:`cavplan.cli`): the one usage-error type
(:class:`UsageError`); checks of command-line arguments, each returning the reason an argument
is bad (None if it is fine), so that the command raises a one-line error with it before it
starts any work; and the one progress bar of long runs (:func:`progress_bar`)."""

from __future__ import annotations

import importlib.util
import logging
import math
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from cavplan.services.zenoh_link import endpoint_error, prefix_error

__all__ = [
    "UsageError",
    "endpoint_error",
    "make_out_dir",
    "missing_extra",
    "positive_seconds_error",
    "prefix_error",
    "progress_bar",
    "set_output",
    "writable_dir_error",
]


class UsageError(ValueError):
    """A user error a command detects (a bad argument, file or combination of options):
    printed as one ``error:`` line, exit code 2 (:func:`cavplan.cli.main`)."""


LOG = logging.getLogger("cavplan")
LINE_PERIOD = 10.0  # [s] without a terminal, a progress line at most this often (and at the end)
_QUIET = False


class _Stderr(logging.StreamHandler):
    """A handler writing to the ``sys.stderr`` of the moment (not the one at its making)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def set_output(quiet: bool = False, verbose: bool = False) -> None:
    """What the commands print on stderr besides errors: nothing (``quiet``), progress
    (default), progress and log messages of level INFO (``verbose``; warnings always)."""
    global _QUIET
    _QUIET = quiet
    level = logging.ERROR if quiet else logging.INFO if verbose else logging.WARNING
    if not LOG.handlers:
        handler = _Stderr()
        handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
        LOG.addHandler(handler)
    LOG.setLevel(level)


class LineProgress:
    """Progress as plain lines on stderr, for runs without a terminal (a CI log, a pipe, a
    batch job): ``description: done/total (p %), elapsed`` at most every :data:`LINE_PERIOD`
    and when a task is complete. The subset of :class:`rich.progress.Progress` the commands
    use: ``add_task``, ``advance``, ``update``, and use as a context manager."""

    def __init__(self, period: float = LINE_PERIOD, stream=None) -> None:
        self.period, self._stream = period, stream
        self._tasks: list[dict] = []
        self._t0 = time.monotonic()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def add_task(self, description: str, total: float | None = None, completed: float = 0):
        self._tasks.append({"description": description, "total": total, "done": completed,
                            "printed": -math.inf})  # fmt: skip
        return len(self._tasks) - 1

    def advance(self, task: int, advance: float = 1) -> None:
        self.update(task, advance=advance)

    def update(
        self, task: int, advance: float = 0, description: str | None = None,
        total: float | None = None, completed: float | None = None,
    ) -> None:  # fmt: skip
        t = self._tasks[task]
        t["done"] = (t["done"] if completed is None else completed) + advance
        if total is not None:
            t["total"] = total
        if description is not None:
            t["description"] = description
        now = time.monotonic()
        complete = t["total"] is not None and t["done"] >= t["total"]
        if complete or now - t["printed"] >= self.period:
            t["printed"] = now
            total = t["total"]
            share = f" ({100.0 * t['done'] / total:.0f} %)" if total else ""
            stream = self._stream or sys.stderr
            stream.write(f"{t['description']}: {t['done']:g}/{total if total else '?'}{share}, "
                         f"{now - self._t0:.0f} s elapsed\n")  # fmt: skip
            stream.flush()


def progress_bar(
    console: Console | None = None, remaining: bool = False
) -> Progress | LineProgress:
    """The commands' progress on stderr (``console``, default a new one). On a terminal a bar:
    description, bar, done/total, elapsed time (and the time to go with ``remaining``), gone
    when done; without one, plain lines (:class:`LineProgress`); nothing with ``--quiet``."""
    if not sys.stderr.isatty() and not _QUIET:
        return LineProgress()
    columns = [BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    if remaining:
        columns.append(TimeRemainingColumn())
    return Progress(
        "[progress.description]{task.description}", *columns,
        console=console or Console(stderr=True), transient=True, disable=_QUIET,
    )  # fmt: skip


EXTRAS = {  # extra → the modules a run needs of it
    "viz": ("foxglove", "mcap", "google.protobuf"),
    "sumo": ("libsumo", "sumolib"),
    "maps": ("lanelet2",),
    "peers": ("commonroad", "commonroad_dc"),
}


def missing_extra(extra: str) -> str | None:
    """Why the optional extra ``extra`` cannot be used (a module of it is not installed), as
    the line to print, or None: checked before a run starts, not at its end."""
    for module in EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):  # (a parent package missing, a broken install)
            found = False
        if not found:
            return (f"needs the '{extra}' extra ({module} is not installed): "
                    f"pip install 'cavplan[{extra}]'")  # fmt: skip
    return None


def positive_seconds_error(value: float, zero: bool = False) -> str | None:
    """Why ``value`` is not a finite time [s] above 0 (at or above 0 with ``zero``)."""
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero):
        bound = "at or above 0" if zero else "above 0"
        return f"need a finite number of seconds {bound}, not {value}"
    return None


def make_out_dir(path: Path, option: str = "--out") -> None:
    """Create the output directory ``path`` and check it can be written to, before a run:
    a :class:`UsageError` naming ``option`` otherwise."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{option}: cannot create {path}: {e.strerror}") from None
    if (why := writable_dir_error(path)) is not None:
        raise UsageError(f"{option}: cannot write to {path}: {why}")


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
