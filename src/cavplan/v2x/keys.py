"""Key files of the V2X message authentication (:mod:`cavplan.v2x.security`).

A key pair is two PEM files named after the signer id: ``<id>.key.pem`` (PKCS#8, unencrypted,
mode 0600; the sender's) and ``<id>.pub.pem`` (SubjectPublicKeyInfo; the receivers' trust
store). ``cavplan keys generate`` writes them. Errors are :class:`KeyFileError` with a one-line
message.
"""

from __future__ import annotations

import os
import re
import stat
from collections.abc import Iterable
from pathlib import Path

from cryptography.exceptions import UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec

from cavplan.v2x.security import _is_p256, check_signer_id

PRIVATE_KEY_SUFFIX = ".key.pem"
PUBLIC_KEY_SUFFIX = ".pub.pem"
MEC_SIGNER_ID = "mec"  # the MEC's signer id in `simulate --link zenoh` (services.remote.SIGNER_ID)


class KeyFileError(ValueError):
    """A key file or trust store that is missing, unreadable or not an ECDSA P-256 PEM key."""


class KeyFileExistsError(KeyFileError):
    """:func:`generate_keys` would overwrite an existing key file."""


def key_paths(out_dir: Path, signer_id: str) -> tuple[Path, Path]:
    """The (private, public) key file paths of ``signer_id`` in ``out_dir``."""
    check_signer_id(signer_id)
    out_dir = Path(out_dir)
    return out_dir / f"{signer_id}{PRIVATE_KEY_SUFFIX}", out_dir / f"{signer_id}{PUBLIC_KEY_SUFFIX}"


def _write_file(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to a temporary file with ``mode`` and rename it onto ``path``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)  # the umask may have cleared bits of ``mode``
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def generate_keys(out_dir: Path, signer_id: str, *, overwrite: bool = False) -> tuple[Path, Path]:
    """Create an ECDSA P-256 key pair for ``signer_id`` in ``out_dir`` (made if missing).

    Writes ``<id>.key.pem`` (PKCS#8, unencrypted, mode 0o600) and ``<id>.pub.pem``
    (SubjectPublicKeyInfo, mode 0o644) and returns their paths. Raises
    :class:`KeyFileExistsError` if either exists and not ``overwrite``, :class:`KeyFileError` if
    they cannot be written, ValueError for a bad signer id.
    """
    private_path, public_path = key_paths(out_dir, signer_id)
    if not overwrite:
        existing = [str(p) for p in (private_path, public_path) if p.exists()]
        if existing:
            files = "key file " if len(existing) == 1 else "key files "
            verb = " already exists" if len(existing) == 1 else " already exist"
            raise KeyFileExistsError(files + " and ".join(existing) + verb)
    key = ec.generate_private_key(ec.SECP256R1())
    private_pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    public_pem = key.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        _write_file(private_path, private_pem, 0o600)
        _write_file(public_path, public_pem, 0o644)
    except OSError as exc:
        raise KeyFileError(f"cannot write keys to {out_dir}: {exc.strerror or exc}") from None
    return private_path, public_path


def _read(path: Path, what: str) -> bytes:
    from cavplan.io.safe_open import read_bytes  # a regular file only (a FIFO would block)

    try:
        return read_bytes(path, 1 << 16)  # (a PEM key has < 1 KiB)
    except OSError as exc:
        raise KeyFileError(f"cannot read {what} {path}: {exc.strerror or exc}") from None


def load_private_key(path: Path) -> ec.EllipticCurvePrivateKey:
    """The ECDSA P-256 private key in the unencrypted PEM file ``path``."""
    data = _read(path, "private key")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
        reason = " ".join(str(exc).split()[:12]) or type(exc).__name__
        raise KeyFileError(f"{path}: not an unencrypted PEM private key ({reason})") from None
    if not _is_p256(key, ec.EllipticCurvePrivateKey):
        raise KeyFileError(f"{path}: not an ECDSA P-256 (secp256r1) private key")
    return key


def load_public_key(path: Path) -> ec.EllipticCurvePublicKey:
    """The ECDSA P-256 public key in the PEM (SubjectPublicKeyInfo) file ``path``."""
    data = _read(path, "public key")
    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
        reason = " ".join(str(exc).split()[:12]) or type(exc).__name__
        raise KeyFileError(f"{path}: not a PEM public key ({reason})") from None
    if not _is_p256(key, ec.EllipticCurvePublicKey):
        raise KeyFileError(f"{path}: not an ECDSA P-256 (secp256r1) public key")
    return key


def load_trust_store(source: Path | Iterable[Path]) -> dict[str, ec.EllipticCurvePublicKey]:
    """``{signer id: public key}`` from a directory (every ``*.pub.pem`` in it), one file, or
    several files/directories; the signer id is the file name without ``.pub.pem``."""
    sources = [Path(source)] if isinstance(source, str | os.PathLike) else list(source)
    files: list[Path] = []
    for src in map(Path, sources):
        if src.is_dir():
            found = sorted(src.glob(f"*{PUBLIC_KEY_SUFFIX}"))
            if not found:
                raise KeyFileError(f"no *{PUBLIC_KEY_SUFFIX} files in {src}")
            files.extend(found)
        elif not src.exists():
            raise KeyFileError(f"trust store {src} does not exist")
        else:
            files.append(src)
    trust: dict[str, ec.EllipticCurvePublicKey] = {}
    for path in files:
        if not path.name.endswith(PUBLIC_KEY_SUFFIX):
            raise KeyFileError(f"{path}: a trusted key's file name must end in {PUBLIC_KEY_SUFFIX}")
        signer_id = path.name.removesuffix(PUBLIC_KEY_SUFFIX)
        try:
            check_signer_id(signer_id)
        except ValueError as exc:
            raise KeyFileError(f"{path}: {exc}") from None
        if signer_id in trust:
            raise KeyFileError(f"{path}: signer id {signer_id!r} appears twice in the trust store")
        trust[signer_id] = load_public_key(path)
    return trust


# ---------------------------------------------------------------------------- checks before a run
# `cavplan simulate --link zenoh --keys DIR` and `cavplan mec --key-file F` check their keys
# with these before any process starts, each bad key one KeyFileError with a one-line message.

PRIVATE_KEY_MODE_MASK = 0o077  # like ssh: a private key that group or others may access is refused
MAX_KEY_FILE_BYTES = 64 * 1024  # a PEM key has < 1 KiB: a file far larger is not one
_PEM_LABEL = re.compile(rb"-----BEGIN ([A-Z0-9 ]+)-----")


def _read_private_key_file(path: Path) -> bytes:
    """The bytes of the private key file ``path``: a regular file (a FIFO is not waited on)
    that only its owner may access, checked on the opened file."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise KeyFileError(f"private key {path} does not exist") from None
    except OSError as exc:
        raise KeyFileError(f"cannot read private key {path}: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise KeyFileError(f"private key {path} is a directory, not a key file")
        if not stat.S_ISREG(mode):
            raise KeyFileError(f"private key {path} is not a regular file")
        if mode & PRIVATE_KEY_MODE_MASK:
            raise KeyFileError(
                f"private key {path} is accessible by group or others (mode "
                f"{stat.S_IMODE(mode):04o}): run chmod 600 {path}"
            )
        chunks: list[bytes] = []
        size = 0
        while size <= MAX_KEY_FILE_BYTES and (chunk := os.read(fd, 16384)):
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise KeyFileError(f"cannot read private key {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if size > MAX_KEY_FILE_BYTES:
        raise KeyFileError(f"private key {path} is larger than {MAX_KEY_FILE_BYTES} bytes: not a "
                           "PEM key")  # fmt: skip
    return b"".join(chunks)


def check_private_key_file(path: Path) -> ec.EllipticCurvePrivateKey:
    """The ECDSA P-256 private key in ``path``, refused with a :class:`KeyFileError` if the file
    is missing or unreadable, not a regular file, accessible by group or others (mode & 0o077,
    as ssh refuses it), a public key or certificate, not PEM or garbled, or encrypted."""
    path = Path(path)
    data = _read_private_key_file(path)
    found = _PEM_LABEL.search(data)
    if found is None:
        raise KeyFileError(f"{path}: not a PEM key file (no '-----BEGIN ...-----' line)")
    label = found.group(1).decode()
    if "PUBLIC KEY" in label or "CERTIFICATE" in label:
        what = "a certificate" if "CERTIFICATE" in label else "a public key"
        raise KeyFileError(f"{path} is {what} ({label}), not a private key: give the pair's "
                           f"{PRIVATE_KEY_SUFFIX} file")  # fmt: skip
    encrypted = f"{path}: the private key is encrypted; cavplan needs it unencrypted (openssl "
    encrypted += f"pkey -in {path} -out NEW{PRIVATE_KEY_SUFFIX}, then chmod 600 it)"
    if "ENCRYPTED" in label or b"Proc-Type: 4,ENCRYPTED" in data:
        raise KeyFileError(encrypted)
    if "PRIVATE KEY" not in label:
        raise KeyFileError(f"{path}: a PEM {label} block, not a private key")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except TypeError:  # encrypted after all
        raise KeyFileError(encrypted) from None
    except (ValueError, UnsupportedAlgorithm):
        raise KeyFileError(f"{path}: the PEM {label} block is garbled (it does not decode to a "
                           "private key)") from None  # fmt: skip
    if not _is_p256(key, ec.EllipticCurvePrivateKey):
        raise KeyFileError(f"{path}: not an ECDSA P-256 (secp256r1) private key")
    return key


def check_key_dir(
    keys_dir: Path, signer_id: str
) -> tuple[ec.EllipticCurvePrivateKey, dict[str, ec.EllipticCurvePublicKey]]:
    """The private key ``<signer_id>.key.pem`` (:func:`check_private_key_file`) and the trust
    store (every ``*.pub.pem``) of the key directory ``keys_dir``, refused with a
    :class:`KeyFileError` also if the trust store does not hold the key's public half under
    ``signer_id`` (the receivers would reject every message)."""
    keys_dir = Path(keys_dir)
    if not keys_dir.exists():
        raise KeyFileError(f"key directory {keys_dir} does not exist")
    if not keys_dir.is_dir():
        raise KeyFileError(f"{keys_dir} is not a directory (give the directory with "
                           f"{signer_id}{PRIVATE_KEY_SUFFIX} and the *.pub.pem)")  # fmt: skip
    private_path, public_path = key_paths(keys_dir, signer_id)
    if not os.path.lexists(private_path):
        raise KeyFileError(f"{private_path} not found (make it with `cavplan keys generate --id "
                           f"{signer_id} --out {keys_dir}`)")  # fmt: skip
    key = check_private_key_file(private_path)
    for path in sorted(keys_dir.glob(f"*{PUBLIC_KEY_SUFFIX}")):
        if not path.is_file():  # a FIFO would block the trust store's read
            raise KeyFileError(f"trusted key {path} is not a regular file")
    mine = key.public_key().public_numbers()
    trusted = any(keys_dir.glob(f"*{PUBLIC_KEY_SUFFIX}"))
    trust = load_trust_store(keys_dir) if trusted else {}
    if signer_id not in trust or trust[signer_id].public_numbers() != mine:
        holders = sorted(f"{s}{PUBLIC_KEY_SUFFIX}" for s, k in trust.items()
                         if k.public_numbers() == mine)  # fmt: skip
        if signer_id not in trust:
            why = f"{public_path} is missing: every L_ext would be rejected (unknown_signer)"
        else:
            why = (f"{public_path} belongs to another key pair: every L_ext would be rejected "
                   "(bad_signature)")  # fmt: skip
        if holders:
            why += f"; the store has it as {', '.join(holders)}, but the signer is {signer_id!r}"
        raise KeyFileError(f"the trust store lacks the public half of {private_path}: {why}")
    return key, trust


# ---------------------------------------------------------------------------- the link key
# The run's shared secret of the link MAC (cavplan.services.zenoh_link.LinkSealer): a file of 64 hex
# digits (32 bytes; `openssl rand -hex 32`), mode 0600, that `cavplan simulate --link zenoh`
# writes into its run directory and hands to `cavplan mec` / `cavplan vehicle --link-key FILE`.

LINK_KEY_BYTES = 32  # = cavplan.services.zenoh_link.LINK_KEY_BYTES
MAX_LINK_KEY_FILE_BYTES = 4096


def write_link_key(path: Path, key: bytes) -> Path:
    """Write ``key`` as hex digits to ``path`` (mode 0600)."""
    try:
        _write_file(Path(path), key.hex().encode() + b"\n", 0o600)
    except OSError as exc:
        raise KeyFileError(f"cannot write link key {path}: {exc.strerror or exc}") from None
    return Path(path)


def check_link_key_file(path: Path) -> bytes:
    """The secret in the link key file ``path``, refused with a :class:`KeyFileError` if the
    file is missing or unreadable, not a regular file, accessible by group or others (mode &
    0o077), or not at least 64 hex digits."""
    from cavplan.io.safe_open import check_regular, read_bytes

    path = Path(path)
    try:
        st = check_regular(path, MAX_LINK_KEY_FILE_BYTES)
        if st.st_mode & PRIVATE_KEY_MODE_MASK:
            raise KeyFileError(
                f"link key {path} is accessible by group or others (mode "
                f"{stat.S_IMODE(st.st_mode):04o}): run chmod 600 {path}"
            )
        data = read_bytes(path, MAX_LINK_KEY_FILE_BYTES)
        if os.stat(path).st_mode & PRIVATE_KEY_MODE_MASK:  # changed while it was read
            raise KeyFileError(f"link key {path} is accessible by group or others: run chmod "
                               f"600 {path}")  # fmt: skip
    except FileNotFoundError:
        raise KeyFileError(f"link key {path} does not exist") from None
    except OSError as exc:  # unreadable; FileReadError: not a regular file, too large
        raise KeyFileError(f"cannot read link key {path}: {exc.strerror or exc}") from None
    try:
        key = bytes.fromhex(data.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) < LINK_KEY_BYTES:
        raise KeyFileError(
            f"link key {path}: not a secret of at least {2 * LINK_KEY_BYTES} hex digits (make "
            "one with `openssl rand -hex 32`, then chmod 600 it)"
        )
    return key
