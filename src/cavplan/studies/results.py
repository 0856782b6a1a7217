"""The results file of a campaign, ``results.jsonl``: one JSON object per line and job
(episode index, planner), appended as jobs finish (:func:`cavplan.studies.runner.run_campaign`).

Reading is strict: a torn row (the beginning of a JSON object cut off, as an interrupted run
leaves its last line; a run resumed after it starts a new line, so it may be followed by more)
and blank lines are skipped; any other line that is not JSON, and a row of the current
sampler version with a missing or mistyped field, is a :class:`ResultsError` naming the file
and the line. A job appended twice counts once (:func:`unique_rows`). A writer holds an
exclusive lock (:func:`appending`), so two campaigns never append to one file: the portable
lock of the ``filelock`` package on ``results.jsonl.lock`` beside the file, and where
``fcntl`` exists also ``flock`` on the file itself (the lock of the code before the lock
file). Nothing here drives an episode: the module is left out of
:func:`cavplan.studies.campaign.code_fingerprint`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TextIO

from filelock import FileLock, Timeout

from cavplan.io.safe_open import read_text

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: the lock file alone
    fcntl = None

MAX_BYTES = 1 << 30  # a results.jsonl read whole (30,000 rows take 22 MB)


def job_key(row: dict) -> tuple[int, str]:
    """(index, planner) of a row: the job it is the result of."""
    return int(row["index"]), str(row["planner"])


class ResultsError(ValueError):
    """A results.jsonl that cannot be read, or a line of it that is not a result row."""


class CampaignBusy(RuntimeError):
    """Another campaign process is appending to the same results.jsonl."""

    def __init__(self, path: Path):
        super().__init__(f"another campaign is writing to {path}; wait for it or stop it")


# fields of a result row (cavplan.studies.campaign.run_job) and their types, checked before a row is
# resumed, aggregated or replayed; numbers must be finite (a missing value is null)
ROW_STRINGS = ("planner", "fault", "outcome")
ROW_NUMBERS = ("t_pga", "t_pga_context", "min_d_lane", "max_abs_jerk", "p95_abs_jerk",
               "planned_jerk_max", "planned_jerk_max_all", "planned_jerk_max_nominal",
               "fail_safe_cycles", "jerk_relaxed_cycles", "emergency_cycles",
               "risk_relaxed_cycles", "fallback_cycles", "plan_p99_ms", "p_rel_min",
               "fallback_reaction_s", "wall_s")  # fmt: skip
KEY_FIELDS = ("index", "planner")
REPORT_FIELDS = ("index", "planner", "fault", "outcome", "collision", "t_pga")


def row_error(row, required: tuple[str, ...] = KEY_FIELDS) -> str | None:
    """Why ``row`` (a parsed line of results.jsonl) is not a result row: not an object, or a
    row of this sampler version (:data:`cavplan.studies.campaign.SAMPLER`) with a field of
    ``required`` missing or a field of the wrong type (None if it is one). Rows of other
    sampler versions are never used: not checked."""
    if not isinstance(row, dict):
        return f"not a JSON object but {type(row).__name__}"
    from cavplan.studies.campaign import SAMPLER  # (here: the campaign imports this module)

    if row.get("sampler") != SAMPLER:
        return None
    missing = [k for k in required if k not in row]
    if missing:
        return f"no {', '.join(missing)}"
    index = row.get("index")
    if "index" in row and (type(index) is not int or index < 0):
        return f"index {index!r} is not an integer >= 0"
    for k in ROW_STRINGS:
        if k in row and not isinstance(row[k], str):
            return f"{k} {row[k]!r} is not a string"
    if "collision" in row and not isinstance(row["collision"], bool):
        return f"collision {row['collision']!r} is not true or false"
    for k in ROW_NUMBERS:
        v = row.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not math.isfinite(v)):  # fmt: skip
            return f"{k} {v!r} is not a finite number or null"
    return None


_LITERALS = ("true", "false", "null", "NaN", "Infinity")


def torn_row(line: str) -> bool:
    """``line`` is not JSON but the beginning of a JSON object cut off (what an interrupted
    writer leaves): some text appended to it makes it one. A line with an error before its
    end (``{"a": 1,, "b": 2}``, junk, a row with more after it) is not."""
    text, stack, in_string, escape = line.strip(), [], False, None
    if not text.startswith("{"):
        return False
    for c in text:  # the open brackets, and whether the cut fell inside a string or escape
        if escape is not None:
            escape += c
            if escape[1] != "u" or len(escape) == 6:  # \n, \", ... or \uXXXX complete
                escape = None
        elif in_string:
            in_string = c != '"'
            escape = "\\" if c == "\\" else None
        elif c == '"':
            in_string = True
        elif c in "{[":
            stack.append(c)
        elif c in "}]":
            if not stack or "{[".index(stack.pop()) != "}]".index(c):
                return False
    if in_string:  # finish the escape sequence cut off, then the string
        text += "" if escape is None else "n" if escape == "\\" else "0" * (6 - len(escape))
        text += '"'
    closers = "".join("}" if c == "{" else "]" for c in reversed(stack))
    fillers = ["", "0", "null", ":null", '"":null']
    if m := re.search(r"[A-Za-z]+$", text):  # a literal cut off: true, NaN, -Infinity, ...
        fillers += [lit[len(m[0]) :] for lit in _LITERALS if lit.startswith(m[0])]
    for filler in fillers:
        try:
            json.loads(text + filler + closers)
        except (ValueError, RecursionError):
            continue
        return True
    return False


def load_results(path: Path, required: tuple[str, ...] = KEY_FIELDS) -> list[dict]:
    """The rows of ``results.jsonl`` at ``path`` (none if there is no file). A torn row
    (:func:`torn_row`: the last line of an interrupted run) and blank lines are skipped; an
    unreadable file (no regular file, larger than MAX_BYTES, not UTF-8), any other line that
    is not JSON, and a malformed row (:func:`row_error`, with the fields ``required``) raise
    :class:`ResultsError` naming the file and the line."""
    if not path.exists():
        return []
    try:
        text = read_text(path, MAX_BYTES)
    except OSError as exc:
        raise ResultsError(f"cannot read {path} ({exc.strerror or exc})") from None
    rows = []
    for n, line in enumerate(text.split("\n"), 1):
        try:
            row = json.loads(line)
        except (ValueError, RecursionError) as exc:
            if not line.strip() or torn_row(line):
                continue
            why = ("nested too deep" if isinstance(exc, RecursionError) else
                   f"{exc.msg} at column {exc.colno}")  # fmt: skip
            raise ResultsError(f"{path} line {n} is not JSON ({why})") from None
        if (why := row_error(row, required)) is not None:
            raise ResultsError(f"{path} line {n} is not a result row: {why}")
        rows.append(row)
    return rows


def unique_rows(rows: Iterable[dict]) -> list[dict]:
    """One row per (index, planner): the last one of each (two processes that appended to
    the same file, or rows concatenated by hand, would otherwise count a job twice), in the
    order of the first."""
    last = {}
    for r in rows:
        last[job_key(r)] = r
    return list(last.values())


def lock_path(path: Path) -> Path:
    """The lock file of the results file ``path``: ``results.jsonl.lock`` beside it."""
    return path.with_name(path.name + ".lock")


def _try_lock(lock: FileLock) -> bool:
    """Take ``lock`` if it is free (never waits)."""
    try:
        lock.acquire(timeout=0)
    except Timeout:
        return False
    return True


def _open_append(path: Path) -> int:
    """A descriptor of ``path`` for appending (created if missing); never blocks (a FIFO
    without a reader is ENXIO) and refuses anything but a regular file."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NONBLOCK", 0),
                 0o666)  # fmt: skip
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(f"{path} is not a regular file")
    return fd


def _flocked(fd: int) -> bool:
    """Take ``flock`` on ``fd`` (the lock of code before the lock file) if it is free; True
    without ``fcntl``."""
    if fcntl is None:  # pragma: no cover - Windows
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


@contextlib.contextmanager
def appending(path: Path) -> Iterator[TextIO]:
    """``path`` opened for appending (created if missing), under an exclusive lock
    (:class:`CampaignBusy` if another process holds it; released when the file is closed,
    also if the process dies). A file whose last line was torn gets its newline first, so
    the next row starts a line of its own instead of being lost with the torn one."""
    lock = FileLock(lock_path(path), thread_local=False)
    if not _try_lock(lock):
        raise CampaignBusy(path)
    try:
        with os.fdopen(_open_append(path), "a", encoding="utf-8") as f:
            if not _flocked(f.fileno()):
                raise CampaignBusy(path)
            if _torn(path):
                f.write("\n")
                f.flush()
            yield f
    finally:
        lock.release()


def locked(path: Path) -> bool:
    """True if a writer (:func:`appending`) holds ``path`` now (False if there is no file;
    OSError if it cannot be opened for writing or locked). Creates no file."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        fd = None
    if fd is not None:
        try:
            if not _flocked(fd):
                return True
        finally:
            os.close(fd)  # (closing releases a lock taken here)
    if not lock_path(path).exists():  # (acquiring would create it)
        return False
    lock = FileLock(lock_path(path), thread_local=False)
    if not _try_lock(lock):
        return True
    lock.release()
    return False


def _torn(path: Path) -> bool:
    """The file does not end with a newline (and is not empty)."""
    with path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return False
        f.seek(-1, os.SEEK_END)
        return f.read(1) != b"\n"
