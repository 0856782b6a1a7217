"""Eclipse Zenoh transport of the MEC ↔ simulator traffic (see :mod:`cavplan.v2x.link`).

Key expressions under a prefix P (default ``cavplan``):

- ``P/detections``: world → MEC, :class:`cavplan.v2x.link.InfraDetections` (MessagePack);
- ``P/lext``: MEC → vehicle, the signed envelope (:mod:`cavplan.v2x.security`) of the encoded
  L_ext (:mod:`cavplan.v2x.codec`) — the message a real vehicle would subscribe to;
- ``P/sync``: MEC → world, one small message per processed batch (its time stamp, whether an
  L_ext was published, with which envelope sequence number, and that envelope): the
  simulation's lock step, so a fault that publishes nothing does not stall the simulator;
- ``P/ping``: world → MEC, :class:`ResetMessage` (new episode, its fault), answered on
  ``P/sync`` with ``pong``: the handshake before each episode;
- ``P/control``: ``shutdown`` ends the MEC and the vehicle process.

``P/ping`` and ``P/control`` are signed by the world (:func:`seal_control`: an envelope of
:mod:`cavplan.v2x.security` by :data:`CONTROL_SIGNER`, whose payload names the key expression,
generated on the wall clock); the services open them with a :class:`ControlGate` (trusted
signer, signature, fresh, not replayed, this key expression, per claimed signer at most
``rate`` per second) and count and ignore the rest.

``P/detections``, ``P/sync``, ``P/cav/in`` and ``P/cav/out`` (the simulation's own wires) are
authenticated with a secret the world makes for the run and shares with its children
(:class:`LinkSealer`, :class:`LinkOpener`): each message is a frame of HMAC-SHA256 over the key
expression, the sender's id and counter and the payload; a receiver drops and counts what fails
the MAC or is no frame (``bad_mac``) and what is not newer than the last accepted message of its
sender (``replayed``). Without a secret (a hand-run service without ``--link-key``) these wires
are plain, as before.

Sessions run with multicast and gossip scouting off and explicit endpoints (default: the world
listens on ``tcp/127.0.0.1:7447`` and the MEC connects), so nothing leaves the configured
addresses; a session without ``listen`` endpoints listens nowhere (Zenoh's peer default would
be ``tcp/[::]:0``, a random port on every interface).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import queue
import secrets
import threading
import time
from dataclasses import dataclass, field

import msgspec
from pydantic import BaseModel, ConfigDict, Field, field_validator

from cavplan.environment.external import ExternalMessage
from cavplan.v2x.codec import Codec, CodecError
from cavplan.v2x.link import InfraDetections, LinkError, Sealed, encode_detections
from cavplan.v2x.radio import SimulatedLink
from cavplan.v2x.security import Signer, Verifier, VerifierParams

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
    foreign_per_batch: int = Field(
        32, ge=0, description="foreign L_ext envelopes passed on per batch (ZenohLink)"
    )
    foreign_per_signer: int = Field(8, ge=0, description="of those, per claimed signer id")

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
        # no listener unless one is named: a peer's default is tcp/[::]:0, every interface
        conf.insert_json5("listen/endpoints", json.dumps(list(p.listen)))
        if p.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(p.connect)))
        return zenoh.open(conf)
    except Exception as exc:  # zenoh raises its own error type for bad endpoints
        raise LinkError(f"cannot open a Zenoh session ({exc})") from None


class SyncMessage(msgspec.Struct, array_like=True):
    """MEC → world after each batch: time stamp [s], published?, envelope sequence number,
    and the envelope itself (what the MEC put on ``P/lext``; empty if nothing)."""

    t: float
    published: bool
    seq: int = -1
    pong: bool = False
    env: bytes = b""


QUEUE_SIZE = 1024  # payloads a subscriber's queue holds; more are dropped and counted
MAX_PAYLOAD = 16 * 2**20  # [B] larger payloads are dropped and counted


class BoundedQueue(queue.Queue):
    """A subscriber's queue: holds ``maxsize`` payloads, drops (and counts in ``dropped``)
    what arrives while it is full, so a flood costs a bounded amount of memory and work."""

    def __init__(self, maxsize: int = QUEUE_SIZE) -> None:
        super().__init__(maxsize)
        self.dropped = 0
        self.refused = 0  # payloads the subscriber's ``accept`` refused

    def offer(self, item) -> None:
        try:
            self.put_nowait(item)
        except queue.Full:
            self.dropped += 1


LINK_KEY_BYTES = 32  # the run's shared secret of the link MAC
_MAC_MAGIC = b"\xc1M"  # 0xc1 is no MessagePack type: a frame is never taken for a message
_MAC_HEAD = len(_MAC_MAGIC) + 8 + 8 + 32  # magic, sender id, counter, tag
_MAC_CONTEXT = b"cavplan-link-mac-v1\0"
MAX_MAC_SENDERS = 64  # sender ids a receiver remembers (a restarted MEC is a new sender)


def _mac(key: bytes, keyexpr: bytes, sender: bytes, counter: bytes, payload: bytes) -> bytes:
    head = _MAC_CONTEXT + len(keyexpr).to_bytes(2, "big") + keyexpr + sender + counter
    return hmac.new(key, head + payload, hashlib.sha256).digest()


class LinkSealer:
    """A sender's frames of the link MAC (module docstring): ``magic | sender id (8 random
    bytes, one per process) | counter (uint64, per key expression, from 1) | HMAC-SHA256 tag |
    payload``, the tag over the key expression, sender id, counter and payload."""

    def __init__(self, key: bytes, sender: bytes | None = None) -> None:
        if len(key) < LINK_KEY_BYTES:
            raise ValueError(f"a link key has at least {LINK_KEY_BYTES} bytes")
        self._key = bytes(key)
        self.sender = secrets.token_bytes(8) if sender is None else sender
        self._counters: dict[str, int] = {}
        self._lock = threading.Lock()

    def seal(self, keyexpr: str, payload: bytes) -> bytes:
        with self._lock:
            n = self._counters.get(keyexpr, 0) + 1
            self._counters[keyexpr] = n
        counter = n.to_bytes(8, "big")
        tag = _mac(self._key, keyexpr.encode(), self.sender, counter, payload)
        return _MAC_MAGIC + self.sender + counter + tag + payload


class LinkOpener:
    """A receiver's check of the frames on one key expression: :meth:`open` gives the payload
    of an authentic frame newer than the last accepted one of its sender, else None, counted in
    ``bad_mac`` (no frame, or a tag that does not match: constant-time compare) or
    ``replayed`` (a counter not above its sender's last). Thread-safe (Zenoh's callbacks)."""

    def __init__(self, key: bytes, keyexpr: str) -> None:
        if len(key) < LINK_KEY_BYTES:
            raise ValueError(f"a link key has at least {LINK_KEY_BYTES} bytes")
        self._key, self._keyexpr = bytes(key), keyexpr.encode()
        self.accepted = self.bad_mac = self.replayed = 0
        self._last: dict[bytes, int] = {}  # sender id: last accepted counter (insertion order)
        self._lock = threading.Lock()

    def open(self, data: bytes) -> bytes | None:
        if len(data) < _MAC_HEAD or not data.startswith(_MAC_MAGIC):
            with self._lock:
                self.bad_mac += 1
            return None
        i = len(_MAC_MAGIC)
        sender, counter, tag = data[i : i + 8], data[i + 8 : i + 16], data[i + 16 : _MAC_HEAD]
        payload = data[_MAC_HEAD:]
        good = hmac.compare_digest(tag, _mac(self._key, self._keyexpr, sender, counter, payload))
        n = int.from_bytes(counter, "big")
        with self._lock:
            if not good:
                self.bad_mac += 1
                return None
            if n <= self._last.get(sender, 0):
                self.replayed += 1
                return None
            self._last.pop(sender, None)
            self._last[sender] = n
            while len(self._last) > MAX_MAC_SENDERS:  # the oldest sender first
                del self._last[next(iter(self._last))]
            self.accepted += 1
        return payload

    def counts(self) -> dict[str, int]:
        return {"bad_mac": self.bad_mac, "replayed": self.replayed}


class SealedPublisher:
    """A publisher whose payloads go out as frames of ``sealer`` (None: plain)."""

    def __init__(self, publisher, keyexpr: str, sealer: LinkSealer | None) -> None:
        self._pub, self._keyexpr, self._sealer = publisher, keyexpr, sealer

    def put(self, data: bytes) -> None:
        if self._sealer is not None:
            data = self._sealer.seal(self._keyexpr, data)
        self._pub.put(data)

    def undeclare(self) -> None:
        self._pub.undeclare()


def queue_subscriber(session, key: str, maxsize: int = QUEUE_SIZE, max_payload: int = MAX_PAYLOAD,
                     accept=None, opener: LinkOpener | None = None):  # fmt: skip
    """A subscriber on ``key`` whose payloads (bytes) go into a :class:`BoundedQueue`:
    (subscriber, queue). Payloads over ``max_payload`` bytes are dropped and counted too; with
    ``opener`` only the payloads of authentic new frames go on (the opener counts the rest);
    then those the cheap check ``accept(payload) -> bool`` refuses (counted in ``refused``)."""
    q = BoundedQueue(maxsize)

    def on(sample) -> None:
        if q.full() or len(sample.payload) > max_payload:  # counted without copying it
            q.dropped += 1
            return
        data = sample.payload.to_bytes()
        if opener is not None:
            data = opener.open(data)
            if data is None:
                return
        if accept is not None and not accept(data):
            q.refused += 1
        else:
            q.offer(data)

    sub = session.declare_subscriber(key, on)
    return sub, q


class ResetMessage(msgspec.Struct):
    """World → MEC on ``P/ping``: start a new episode (fresh tracks) with this fault."""

    fault: str = "none"
    start: float = 0.0
    offset: float = 4.0


CONTROL_SIGNER = "world"  # the signer id of the world's control messages
# control messages are stamped with the wall clock (time.time()) of the same host, or of hosts
# with synchronised clocks
CONTROL_VERIFIER = VerifierParams(max_age=10.0, future_tolerance=2.0)


def seal_control(signer: Signer, key: str, body: bytes) -> bytes:
    """The signed control message ``body`` for the key expression ``key``."""
    return signer.sign(msgspec.msgpack.encode((key, body)), time.time())


class ControlGate:
    """A service's check of the world's control messages (module docstring): :meth:`open`
    gives the body of an authentic, fresh, new message for the key expression, else None.

    ``trust`` holds the world's public key(s) (empty: every message is refused, counted as
    ``unknown_signer`` or ``unsigned``). Before the signature is checked, each trusted signer id
    a message claims, and all other messages together, may spend ``rate`` checks per second (a
    burst of ``burst``): a flood is dropped and counted (``rate_limited``) at the cost of
    decoding it, and only a flood claiming the world's own id competes with the world."""

    def __init__(self, trust: dict, rate: float = 20.0, burst: float = 20.0) -> None:
        self.verifier = Verifier(trust, CONTROL_VERIFIER)
        self.rate, self.burst = rate, burst
        self.rate_limited = self.wrong_key = self.bad_body = 0
        self._buckets: dict[str, tuple[float, float]] = {}  # claimed id: (tokens, time)

    def _take(self, signer: str) -> bool:
        now = time.monotonic()
        signer = signer if signer in self.verifier.trust else ""  # bounded: |trust| + 1
        tokens, last = self._buckets.get(signer, (self.burst, now))
        tokens = min(self.burst, tokens + (now - last) * self.rate)
        if tokens < 1.0:
            self._buckets[signer] = (tokens, now)
            return False
        self._buckets[signer] = (tokens - 1.0, now)
        return True

    def open(self, data: bytes, key: str) -> bytes | None:
        if not self._take(_peek_signer(data)):
            self.rate_limited += 1
            return None
        ok = self.verifier.open(data, time.time())
        if ok is None:
            return None
        try:
            got, body = msgspec.msgpack.decode(ok.payload, type=tuple[str, bytes])
        except (msgspec.DecodeError, msgspec.ValidationError):
            self.bad_body += 1
            return None
        if got != key:  # a control message of another key expression (or prefix) replayed here
            self.wrong_key += 1
            return None
        return body

    def counts(self) -> dict[str, int]:
        """The verifier's counters and this gate's own; ``accepted``: the messages obeyed (an
        authentic one for another key expression or with a bad body is refused)."""
        out = self.verifier.counts.as_dict()
        out["accepted"] -= self.wrong_key + self.bad_body
        return {**out, "rate_limited": self.rate_limited, "wrong_key": self.wrong_key,
                "bad_body": self.bad_body}  # fmt: skip


def shutdown_requested(control: queue.Queue, gate: ControlGate, key: str) -> bool:
    """Whether an authentic ``shutdown`` for ``key`` is among the messages waiting on
    ``control`` (each one is opened by ``gate``: counted if refused)."""
    for _ in range(max(control.maxsize, 1)):
        try:
            data = control.get_nowait()
        except queue.Empty:
            return False
        if gate.open(data, key) == b"shutdown":
            return True
    return False


class ZenohWorld:
    """The simulator's Zenoh session for a run: publishes detections, receives L_ext; signs
    its messages on ``P/ping`` and ``P/control`` with ``control_signer`` (None: unsigned, which
    the services ignore); with ``link_key`` (the run's secret) its messages on ``P/detections``
    and ``P/cav/in`` are MAC'd frames, and of ``P/sync`` and ``P/cav/out`` only authentic new
    frames are taken (:meth:`mac_counts`: the rest)."""

    def __init__(self, params: ZenohParams, control_signer: Signer | None = None,
                 link_key: bytes | None = None) -> None:  # fmt: skip
        self.params = p = params
        self.control_signer = control_signer
        self._session = open_session(p)
        sealer = None if link_key is None else LinkSealer(link_key)
        self.openers: dict[str, LinkOpener] = {}
        if link_key is not None:
            for name in ("sync", "cav/out"):
                self.openers[name] = LinkOpener(link_key, f"{p.prefix}/{name}")
        self._sub_lext, self.lext = queue_subscriber(self._session, f"{p.prefix}/lext")
        self._sub_sync, self.sync = queue_subscriber(self._session, f"{p.prefix}/sync",
                                                     opener=self.openers.get("sync"))  # fmt: skip
        det = f"{p.prefix}/detections"
        self.pub_det = SealedPublisher(self._session.declare_publisher(det), det, sealer)
        self._pub_ping = self._session.declare_publisher(f"{p.prefix}/ping")
        # the vehicle process, if one runs (cavplan.services.vehicle_service)
        self._sub_cav, self.cav_out = queue_subscriber(
            self._session, f"{p.prefix}/cav/out", opener=self.openers.get("cav/out")
        )
        cav_in = f"{p.prefix}/cav/in"
        self.pub_cav = SealedPublisher(self._session.declare_publisher(cav_in), cav_in, sealer)

    def mac_counts(self) -> dict[str, dict[str, int]]:
        """Frames refused on ``P/sync`` and ``P/cav/out`` (``bad_mac``, ``replayed``) since the
        start ({} without a link key)."""
        return {k.replace("/", "_"): o.counts() for k, o in self.openers.items()}

    def reset(self, fault: ResetMessage, timeout: float | None = None) -> None:
        """Start a new episode at the MEC and wait for its answer (LinkError on time-out)."""
        limit = self.params.startup_timeout if timeout is None else timeout
        deadline = time.monotonic() + limit
        for q in (self.lext, self.sync):  # nothing of the previous episode is left over
            while not q.empty():
                q.get_nowait()
        while time.monotonic() < deadline:
            self._pub_ping.put(
                self._seal(f"{self.params.prefix}/ping", msgspec.msgpack.encode(fault))
            )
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

    def _seal(self, key: str, body: bytes) -> bytes:
        signer = self.control_signer
        return body if signer is None else seal_control(signer, key, body)

    def shutdown_services(self) -> None:
        """Ask the MEC and vehicle processes to exit (both listen on ``P/control``)."""
        key = f"{self.params.prefix}/control"
        self._session.put(key, self._seal(key, b"shutdown"))

    def dropped(self) -> dict[str, int]:
        """Payloads the subscriber queues dropped while full, per key (since the start)."""
        return {"lext": self.lext.dropped, "sync": self.sync.dropped,
                "cav_out": self.cav_out.dropped}  # fmt: skip

    def close(self) -> None:
        for sub in (self._sub_lext, self._sub_sync, self._sub_cav):
            sub.undeclare()
        self._session.close()


FOREIGN_SEQ = 2**64  # link tie-break of foreign envelopes: after the MEC's at equal arrival
ECHOES = 64  # the MEC's last envelopes whose copy on P/lext is expected once (not foreign)


@dataclass
class ZenohLink:
    """:class:`cavplan.v2x.link.MecLink` of one episode to a MEC process over Zenoh (module
    docstring); ``world`` is the run's session, reset for this episode by the caller.

    The MEC's envelope of a batch comes with its sync message and goes onto the simulated
    radio link (latency, loss). Everything else heard on ``P/lext`` (an attacker, another
    sender; not the MEC's own copy) is *foreign*: it goes on to the vehicle's verifier in the
    batch it arrives in — nothing is held for reordering, whatever sequence number it claims —
    with the radio link's minimum latency and without drawing on its random numbers (so an
    attack does not change the loss and latency of the MEC's messages). At most
    ``foreign_per_batch`` foreign envelopes per batch, ``foreign_per_signer`` per claimed
    signer id, pass; the rest is dropped and counted (``flood_dropped``), as is what the full
    subscriber queues dropped (``queue_dropped``).

    A MEC that does not answer a batch within ``step_timeout`` is given up (``dead``): the
    link no longer waits, and passes on what still arrives. Once a MEC answers again (one
    restarted: a new session of its signer, see :mod:`cavplan.v2x.security`), the link waits
    for its answers again: the lock step resumes.

    A MEC's copy on ``P/lext`` can arrive before its sync message while the link is not waiting
    (given up, or a restarted MEC's first answers): it goes on as foreign, and the sync
    message's envelope is then not sent a second time (``echo_first``; a second copy would only
    be refused as replayed)."""

    world: ZenohWorld
    link: SimulatedLink
    verifier: Verifier
    codec: Codec
    dead: bool = False
    timeouts: int = 0
    malformed: int = 0
    foreign: int = 0
    flood_dropped: int = 0
    superseded: int = 0
    echo_first: int = 0
    _heard: bool = False  # dead, but a MEC has answered since
    _echo: dict[bytes, None] = field(default_factory=dict)
    _foreign: dict[bytes, None] = field(default_factory=dict)  # the last forwarded as foreign
    _dropped0: dict[str, int] = field(default_factory=dict)
    _mac0: dict[str, dict[str, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._dropped0 = self.world.dropped()
        self._mac0 = self._mac_counts()

    def _mac_counts(self) -> dict[str, dict[str, int]]:
        counts = getattr(self.world, "mac_counts", None)  # (a world without the link MAC)
        return {} if counts is None else counts()

    def _own(self, msg: SyncMessage) -> None:
        """``msg``'s envelope is the MEC's: its copy on ``P/lext`` is expected (not foreign)."""
        self._echo[msg.env] = None
        while len(self._echo) > ECHOES:
            del self._echo[next(iter(self._echo))]

    def _genuine(self, msg: SyncMessage, t: float) -> None:
        """The MEC's envelope of ``msg`` onto the radio link (sent at t [s])."""
        if msg.pong or not msg.published or not msg.env:
            return
        if msg.env in self._foreign:  # its copy on P/lext went on first (class docstring)
            del self._foreign[msg.env]
            self.echo_first += 1
            return
        self._own(msg)
        self.link.send(Sealed(msg.seq, msg.env), t)

    def _forward_foreign(self, t: float) -> None:
        """What else arrived on ``P/lext``, on to the verifier (class docstring)."""
        p, q = self.world.params, self.world.lext
        arrival = t + self.link.params.latency_min
        per_signer: dict[str, int] = {}
        passed = 0
        for _ in range(q.maxsize):  # bounded: at most what the queue holds
            try:
                data = q.get_nowait()
            except queue.Empty:
                break
            if data in self._echo:  # the MEC's own copy, once (a second one is a replay)
                del self._echo[data]
                continue
            signer = _peek_signer(data)
            if passed >= p.foreign_per_batch or per_signer.get(signer, 0) >= p.foreign_per_signer:
                self.flood_dropped += 1
                continue
            per_signer[signer] = per_signer.get(signer, 0) + 1
            passed += 1
            self.foreign += 1
            self._foreign[data] = None
            while len(self._foreign) > ECHOES:
                del self._foreign[next(iter(self._foreign))]
            self.link.inject(Sealed(FOREIGN_SEQ + self.foreign, data), arrival)

    def _send_newest(self, msgs: list[SyncMessage], t: float) -> None:
        """Of the MEC's envelopes in ``msgs`` (in arrival order) the newest onto the radio
        link: sent at the same time, older ones could arrive after it and be refused as
        replayed; the planner keeps only the newest L_ext anyway (``superseded``)."""
        msgs = [m for m in msgs if not m.pong and m.published and m.env]
        for m in msgs[:-1]:
            self._own(m)
            self.superseded += 1
        if msgs:
            self._genuine(msgs[-1], t)

    def _take_syncs(self, t: float) -> bool:
        """The newest envelope of the sync messages already there (a MEC answering late, or
        one restarted after the link gave up waiting); whether any MEC answered."""
        q, msgs = self.world.sync, []
        for _ in range(q.maxsize):
            try:
                msgs.append(msgspec.msgpack.decode(q.get_nowait(), type=SyncMessage))
            except queue.Empty:
                break
            except (msgspec.DecodeError, msgspec.ValidationError):
                continue
        self._send_newest(msgs, t)
        return any(not m.pong for m in msgs)

    def publish(self, detections: InfraDetections) -> None:
        self.world.pub_det.put(encode_detections(detections))
        t = detections.t
        if self.dead and not self._heard:  # the MEC stopped answering: take what arrives
            self._heard = self._take_syncs(t)
            self._forward_foreign(t)
            return
        # in lock step, or a MEC answers again (restarted): wait for its answer to this batch
        deadline = time.monotonic() + self.world.params.step_timeout
        sync, late = None, []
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
            if not msg.pong and msg.t == t:
                sync = msg
            else:  # a late answer to an earlier batch: its envelope goes on all the same
                late.append(msg)
        if sync is None:
            self.dead, self.timeouts, self._heard = True, self.timeouts + 1, False
            self._send_newest(late, t)
        else:
            self.dead = False  # (again) in lock step
            self._send_newest([*late, sync], t)
        self._forward_foreign(t)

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
            "foreign": self.foreign,
            "flood_dropped": self.flood_dropped,
            "superseded": self.superseded,
            "echo_first": self.echo_first,
            "queue_dropped": {
                k: v - self._dropped0.get(k, 0) for k, v in self.world.dropped().items()
            },
            "link_mac": {
                k: {c: n - self._mac0.get(k, {}).get(c, 0) for c, n in v.items()}
                for k, v in self._mac_counts().items()
            },
            "verifier": self.verifier.counts.as_dict(),
        }

    def close(self) -> None:
        pass


def _peek_signer(data: bytes) -> str:
    """The envelope's claimed signer id, unverified ("" if unreadable): only used to share out
    the verifier's work among claimed senders; the verifier checks everything on delivery."""
    try:
        signer = msgspec.msgpack.decode(data)[1]
    except (msgspec.DecodeError, TypeError, IndexError, KeyError):
        return ""
    return signer[:64] if isinstance(signer, str) else ""
