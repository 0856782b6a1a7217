"""Checks of command-line arguments shared by the commands (:mod:`cavplan.cli` and the
``cli_*`` modules): each returns the reason an argument is bad (None if it is fine), and the
command raises its own one-line error with it, before it starts any work."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")  # Zenoh locators of the form HOST:PORT


def endpoint_error(endpoint: str, parse: bool = True) -> str | None:
    """Why ``endpoint`` is not a Zenoh endpoint PROTOCOL/ADDRESS (a port 1-65535 for the
    HOST:PORT protocols, and with ``parse`` what zenoh itself accepts), None if it is one."""
    locator = endpoint.split("#", 1)[0].split("?", 1)[0]
    proto, slash, address = locator.partition("/")
    if not slash or not proto or not address:
        return f"{endpoint!r} is not of the form PROTOCOL/ADDRESS (e.g. tcp/127.0.0.1:7447)"
    if proto in PORT_PROTOCOLS:
        host, colon, port = address.rpartition(":")
        if not colon or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            return f"{endpoint!r}: expected {proto}/HOST:PORT with a port between 1 and 65535"
    if not parse:
        return None
    try:
        import zenoh
    except ImportError:  # pragma: no cover - zenoh is a dependency
        return None
    try:
        zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))
    except Exception:  # zenoh raises its own error type (with a Rust source location)
        return f"{endpoint!r} is not a Zenoh endpoint (PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447)"
    return None


def prefix_error(prefix: str) -> str | None:
    """Why ``prefix`` cannot start the Zenoh key expressions of the services (non-empty
    chunks separated by '/', no wildcards, no '#' or '?'), None if it can."""
    if not prefix:
        return "the key-expression prefix must not be empty"
    if any(not chunk for chunk in prefix.split("/")):
        return f"{prefix!r}: empty chunks and leading or trailing '/' are not allowed"
    bad = sorted(set(prefix) & set("*$#?"))
    if bad or any(c.isspace() for c in prefix):
        return f"{prefix!r}: wildcards, '$', '#', '?' and white space are not allowed"
    return None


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
