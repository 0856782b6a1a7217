"""The MEC server as its own process (``cavplan mec``): detections in, signed L_ext out.

For each batch of infrastructure detections received on ``P/detections`` the server fuses,
tracks and predicts (:class:`cavplan.v2x.mec.MecServer`), applies a configured fault (for
fault-injection runs), encodes the environment model (:func:`cavplan.v2x.codec.make_codec`:
MessagePack by default, the ETSI CPM when an ASN.1 directory is given), signs it
(:class:`cavplan.v2x.security.Signer`, key from a file) and publishes it on ``P/lext``, then a
:class:`cavplan.services.zenoh_link.SyncMessage` on ``P/sync`` (with that envelope: the world's
copy of the MEC's own message, whatever else is heard on ``P/lext``). It publishes at the rate the
detections come in (10 Hz from the simulated infrastructure). Key expressions: see
:mod:`cavplan.services.zenoh_link`.

The loop is bounded: it ends on ``shutdown`` on ``P/control``, after ``idle_timeout`` [s]
without detections, or after ``max_runtime`` [s]. A
:class:`cavplan.services.zenoh_link.ResetMessage` on ``P/ping`` starts a new episode (fresh
tracks and the episode's fault) and is answered.
Messages on ``P/control`` and ``P/ping`` count only if signed by a key of ``control_trust``
(:class:`cavplan.services.zenoh_link.ControlGate`; without it none does); the rest is counted
(``stats["control"]``) and ignored. Every subscriber queue is bounded (drops counted in
``stats["queue_dropped"]``). With ``link_key`` (the run's secret,
:func:`cavplan.v2x.keys.check_link_key_file`) only authentic new frames on ``P/detections`` are
taken (:class:`cavplan.services.zenoh_link.LinkOpener`; the rest counted in ``stats["bad_mac"]`` and
``stats["mac_replayed"]``) and ``P/sync`` is sent as frames; without it both are plain.
"""

from __future__ import annotations

import queue
import time
from pathlib import Path

import msgspec
from pydantic import BaseModel, ConfigDict, Field

from cavplan.road.junction import Junction
from cavplan.services.zenoh_link import (
    ControlGate,
    LinkOpener,
    LinkSealer,
    ResetMessage,
    SealedPublisher,
    SyncMessage,
    ZenohParams,
    open_session,
    queue_subscriber,
    shutdown_requested,
)
from cavplan.v2x.codec import CodecError, make_codec
from cavplan.v2x.keys import check_link_key_file, load_private_key, load_trust_store
from cavplan.v2x.link import MecFaultSpec, decode_detections, run_mec
from cavplan.v2x.mec import MecParams, MecServer
from cavplan.v2x.security import Signer


class MecServiceParams(BaseModel):
    """Configuration of ``cavplan mec``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    zenoh: ZenohParams = ZenohParams(connect=("tcp/127.0.0.1:7447",))
    key_file: Path | None = Field(None, description="PEM private key; None: unsigned messages")
    control_trust: Path | None = Field(
        None, description="the world's public key(s) (.pub.pem or a directory) for P/control "
        "and P/ping; None: none are obeyed"
    )  # fmt: skip
    link_key: Path | None = Field(
        None, description="the run's link key file (P/detections, P/sync MAC'd); None: plain"
    )
    signer_id: str = Field("mec", description="signer id in the envelopes")
    asn1_dir: Path | None = Field(None, description="ASN.1 directory: encode L_ext as CPM")
    mec: MecParams = MecParams()
    fault: str = Field("none", description="MEC fault (sim.faults) for fault injection")
    fault_start: float = Field(0.0, ge=0, description="time the fault starts [s]")
    fault_offset: float = Field(4.0, description="offset of the 'offset' fault [m]")
    idle_timeout: float = Field(30.0, gt=0, description="exit after this long without input [s]")
    max_runtime: float = Field(3600.0, gt=0, description="exit after this long in any case [s]")


def serve(p: MecServiceParams, junction: Junction, log=None) -> dict:
    """Run the MEC loop (module docstring) until it ends; returns counters."""
    link_key = check_link_key_file(p.link_key) if p.link_key is not None else None
    session = open_session(p.zenoh)
    pre = p.zenoh.prefix
    opener = None if link_key is None else LinkOpener(link_key, f"{pre}/detections")
    sub_det, detections = queue_subscriber(session, f"{pre}/detections", opener=opener)
    sub_ping, pings = queue_subscriber(session, f"{pre}/ping")
    sub_ctl, control = queue_subscriber(session, f"{pre}/control")
    pub_lext = session.declare_publisher(f"{pre}/lext")
    pub_sync = SealedPublisher(session.declare_publisher(f"{pre}/sync"), f"{pre}/sync",
                               None if link_key is None else LinkSealer(link_key))  # fmt: skip
    codec = make_codec(p.asn1_dir)
    key = load_private_key(p.key_file) if p.key_file is not None else None
    signer = Signer(p.signer_id, key)
    lanes = {"target": junction.target_lane, "opposite": junction.opposite_lane}
    mec = MecServer(lanes, p.mec)
    fault = MecFaultSpec(p.fault, p.fault_start, p.fault_offset)  # type: ignore[arg-type]
    gate = ControlGate(load_trust_store(p.control_trust) if p.control_trust else {})
    stats = {"batches": 0, "published": 0, "bad_input": 0, "encode_errors": 0,
             "reason": "max_runtime"}  # fmt: skip
    t_start = last_input = time.monotonic()
    try:
        while time.monotonic() - t_start < p.max_runtime:
            if shutdown_requested(control, gate, f"{pre}/control"):
                stats["reason"] = "shutdown"
                break
            for _ in range(pings.maxsize):  # a new episode: fresh tracks, its fault
                try:
                    body = gate.open(pings.get_nowait(), f"{pre}/ping")
                except queue.Empty:
                    break
                if body is None:
                    continue
                try:
                    reset = msgspec.msgpack.decode(body, type=ResetMessage)
                    fault = MecFaultSpec(reset.fault, reset.start, reset.offset)  # type: ignore[arg-type]
                except (msgspec.DecodeError, msgspec.ValidationError):
                    stats["bad_input"] += 1
                    continue
                mec = MecServer(lanes, p.mec)
                pub_sync.put(msgspec.msgpack.encode(SyncMessage(0.0, False, -1, True)))
            try:
                data = detections.get(timeout=0.05)
            except queue.Empty:
                if time.monotonic() - last_input > p.idle_timeout:
                    stats["reason"] = "idle"
                    break
                continue
            last_input = time.monotonic()
            try:
                d = decode_detections(data)
            except ValueError:
                stats["bad_input"] += 1
                continue
            stats["batches"] += 1
            msg = run_mec(mec, d, junction, fault)
            seq = -1
            payload = None
            env = b""
            if msg is not None:
                try:
                    payload = codec.encode(msg)
                except CodecError:  # e.g. non-finite numbers: this message is not sent
                    stats["encode_errors"] += 1
            if payload is not None:
                seq = signer.next_seq
                env = signer.sign(payload, msg.stamp)
                pub_lext.put(env)
                stats["published"] += 1
            sync = SyncMessage(d.t, payload is not None, seq, env=env)
            pub_sync.put(msgspec.msgpack.encode(sync))
            if log is not None and stats["batches"] % 100 == 0:
                log(f"t = {d.t:.1f} s: {stats['published']} messages published")
    finally:
        for sub in (sub_det, sub_ping, sub_ctl):
            sub.undeclare()
        session.close()
        stats["control"] = gate.counts()
        stats["bad_mac"] = 0 if opener is None else opener.bad_mac
        stats["mac_replayed"] = 0 if opener is None else opener.replayed
        stats["queue_dropped"] = {"detections": detections.dropped, "ping": pings.dropped,
                                  "control": control.dropped}  # fmt: skip
    return stats
