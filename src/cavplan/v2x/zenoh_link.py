"""Eclipse Zenoh transport of the MEC ↔ simulator traffic (see :mod:`cavplan.v2x.link`).

Key expressions under a prefix P (default ``cavplan``):

- ``P/detections``: world → MEC, :class:`cavplan.v2x.link.InfraDetections` (MessagePack);
- ``P/lext``: MEC → vehicle, the signed envelope (:mod:`cavplan.v2x.security`) of the encoded
  L_ext (:mod:`cavplan.v2x.codec`) — the message a real vehicle would subscribe to;
- ``P/sync``: MEC → world, one small message per processed batch (its time stamp, whether an
  L_ext was published and with which envelope sequence number): the simulation's lock step,
  so a fault that publishes nothing does not stall the simulator;
- ``P/ping``: world → MEC, :class:`ResetMessage` (new episode, its fault), answered on
  ``P/sync`` with ``pong``: the handshake before each episode;
- ``P/control``: ``shutdown`` ends the MEC process.

Sessions run with multicast and gossip scouting off and explicit endpoints (default: the world
listens on ``tcp/127.0.0.1:7447`` and the MEC connects), so nothing leaves the configured
addresses.
"""

from __future__ import annotations

import json
import queue
import time
from dataclasses import dataclass, field

import msgspec
from pydantic import BaseModel, ConfigDict, Field, field_validator

from cavplan.sim.mec import ExternalMessage, SimulatedLink
from cavplan.v2x.codec import Codec, CodecError
from cavplan.v2x.link import InfraDetections, LinkError, Sealed, encode_detections
from cavplan.v2x.security import Verifier

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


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


class ZenohParams(BaseModel):
    """Endpoints, key prefix and time-outs of the Zenoh transport."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    listen: tuple[str, ...] = Field((), description="endpoints this session listens on")
    connect: tuple[str, ...] = Field((), description="endpoints this session connects to")
    prefix: str = Field("cavplan", description="key-expression prefix")
    startup_timeout: float = Field(60.0, gt=0, allow_inf_nan=False,
                                   description="wait for the MEC to answer [s]")  # fmt: skip
    step_timeout: float = Field(5.0, gt=0, allow_inf_nan=False,
                                description="wait for one MEC answer [s]")  # fmt: skip

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for endpoint in v:
            if (why := endpoint_error(endpoint)) is not None:
                raise ValueError(why)
        return v

    @field_validator("prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        if (why := prefix_error(v)) is not None:
            raise ValueError(why)
        return v


def open_session(p: ZenohParams):
    """A Zenoh session with scouting off and the explicit endpoints of ``p``."""
    import zenoh

    try:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        if p.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(p.listen)))
        if p.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(p.connect)))
        return zenoh.open(conf)
    except Exception as exc:  # zenoh raises its own error type for bad endpoints
        raise LinkError(f"cannot open a Zenoh session ({exc})") from None


class SyncMessage(msgspec.Struct, array_like=True):
    """MEC → world after each batch: time stamp [s], published?, envelope sequence number."""

    t: float
    published: bool
    seq: int = -1
    pong: bool = False


def queue_subscriber(session, key: str):
    """A subscriber on ``key`` whose payloads (bytes) go into a queue: (subscriber, queue)."""
    q: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(key, lambda sample: q.put(bytes(sample.payload.to_bytes())))
    return sub, q


class ResetMessage(msgspec.Struct):
    """World → MEC on ``P/ping``: start a new episode (fresh tracks) with this fault."""

    fault: str = "none"
    start: float = 0.0
    offset: float = 4.0


class ZenohWorld:
    """The simulator's Zenoh session for a run: publishes detections, receives L_ext."""

    def __init__(self, params: ZenohParams) -> None:
        self.params = p = params
        self._session = open_session(p)
        self._sub_lext, self.lext = queue_subscriber(self._session, f"{p.prefix}/lext")
        self._sub_sync, self.sync = queue_subscriber(self._session, f"{p.prefix}/sync")
        self.pub_det = self._session.declare_publisher(f"{p.prefix}/detections")
        self._pub_ping = self._session.declare_publisher(f"{p.prefix}/ping")
        # the vehicle process, if one runs (cavplan.v2x.vehicle_service)
        self._sub_cav, self.cav_out = queue_subscriber(self._session, f"{p.prefix}/cav/out")
        self.pub_cav = self._session.declare_publisher(f"{p.prefix}/cav/in")

    def reset(self, fault: ResetMessage, timeout: float | None = None) -> None:
        """Start a new episode at the MEC and wait for its answer (LinkError on time-out)."""
        limit = self.params.startup_timeout if timeout is None else timeout
        deadline = time.monotonic() + limit
        for q in (self.lext, self.sync):  # nothing of the previous episode is left over
            while not q.empty():
                q.get_nowait()
        while time.monotonic() < deadline:
            self._pub_ping.put(msgspec.msgpack.encode(fault))
            try:
                while True:
                    msg = msgspec.msgpack.decode(self.sync.get(timeout=0.2), type=SyncMessage)
                    if msg.pong:
                        return
            except (queue.Empty, msgspec.DecodeError, msgspec.ValidationError):
                continue
        where = ", ".join(self.params.listen or self.params.connect)
        raise LinkError(
            f"no MEC answered on {self.params.prefix}/ping within {limit:g} s (endpoints {where})"
        )

    def shutdown_services(self) -> None:
        """Ask the MEC and vehicle processes to exit (both listen on ``P/control``)."""
        self._session.put(f"{self.params.prefix}/control", b"shutdown")

    def close(self) -> None:
        for sub in (self._sub_lext, self._sub_sync, self._sub_cav):
            sub.undeclare()
        self._session.close()


@dataclass
class ZenohLink:
    """:class:`cavplan.v2x.link.MecLink` of one episode to a MEC process over Zenoh (module
    docstring); ``world`` is the run's session, reset for this episode by the caller."""

    world: ZenohWorld
    link: SimulatedLink
    verifier: Verifier
    codec: Codec
    dead: bool = False
    timeouts: int = 0
    malformed: int = 0
    _pending: dict[int, list[bytes]] = field(default_factory=dict)

    def _drain_lext(self, block_for: float = 0.0) -> None:
        q = self.world.lext
        try:
            data = q.get(timeout=block_for) if block_for > 0 else q.get_nowait()
            while True:
                self._pending.setdefault(_peek_seq(data), []).append(data)
                data = q.get_nowait()
        except queue.Empty:
            pass

    def publish(self, detections: InfraDetections) -> None:
        self.world.pub_det.put(encode_detections(detections))
        if self.dead:  # the MEC has stopped answering: take whatever still arrives
            self._drain_lext()
            for seq in sorted(self._pending):
                for data in self._pending.pop(seq):
                    self.link.send(Sealed(seq, data), detections.t)
            return
        deadline = time.monotonic() + self.world.params.step_timeout
        sync = None
        while sync is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                msg = msgspec.msgpack.decode(self.world.sync.get(timeout=left), type=SyncMessage)
            except queue.Empty:
                break
            except (msgspec.DecodeError, msgspec.ValidationError):
                continue
            if not msg.pong and msg.t == detections.t:
                sync = msg
        if sync is None:
            self.dead, self.timeouts = True, self.timeouts + 1
            return
        if sync.published:
            self._drain_lext()
            while sync.seq not in self._pending and time.monotonic() < deadline:
                self._drain_lext(block_for=0.05)
        # every envelope received goes on to the vehicle's verifier: this batch's, and any
        # that came late or claim an older number (a replay, a forgery on P/lext)
        for seq in sorted(k for k in self._pending if k <= sync.seq):
            for data in self._pending.pop(seq):
                self.link.send(Sealed(seq, data), detections.t)

    def deliver_raw(self, t_now: float) -> list[bytes]:
        """The envelopes the radio link has delivered by t_now [s], unchecked (for a vehicle
        process that verifies them itself)."""
        return [raw.data for raw in self.link.deliver(t_now)]

    def deliver(self, t_now: float) -> list[ExternalMessage]:
        out = []
        for data in self.deliver_raw(t_now):
            ok = self.verifier.open(data, t_now)
            if ok is None:
                continue
            try:
                out.append(self.codec.decode(ok.payload))
            except CodecError:
                self.malformed += 1
        return out

    def stats(self) -> dict:
        return {
            "transport": "zenoh",
            "sent": self.link.sent,
            "lost": self.link.lost,
            "mec_timeouts": self.timeouts,
            "decode_errors": self.malformed,
            "verifier": self.verifier.counts.as_dict(),
        }

    def close(self) -> None:
        pass


def _peek_seq(data: bytes) -> int:
    """The envelope's sequence number without verifying it (−1 if unreadable): only used to
    pair an envelope with its sync message; the verifier checks everything on delivery."""
    try:
        fields = msgspec.msgpack.decode(data)
        return int(fields[3])
    except (msgspec.DecodeError, TypeError, ValueError, IndexError, KeyError):
        return -1
