"""The results file of a campaign, ``results.jsonl``: one JSON object per line and job
(episode index, planner), appended as jobs finish (:func:`cavplan.campaign.run_campaign`).

Reading is strict about rows and lenient about lines: a line that is not JSON (the torn last
line of an interrupted run) is skipped, a row of the current sampler version with a missing
or mistyped field is a :class:`ResultsError` naming the file and the line. A job appended
twice counts once (:func:`unique_rows`). A writer holds an exclusive lock on the file
(:func:`appending`), so two campaigns never append to one file. Nothing here drives an
episode: the module is left out of :func:`cavplan.campaign.code_fingerprint`.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TextIO


def job_key(row: dict) -> tuple[int, str]:
    """(index, planner) of a row: the job it is the result of."""
    return int(row["index"]), str(row["planner"])


class ResultsError(ValueError):
    """A results.jsonl that cannot be read, or a line of it that is not a result row."""


class CampaignBusy(RuntimeError):
    """Another campaign process is appending to the same results.jsonl."""

    def __init__(self, path: Path):
        super().__init__(f"another campaign is writing to {path}; wait for it or stop it")


# fields of a result row (cavplan.campaign.run_job) and their types, checked before a row is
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
    row of this sampler version (:data:`cavplan.campaign.SAMPLER`) with a field of
    ``required`` missing or a field of the wrong type (None if it is one). Rows of other
    sampler versions are never used: not checked."""
    if not isinstance(row, dict):
        return f"not a JSON object but {type(row).__name__}"
    from cavplan.campaign import SAMPLER  # (here: the campaign imports this module)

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


def load_results(path: Path, required: tuple[str, ...] = KEY_FIELDS) -> list[dict]:
    """The rows of ``results.jsonl`` at ``path`` (none if there is no file). A line that is
    not JSON, such as the torn last line of an interrupted run, is skipped; an unreadable file
    or a malformed row (:func:`row_error`, with the fields ``required``) raise
    :class:`ResultsError` naming the file and the line."""
    if not path.exists():
        return []
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultsError(f"cannot read {path} ({getattr(exc, 'strerror', None) or exc})"
                           ) from None  # fmt: skip
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        try:
            row = json.loads(line)
        except (ValueError, RecursionError):
            continue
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


@contextlib.contextmanager
def appending(path: Path) -> Iterator[TextIO]:
    """``path`` opened for appending (created if missing), under an exclusive lock
    (:class:`CampaignBusy` if another process holds it; released when the file is closed,
    also if the process dies). A file whose last line was torn gets its newline first, so
    the next row starts a line of its own instead of being lost with the torn one."""
    with path.open("a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CampaignBusy(path) from None
        if _torn(path):
            f.write("\n")
            f.flush()
        yield f


def locked(path: Path) -> bool:
    """True if a writer (:func:`appending`) holds ``path`` now (False if there is no file;
    OSError if it cannot be opened for writing or locked)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # (closing releases a lock taken here)
    return False


def _torn(path: Path) -> bool:
    """The file does not end with a newline (and is not empty)."""
    with path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return False
        f.seek(-1, os.SEEK_END)
        return f.read(1) != b"\n"
