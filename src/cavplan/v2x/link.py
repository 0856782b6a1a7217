"""The infrastructure side as the simulator sees it: detections go in, L_ext messages come out.

One interface (:class:`MecLink`), two implementations:

- :class:`InProcessLink` (fast simulation): the MEC server runs in the simulator's process; its
  messages go through the simulated radio link (:class:`cavplan.v2x.radio.SimulatedLink`:
  latency, jitter, loss on the simulation clock) as Python objects — or, with a
  :class:`SecureChannel` (scenario ``link_security``), encoded (native codec) and sealed in
  signed envelopes that the vehicle's verifier opens, as over Zenoh. An :class:`Attacker` in
  radio range replays or forges messages (link faults ``replayed``, ``forged``).
- :class:`cavplan.services.zenoh_link.ZenohLink`: the MEC is its own process (``cavplan mec``);
  detections and the signed, encoded L_ext cross a real Eclipse Zenoh session; the simulated
  radio link still adds its latency and loss on the simulation clock, and the vehicle checks
  each message's envelope (:mod:`cavplan.v2x.security`) when it is delivered.

Both are lock-stepped with the simulation clock (the simulator waits for the MEC's answer to
each batch of detections), so for the same seed both give the same messages at the same
simulated times, and the same decisions. A MEC fault (:mod:`cavplan.v2x.faults`) is applied
where the MEC runs.

The detections message (world → MEC, not signed: the infrastructure's own wired network) is
:class:`InfraDetections`, MessagePack with a format tag.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import msgspec
import numpy as np

from cavplan.environment.external import ExternalMessage
from cavplan.road.junction import Junction
from cavplan.v2x.codec import Codec, CodecError, NativeCodec
from cavplan.v2x.faults import FORGE_AHEAD, REPLAY_DELAY, MecFault, apply_fault
from cavplan.v2x.mec import MecServer
from cavplan.v2x.radio import SimulatedLink
from cavplan.v2x.security import Signer, Verifier

DETECTIONS_FORMAT = "cavplan-detections/1"


class LinkError(RuntimeError):
    """The transport cannot go on (e.g. no MEC answers at the configured endpoint)."""


@dataclass(frozen=True)
class InfraDetections:
    """The infrastructure sensors' detections at time t [s]: per detection the sensor index,
    lane name, lane arc length s [m], speed v [m/s] and position σ [m]."""

    t: float
    sensor: np.ndarray
    lane: np.ndarray
    s: np.ndarray
    v: np.ndarray
    sigma: np.ndarray


class _Wire(msgspec.Struct, array_like=True):
    fmt: str
    t: float
    sensor: list[int]
    lane: list[str]
    s: list[float]
    v: list[float]
    sigma: list[float]


def encode_detections(d: InfraDetections) -> bytes:
    """MessagePack of ``d`` (float64 exact)."""
    wire = _Wire(DETECTIONS_FORMAT, float(d.t), [int(x) for x in d.sensor],
                 [str(x) for x in d.lane], d.s.astype(float).tolist(),
                 d.v.astype(float).tolist(), d.sigma.astype(float).tolist())  # fmt: skip
    return msgspec.msgpack.encode(wire)


def decode_detections(data: bytes) -> InfraDetections:
    """Inverse of :func:`encode_detections`; ValueError for anything else."""
    try:
        w = msgspec.msgpack.decode(data, type=_Wire)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise ValueError(f"malformed detections message: {exc}") from None
    n = len(w.sensor)
    if w.fmt != DETECTIONS_FORMAT or not all(len(x) == n for x in (w.lane, w.s, w.v, w.sigma)):
        raise ValueError("malformed detections message: format tag or lengths")
    arrays = np.array(w.s, float), np.array(w.v, float), np.array(w.sigma, float)
    if not (np.isfinite(w.t) and all(np.all(np.isfinite(a)) for a in arrays)):
        raise ValueError("malformed detections message: non-finite numbers")
    return InfraDetections(w.t, np.array(w.sensor, int), np.array(w.lane, dtype=str), *arrays)


class MecLink(Protocol):
    """The MEC and the radio link, from the simulator's side."""

    def publish(self, detections: InfraDetections) -> None:
        """Hand the infrastructure detections of one time step to the MEC."""

    def deliver(self, t_now: float) -> list[ExternalMessage]:
        """The L_ext messages that have reached the vehicle by t_now [s], in arrival order."""

    def stats(self) -> dict:
        """Counters of the transport (sent, lost, rejected by kind, …)."""

    def close(self) -> None:
        """Release the transport's resources."""


@dataclass
class MecFaultSpec:
    """A fault of the MEC from ``start`` [s] on (see :func:`cavplan.v2x.faults.apply_fault`)."""

    kind: MecFault = "none"
    start: float = 0.0
    offset: float = 4.0


def run_mec(mec: MecServer, d: InfraDetections, j: Junction, fault: MecFaultSpec):
    """One MEC step: the (possibly faulty) L_ext message of the detections ``d``, or None."""
    msg = mec.process(d.t, d.sensor, d.lane, d.s, d.v, d.sigma)
    return apply_fault(msg, fault.kind, d.t, fault.start, j, fault.offset)


@dataclass(frozen=True)
class Sealed:
    """An encoded envelope in flight on the simulated radio link (``seq`` orders ties)."""

    seq: int
    data: bytes


_KEYS: dict[str, object] = {}


def process_key(name: str):
    """An ECDSA P-256 key made once per process and name (simulation only: never stored)."""
    if name not in _KEYS:
        from cryptography.hazmat.primitives.asymmetric import ec

        _KEYS[name] = ec.generate_private_key(ec.SECP256R1())
    return _KEYS[name]


@dataclass
class SecureChannel:
    """Encoding and envelopes of the in-process link: the MEC seals, the vehicle opens.

    A message the codec cannot encode (e.g. non-finite numbers) is not sent
    (``encode_errors``); one that does not decode after verification is dropped
    (``decode_errors``); the verifier counts every rejection by kind."""

    signer: Signer
    verifier: Verifier
    codec: Codec
    encode_errors: int = 0
    decode_errors: int = 0

    @classmethod
    def ephemeral(cls, signer_id: str = "mec") -> SecureChannel:
        """A fresh channel (sequence numbers and verifier state) with this process's key."""
        key = process_key(signer_id)
        return cls(Signer(signer_id, key), Verifier({signer_id: key.public_key()}), NativeCodec())

    def seal(self, msg: ExternalMessage) -> Sealed | None:
        try:
            payload = self.codec.encode(msg)
        except CodecError:
            self.encode_errors += 1
            return None
        seq = self.signer.next_seq
        return Sealed(seq, self.signer.sign(payload, msg.stamp))

    def open(self, data: bytes, t_now: float) -> ExternalMessage | None:
        ok = self.verifier.open(data, t_now)
        if ok is None:
            return None
        try:
            return self.codec.decode(ok.payload)
        except CodecError:
            self.decode_errors += 1
            return None


@dataclass
class Attacker:
    """Someone in radio range of the link who overhears every message and, from ``start`` [s]
    on, replays it ``REPLAY_DELAY`` later (``kind="replayed"``) or follows it with a forged
    "all clear" (no objects) stamped ``FORGE_AHEAD`` later, signed with the attacker's own key
    under the genuine signer's name (``kind="forged"``); see :mod:`cavplan.v2x.faults`."""

    kind: str
    start: float
    sent: int = 0

    def overhear(
        self, link: SimulatedLink, item, msg: ExternalMessage, t: float,
        secure: SecureChannel | None,
    ) -> None:  # fmt: skip
        if t < self.start or self.kind not in ("replayed", "forged"):
            return
        lat = link.params.latency_min
        if self.kind == "replayed":
            link.inject(item, t + REPLAY_DELAY + lat)
        else:
            fake = ExternalMessage(msg.stamp + FORGE_AHEAD, msg.seq + 1, ())
            if secure is not None:
                forger = Signer(secure.signer.signer_id, process_key("attacker"),
                                first_seq=secure.signer.next_seq + 10)  # fmt: skip
                fake = Sealed(forger.next_seq, forger.sign(secure.codec.encode(fake), fake.stamp))
            link.inject(fake, t + lat)
        self.sent += 1


@dataclass
class InProcessLink:
    """:class:`MecLink` with the MEC server in this process (module docstring)."""

    mec: MecServer
    link: SimulatedLink
    junction: Junction
    fault: MecFaultSpec
    secure: SecureChannel | None = None
    attacker: Attacker | None = None

    def publish(self, detections: InfraDetections) -> None:
        msg = run_mec(self.mec, detections, self.junction, self.fault)
        if msg is None:
            return
        item = msg if self.secure is None else self.secure.seal(msg)
        if item is None:
            return
        self.link.send(item, detections.t)
        if self.attacker is not None:
            self.attacker.overhear(self.link, item, msg, detections.t, self.secure)

    def deliver(self, t_now: float) -> list[ExternalMessage]:
        items = self.link.deliver(t_now)
        if self.secure is None:
            return items
        opened = (self.secure.open(it.data, t_now) for it in items)
        return [m for m in opened if m is not None]

    def stats(self) -> dict:
        out = {"transport": "in-process", "sent": self.link.sent, "lost": self.link.lost}
        if self.attacker is not None:
            out["attacker_sent"] = self.attacker.sent
        if self.secure is not None:
            out.update(encode_errors=self.secure.encode_errors,
                       decode_errors=self.secure.decode_errors,
                       verifier=self.secure.verifier.counts.as_dict())  # fmt: skip
        return out

    def close(self) -> None:
        pass
