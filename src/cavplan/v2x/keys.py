"""Key files of the V2X message authentication (:mod:`cavplan.v2x.security`).

A key pair is two PEM files named after the signer id: ``<id>.key.pem`` (PKCS#8, unencrypted,
mode 0600; the sender's) and ``<id>.pub.pem`` (SubjectPublicKeyInfo; the receivers' trust
store). ``cavplan keys generate`` writes them. Errors are :class:`KeyFileError` with a one-line
message.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from cryptography.exceptions import UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec

from cavplan.v2x.security import _is_p256, check_signer_id

PRIVATE_KEY_SUFFIX = ".key.pem"
PUBLIC_KEY_SUFFIX = ".pub.pem"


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
    try:
        return Path(path).read_bytes()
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
