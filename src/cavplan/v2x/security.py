"""Signed envelopes for V2X messages: ECDSA P-256 authentication of L_ext (TS 103 097-like).

The MEC server wraps every encoded message (e.g. an L_ext from :mod:`.codec`) in an envelope;
the vehicle opens it and hands only authenticated, fresh, new payloads to the planner.

Envelope (one MessagePack array, :class:`Envelope`, version :data:`ENVELOPE_VERSION`)::

    [version, signer, t_gen, seq, digest, payload, signature, session]

    version    int    format tag, currently 2 (1: without session, no longer accepted)
    signer     str    signer id, 1-64 characters [A-Za-z0-9._-] (the key's file name stem)
    t_gen      float  generation time [s] on the sender's clock (the planner's clock in simulation)
    seq        int    sequence number, per signer and session, strictly increasing,
                      0 <= seq < 2**63
    digest     bytes  SHA-256 of payload (32 bytes)
    payload    bytes  the message itself
    signature  bytes  ECDSA P-256 / SHA-256 as r || s (2 x 32 bytes, big endian), or nil when
                      the envelope is unsigned (:func:`wrap_unsigned`, no-security mode)
    session    int    the sender's epoch, 0 <= session < 2**63: by default the time the
                      :class:`Signer` was made, in ns since 1970 (a restarted sender starts a
                      newer session, at sequence number 0 again)

The signature covers the canonical byte string (:func:`to_be_signed`) ::

    b"cavplan-v2x-sec\\0" | u8 version | u16 len(signer) | signer (UTF-8) | f64 t_gen | u64 seq
    | u64 session | digest                                (all integers and floats big endian)

so it binds the header and, through the digest, the payload; the MessagePack layout itself is not
signed (re-encoding the same values is harmless). Overhead: about 130 bytes per message.

:meth:`Verifier.open` rejects a message and counts it under the first check that fails, in order:

``malformed``       not an envelope: garbage, truncated, wrong types or version, trailing bytes,
                    non-finite t_gen (a plain payload without envelope is malformed too).
``unsigned``        an envelope without signature while ``require_signature`` is set.
``unknown_signer``  a signed envelope whose signer id is not in the trust store.
``bad_signature``   digest does not match the payload (tampered payload), or the signature does
                    not verify (tampered header, other key, wrong length).
``future``          t_gen > t_now + future_tolerance (sender clock ahead or forged time).
``stale``           t_now - t_gen > max_age (delayed or recorded message).
``replayed``        (session, seq) not above the last accepted (session, seq) of that signer:
                    duplicates, older numbers of the session, and any message of a session
                    older than the newest accepted one of that signer.

Freshness and sequence state change only for authenticated messages, so forged traffic cannot
block a genuine sender. With ``require_signature=False`` (no-security mode) unsigned envelopes
are accepted after the digest, freshness and sequence checks on their *unauthenticated* header;
signed envelopes are still verified in full. The sequence state then grows by one entry per
claimed signer id.

A restarted sender (a new :class:`Signer`, a newer session) is accepted with its first message;
replays of its old session stay refused. The session is signed: only a trusted signer can start
one, so a forged newer session fails its signature like any forgery. Sessions are ordered by
their number, i.e. by the sender's wall clock at start: a sender whose clock went back between
two starts is refused until the receiver restarts too (give :class:`Signer` the ``session``).

Limits: no certificates, no PKI chain, no revocation, no encryption — the trust store is a set of
public keys read from PEM files (:func:`cavplan.v2x.keys.load_trust_store`), the signer id is
the file name. The sequence state lives in memory. Freshness needs the sender's and receiver's
clocks within ``future_tolerance`` of each other. A trusted signer's number jump (within a
session, or to a far newer session) is accepted: only the key's holder can sign one.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from enum import Enum
from typing import Annotated

import msgspec
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import (
    decode_dss_signature,
    encode_dss_signature,
)
from pydantic import BaseModel, ConfigDict, Field

ENVELOPE_VERSION = 2
DOMAIN_TAG = b"cavplan-v2x-sec\x00"  # domain separation of the signed bytes
SIGNER_ID_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}"
SEQ_MAX = 2**63 - 1
SESSION_MAX = 2**63 - 1
_COORD = 32  # bytes of one P-256 signature coordinate (r or s)
_ECDSA = ec.ECDSA(hashes.SHA256())
_TIME_SEQ_SESSION = struct.Struct(">dQQ")
_SIGNER_RE = re.compile(SIGNER_ID_PATTERN)


class Envelope(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """The wire layout of a (signed or unsigned) message; see the module docstring."""

    version: int
    signer: Annotated[str, msgspec.Meta(max_length=64)]
    t_gen: float
    seq: Annotated[int, msgspec.Meta(ge=0, le=SEQ_MAX)]
    digest: Annotated[bytes, msgspec.Meta(min_length=32, max_length=32)]
    payload: bytes
    signature: bytes | None
    session: Annotated[int, msgspec.Meta(ge=0, le=SESSION_MAX)]


class Rejection(str, Enum):
    """Why :meth:`Verifier.check` rejected a message (the value is the counter's name)."""

    MALFORMED = "malformed"
    UNSIGNED = "unsigned"
    UNKNOWN_SIGNER = "unknown_signer"
    BAD_SIGNATURE = "bad_signature"
    FUTURE = "future"
    STALE = "stale"
    REPLAYED = "replayed"


@dataclass(frozen=True, slots=True)
class Verified:
    """An opened message: the payload and its header (t_gen [s] on the sender's clock)."""

    payload: bytes
    signer: str
    t_gen: float
    seq: int
    authenticated: bool  # False only for unsigned envelopes accepted in no-security mode


@dataclass(slots=True)
class VerifierCounts:
    """Messages accepted and rejected by kind since the verifier was created."""

    accepted: int = 0
    malformed: int = 0
    unsigned: int = 0
    unknown_signer: int = 0
    bad_signature: int = 0
    future: int = 0
    stale: int = 0
    replayed: int = 0

    @property
    def rejected(self) -> int:
        return sum(self.as_dict().values()) - self.accepted

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class VerifierParams(BaseModel):
    """Acceptance rules of :class:`Verifier` (times in s)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_age: float = Field(
        0.5, gt=0, allow_inf_nan=False, description="largest accepted t_now − t_gen [s]"
    )
    future_tolerance: float = Field(
        0.05,
        ge=0,
        allow_inf_nan=False,
        description="largest accepted t_gen − t_now, the sender/receiver clock offset [s]",
    )
    require_signature: bool = Field(
        True, description="reject unsigned envelopes (False: no-security mode)"
    )


# ---------------------------------------------------------------------------- envelope


def check_signer_id(signer_id: str) -> str:
    """Return ``signer_id`` if it matches :data:`SIGNER_ID_PATTERN`, else raise ValueError."""
    if not isinstance(signer_id, str):
        raise TypeError(f"signer id must be a str, not {type(signer_id).__name__}")
    if _SIGNER_RE.fullmatch(signer_id) is None:
        raise ValueError(
            f"bad signer id {signer_id!r}: use 1-64 characters A-Z a-z 0-9 . _ - "
            "(starting with a letter or digit)"
        )
    return signer_id


def to_be_signed(
    version: int, signer: str, t_gen: float, seq: int, digest: bytes, session: int = 0
) -> bytes:
    """The canonical bytes the signature covers (layout in the module docstring)."""
    sid = signer.encode()
    return b"".join(
        (
            DOMAIN_TAG,
            struct.pack(">BH", version, len(sid)),
            sid,
            _TIME_SEQ_SESSION.pack(t_gen, seq, session),
            digest,
        )
    )


def _check_args(payload: bytes, t_gen: float, seq: int) -> tuple[bytes, float]:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise TypeError(f"payload must be bytes, not {type(payload).__name__}")
    t_gen = float(t_gen)
    if not math.isfinite(t_gen):
        raise ValueError(f"t_gen must be finite, got {t_gen}")
    if not 0 <= seq <= SEQ_MAX:
        raise ValueError(f"sequence number {seq} is outside 0 … 2**63 − 1")
    return bytes(payload), t_gen


def wrap_unsigned(
    payload: bytes, t_gen: float, signer_id: str = "unsigned", seq: int = 0, session: int = 0
) -> bytes:
    """An unsigned envelope (signature nil) of ``payload`` generated at ``t_gen`` [s]."""
    payload, t_gen = _check_args(payload, t_gen, seq)
    _check_session(session)
    digest = hashlib.sha256(payload).digest()
    env = Envelope(ENVELOPE_VERSION, check_signer_id(signer_id), t_gen, seq, digest, payload, None,
                   session)  # fmt: skip
    return msgspec.msgpack.encode(env)


def _check_session(session: int) -> int:
    if not isinstance(session, int) or not 0 <= session <= SESSION_MAX:
        raise ValueError(f"session {session!r} is not an integer in 0 … 2**63 − 1")
    return session


class Signer:
    """Signs payloads as ``signer_id``, numbering them ``first_seq``, ``first_seq + 1``, … in
    the session ``session`` (default: the time of making it, in ns since 1970; see the module
    docstring).

    ``private_key`` is an ECDSA P-256 private key (:func:`cavplan.v2x.keys.load_private_key`);
    ``None`` makes unsigned, numbered envelopes (no-security mode). Thread-safe.
    """

    def __init__(
        self,
        signer_id: str,
        private_key: ec.EllipticCurvePrivateKey | None,
        first_seq: int = 0,
        session: int | None = None,
    ) -> None:
        if private_key is not None and not _is_p256(private_key, ec.EllipticCurvePrivateKey):
            raise TypeError("private_key must be an ECDSA P-256 (secp256r1) private key")
        if not 0 <= first_seq <= SEQ_MAX:
            raise ValueError(f"first_seq {first_seq} is outside 0 … 2**63 − 1")
        self.signer_id = check_signer_id(signer_id)
        self.session = _check_session(time.time_ns() if session is None else session)
        self._key = private_key
        self._next_seq = first_seq
        self._lock = threading.Lock()
        self._encoder = msgspec.msgpack.Encoder()

    @property
    def next_seq(self) -> int:
        """The sequence number the next message will carry."""
        return self._next_seq

    def sign(self, payload: bytes, t_gen: float) -> bytes:
        """The encoded envelope of ``payload``, generated at ``t_gen`` [s, sender's clock]."""
        payload, t_gen = _check_args(payload, t_gen, 0)
        digest = hashlib.sha256(payload).digest()
        with self._lock:
            seq = self._next_seq
            if seq > SEQ_MAX:
                raise OverflowError("sequence numbers exhausted")
            self._next_seq = seq + 1
        signature = None
        if self._key is not None:
            tbs = to_be_signed(ENVELOPE_VERSION, self.signer_id, t_gen, seq, digest, self.session)
            r, s = decode_dss_signature(self._key.sign(tbs, _ECDSA))
            signature = r.to_bytes(_COORD, "big") + s.to_bytes(_COORD, "big")
        env = Envelope(ENVELOPE_VERSION, self.signer_id, t_gen, seq, digest, payload, signature,
                       self.session)  # fmt: skip
        return self._encoder.encode(env)


class Verifier:
    """Opens envelopes against a trust store ``{signer id: P-256 public key}``; thread-safe.

    Keeps the last accepted (session, sequence number) per signer and :attr:`counts` by
    outcome.
    """

    def __init__(
        self,
        trust: Mapping[str, ec.EllipticCurvePublicKey],
        params: VerifierParams | None = None,
    ) -> None:
        for signer_id, key in trust.items():
            check_signer_id(signer_id)
            if not _is_p256(key, ec.EllipticCurvePublicKey):
                raise TypeError(f"trust[{signer_id!r}] is not an ECDSA P-256 public key")
        self.trust = dict(trust)
        self.params = params if params is not None else VerifierParams()
        self._decoder = msgspec.msgpack.Decoder(Envelope)
        self._last: dict[str, tuple[int, int]] = {}
        self._counts = VerifierCounts()
        self._lock = threading.Lock()

    @property
    def counts(self) -> VerifierCounts:
        """A snapshot of the counters."""
        with self._lock:
            return replace(self._counts)

    def open(self, data: bytes, t_now: float) -> Verified | None:
        """The verified message, or None if rejected (see :meth:`check`). Never raises for bad
        ``data``."""
        result = self.check(data, t_now)
        return result if isinstance(result, Verified) else None

    def check(self, data: bytes, t_now: float) -> Verified | Rejection:
        """Like :meth:`open`, but returns the :class:`Rejection` instead of None.

        ``t_now`` [s] is the receiver's clock. Raises only for a non-bytes ``data`` or a
        non-finite ``t_now`` (errors of the calling program).
        """
        if not isinstance(data, bytes | bytearray | memoryview):
            raise TypeError(f"data must be bytes, not {type(data).__name__}")
        t_now = float(t_now)
        if not math.isfinite(t_now):
            raise ValueError(f"t_now must be finite, got {t_now}")
        env = self._decode(data)
        if isinstance(env, Rejection):
            return self._count(env)
        rejection = self._authenticate(env)
        if rejection is not None:
            return self._count(rejection)
        p = self.params
        if env.t_gen > t_now + p.future_tolerance:
            return self._count(Rejection.FUTURE)
        if t_now - env.t_gen > p.max_age:
            return self._count(Rejection.STALE)
        with self._lock:
            last = self._last.get(env.signer)
            if last is not None and (env.session, env.seq) <= last:
                self._counts.replayed += 1
                return Rejection.REPLAYED
            self._last[env.signer] = (env.session, env.seq)
            self._counts.accepted += 1
        return Verified(env.payload, env.signer, env.t_gen, env.seq, env.signature is not None)

    def _decode(self, data: bytes) -> Envelope | Rejection:
        try:
            env = self._decoder.decode(data)
        except (msgspec.DecodeError, ValueError):  # ValidationError is a DecodeError
            return Rejection.MALFORMED
        if env.version != ENVELOPE_VERSION or not math.isfinite(env.t_gen):
            return Rejection.MALFORMED
        return env

    def _authenticate(self, env: Envelope) -> Rejection | None:
        if env.signature is None:
            if self.params.require_signature:
                return Rejection.UNSIGNED
        elif env.signer not in self.trust:
            return Rejection.UNKNOWN_SIGNER
        if hashlib.sha256(env.payload).digest() != env.digest:
            return Rejection.BAD_SIGNATURE
        if env.signature is None:
            return None
        if len(env.signature) != 2 * _COORD:
            return Rejection.BAD_SIGNATURE
        r = int.from_bytes(env.signature[:_COORD], "big")
        s = int.from_bytes(env.signature[_COORD:], "big")
        tbs = to_be_signed(env.version, env.signer, env.t_gen, env.seq, env.digest, env.session)
        try:
            self.trust[env.signer].verify(encode_dss_signature(r, s), tbs, _ECDSA)
        except (InvalidSignature, ValueError):
            return Rejection.BAD_SIGNATURE
        return None

    def _count(self, rejection: Rejection) -> Rejection:
        with self._lock:
            setattr(self._counts, rejection.value, getattr(self._counts, rejection.value) + 1)
        return rejection


def _is_p256(key: object, kind: type) -> bool:
    return isinstance(key, kind) and isinstance(key.curve, ec.SECP256R1)
