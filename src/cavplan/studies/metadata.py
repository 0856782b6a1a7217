"""What every output of a run says about the run (:func:`run_metadata`): the cavplan version,
the command line, the code fingerprint of the sources that drive an episode, the seeds, the
date (UTC) and the machine — so that a figure found later can be traced to what made it."""

from __future__ import annotations

import datetime as dt
import os
import platform
import shlex
import sys

from cavplan import __version__


def machine() -> dict:
    """The machine a run or a benchmark ran on: Python, architecture, CPUs, processor, memory."""
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):  # (not on every platform)
        mem = None
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "memory_gib": None if mem is None else round(mem, 1),
    }


_COMMAND: list[str] | None = None  # the command line of the running command (set_command)


def set_command(argv: list[str] | None) -> None:
    """The command line the running command was given (``cavplan.cli.main`` sets it; None:
    ``sys.argv``)."""
    global _COMMAND
    _COMMAND = None if argv is None else list(argv)


def run_metadata(seeds=None, argv: list[str] | None = None) -> dict:
    """The run's metadata (module docstring); ``seeds`` as the run names them (a list, a
    range's bounds, a campaign seed), ``argv`` the command line (default: the running
    command's, :func:`set_command`, else ``sys.argv``)."""
    from cavplan.studies.campaign import code_fingerprint

    args = list(argv if argv is not None else _COMMAND if _COMMAND is not None else sys.argv)
    if args:  # (python -m cavplan: __main__.py)
        name = os.path.basename(args[0])
        args[0] = "cavplan" if name in ("__main__.py", "cavplan") else name
    return {
        "cavplan": __version__,
        "command": shlex.join(args),
        "code": code_fingerprint(),
        "seeds": seeds,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
    }


def as_strings(meta: dict) -> dict[str, str]:
    """The metadata as a flat {key: text} (an MCAP metadata record holds strings only)."""
    out = {}
    for k, v in meta.items():
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": str(vv) for kk, vv in v.items()})
        else:
            out[k] = "" if v is None else str(v)
    return out
