"""Reading the files a user names: only regular files, and only up to a size.

A FIFO, a device, a socket or a directory given where a file is read would block the read
forever (a FIFO without a writer), never end (``/dev/zero``) or fail with an unclear message.
:func:`read_bytes` and :func:`read_text` check the path with ``os.stat`` before they open it,
open it without blocking (``O_NONBLOCK``) and check the open file again (``os.fstat``: the path
may have been replaced in between), and read at most ``max_bytes``. :func:`check_regular` is
the first check alone, for a path handed to a library that opens it itself.

Every refusal is a :class:`FileReadError`: an :class:`OSError` (so code that reports OSError
reports it too) whose ``strerror`` says what is wrong ("not a regular file but a FIFO") and
whose ``str()`` is one line naming the path. A missing or unreadable path raises the usual
OSError (FileNotFoundError, PermissionError, ...).
"""

from __future__ import annotations

import errno
import os
import stat

KiB, MiB = 1 << 10, 1 << 20
_CHUNK = 1 << 20

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


class FileReadError(OSError):
    """A path that is no regular file, a file larger than the cap, or text that is not of its
    encoding; ``str()`` is ``PATH: what is wrong``."""

    def __init__(self, path: str | os.PathLike, why: str, code: int = errno.EINVAL):
        super().__init__(code, why, str(path))

    def __str__(self) -> str:
        return f"{self.filename}: {self.strerror}"


def _size(n: int) -> str:
    return f"{n / MiB:g} MiB" if n >= MiB else f"{n / KiB:g} KiB" if n >= KiB else f"{n} bytes"


def _check(path, st: os.stat_result, max_bytes: int | None) -> None:
    if not stat.S_ISREG(st.st_mode):
        kind = next((name for test, name in _KINDS if test(st.st_mode)), "of another kind")
        raise FileReadError(path, f"not a regular file but {kind}")
    if max_bytes is not None and st.st_size > max_bytes:
        raise FileReadError(path, f"larger than {_size(max_bytes)} ({st.st_size} bytes)",
                            errno.EFBIG)  # fmt: skip


def check_regular(path: str | os.PathLike, max_bytes: int | None = None) -> os.stat_result:
    """``os.stat(path)`` if ``path`` is a regular file (symbolic links followed) of at most
    ``max_bytes``; else :class:`FileReadError` (OSError of ``os.stat`` if it cannot be
    looked at, e.g. FileNotFoundError)."""
    st = os.stat(path)
    _check(path, st, max_bytes)
    return st


def read_bytes(path: str | os.PathLike, max_bytes: int) -> bytes:
    """The content of the regular file ``path``, of at most ``max_bytes`` (module docstring);
    never blocks on a FIFO or reads from a device."""
    check_regular(path, max_bytes)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    fd = os.open(path, flags | getattr(os, "O_BINARY", 0))
    try:
        _check(path, os.fstat(fd), max_bytes)  # the file opened is the one checked
        chunks, total = [], 0
        while chunk := os.read(fd, min(_CHUNK, max_bytes + 1 - total)):
            total += len(chunk)
            if total > max_bytes:  # it grew since the check
                raise FileReadError(path, f"larger than {_size(max_bytes)}", errno.EFBIG)
            chunks.append(chunk)
    finally:
        os.close(fd)
    return b"".join(chunks)


def read_text(path: str | os.PathLike, max_bytes: int, encoding: str = "utf-8") -> str:
    """:func:`read_bytes` decoded; :class:`FileReadError` naming the offset of the first
    byte that is not of ``encoding`` (binary junk)."""
    data = read_bytes(path, max_bytes)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise FileReadError(path, f"not {encoding.upper()} text (byte 0x{data[exc.start]:02x} "
                                  f"at offset {exc.start})") from None  # fmt: skip


def dtd_error(data: bytes) -> str | None:
    """Why the XML document ``data`` must not be parsed, or None: a DOCTYPE (its entity
    declarations are how XML bombs expand, external entities read other files). One expat
    pass without building a tree; a document that is not well-formed is the parser's matter
    (None)."""
    from xml.parsers import expat

    parser = expat.ParserCreate()

    class _Doctype(Exception):
        pass

    def refuse(name, *args) -> None:
        raise _Doctype(name)

    parser.StartDoctypeDeclHandler = refuse
    parser.EntityDeclHandler = refuse
    try:
        parser.Parse(data, True)
    except _Doctype as exc:
        return (f"a DOCTYPE or entity declaration ({exc}) at line {parser.CurrentLineNumber} "
                "is not allowed (XML bombs)")  # fmt: skip
    except expat.ExpatError:
        return None
    return None
