"""The CAV's software as its own process (``cavplan vehicle``), and its proxy in the world.

With ``cavplan simulate --link zenoh`` three processes run: the world (physics,
traffic, sensor models, the radio link's latency), the MEC (``cavplan mec``) and the vehicle
(this module: :class:`cavplan.sim.cav.CavStack` — L_ego tracking, the L_ext receiver with its
own verifier and decoder, p_rel, the planner and the lateral NMPC). Lock-stepped over Zenoh:

- ``P/cav/in`` (world → vehicle): ``reset`` (the scenario as JSON, the trusted public keys as
  PEM, the ASN.1 directory or none, the planner configuration or none, and a token of the
  episode: a retried reset is answered, not built again), ``step`` (time t [s], ego state x,
  its Frenet pose, the ego sensors' detections at a planning tick, and the L_ext envelopes the
  radio link delivered — verified here, on the vehicle, at t), ``finish``;
- ``P/cav/out`` (vehicle → world): the answer to each (for ``step``: the commands δ [rad],
  a [m/s²] and, at a planning tick, the plan record).

MessagePack throughout (float64 exact), so the three processes give the same decisions as one.
The vehicle loop ends on an authentic ``shutdown`` on ``P/control`` (signed by a key of
``control_trust``, :class:`cavplan.services.zenoh_link.ControlGate`; others are counted and
ignored), after ``idle_timeout`` [s] without input, or after ``max_runtime`` [s].

Under a flood the subscriber queues are bounded (drops counted), what is not a message of the
world (not a MessagePack map with a ``kind``; the first byte is checked before the queue) gets
no answer and is counted (``bad_input``),
and :class:`RemoteCav` sends a request again (same id) every :data:`RETRY_S` until it is
answered: the vehicle answers a repeated ``step`` or ``finish`` with the answer it gave
(``repeated``), without stepping twice.

With ``link_key`` (the run's secret, ``cavplan vehicle --link-key FILE``) only authentic new
frames on ``P/cav/in`` are taken (:class:`cavplan.services.zenoh_link.LinkOpener`: the rest are
counted, ``bad_mac`` and ``mac_replayed``, and never answered) and the answers on ``P/cav/out``
are sent as frames (each send, a repeated answer too, with a new counter); without it both are
plain. :class:`RemoteCav` seals each send of a request likewise (the world's
:class:`cavplan.services.zenoh_link.ZenohWorld` with the link key).
"""

from __future__ import annotations

import queue
import secrets
import time
from dataclasses import asdict
from pathlib import Path

import msgspec
import numpy as np
from cryptography.hazmat.primitives import serialization

from cavplan.config import PlannerConfig
from cavplan.control.tracking import SolveRecord
from cavplan.environment.reliability import Evidence
from cavplan.planning.planner import Planner
from cavplan.road.junction import Junction
from cavplan.services.zenoh_link import (
    ControlGate,
    LinkOpener,
    LinkSealer,
    SealedPublisher,
    ZenohParams,
    open_session,
    queue_subscriber,
    shutdown_requested,
)
from cavplan.sim.cav import CavStack, EgoDetections, PlanInfo
from cavplan.sim.scenario import Scenario
from cavplan.v2x.codec import CodecError, make_codec
from cavplan.v2x.link import LinkError
from cavplan.v2x.security import Verifier
from cavplan.vehicle.model import VehicleModel

_enc = msgspec.msgpack.Encoder()
RETRY_S = 0.1  # [s] RemoteCav sends an unanswered request again after this long
INBOX_SIZE = 8192  # messages P/cav/in holds: a flood's arrivals during one step, not the step's
_MAP = frozenset([*range(0x80, 0x90), 0xDE, 0xDF])  # first bytes of a MessagePack map


def _maybe_request(data: bytes) -> bool:
    """Whether ``data`` may be a message of the world (a MessagePack map): the cheap check
    before the vehicle's queue, so that a flood of other bytes costs one call each."""
    return bool(data) and data[0] in _MAP


def _arr(a) -> list[float]:
    return np.asarray(a, dtype=float).ravel().tolist()


def _info_to_wire(info: PlanInfo) -> dict:
    d = {k: v for k, v in info.__dict__.items() if k != "evidence"}
    for k in ("plan_s", "plan_v"):
        d[k] = _arr(d[k])
    for k in ("ego_xy", "ext_xy"):
        d[k] = _arr(d[k])
    d["candidates_s"] = [list(np.shape(info.candidates_s)), _arr(info.candidates_s)]
    d["evidence"] = asdict(info.evidence) if info.evidence is not None else None
    return d


def _info_from_wire(d: dict) -> PlanInfo:
    d = dict(d)
    for k in ("plan_s", "plan_v"):
        d[k] = np.array(d[k], dtype=float)
    for k in ("ego_xy", "ext_xy"):
        d[k] = np.array(d[k], dtype=float).reshape(-1, 2)
    shape, data = d["candidates_s"]
    d["candidates_s"] = np.array(data, dtype=float).reshape(shape)
    d["candidates_kind"], d["candidates_status"] = (
        tuple(d["candidates_kind"]), tuple(d["candidates_status"]))  # fmt: skip
    d["evidence"] = Evidence(**d["evidence"]) if d["evidence"] is not None else None
    return PlanInfo(**d)


class _Episode:
    """The vehicle process's state for one episode."""

    def __init__(self, junction: Junction, msg: dict) -> None:
        from cavplan.sim.episode import make_tracker

        scn = Scenario.model_validate_json(msg["scenario"])
        cfg = msg.get("config")
        planner = Planner(junction, PlannerConfig.model_validate_json(cfg) if cfg else None)
        cfg = planner.config
        model = VehicleModel(wheelbase=cfg.vehicle.wheelbase, tau_delta=scn.steer_lag)
        tracker = make_tracker(scn, junction.ego_route, model, cfg.limits.a_perp_max)
        self.cav = CavStack(scn, planner, tracker)
        trust = {k: serialization.load_pem_public_key(v.encode()) for k, v in msg["trust"].items()}
        self.verifier = Verifier(trust)
        self.codec = make_codec(Path(msg["asn1"]) if msg.get("asn1") else None)
        self.decode_errors = 0
        self.token = msg.get("episode")

    def step(self, m: dict) -> dict:
        msgs = []
        t = float(m["t"])
        for env in m["env"]:
            ok = self.verifier.open(env, t)
            if ok is None:
                continue
            try:
                msgs.append(self.codec.decode(ok.payload))
            except CodecError:
                self.decode_errors += 1
        det = None
        if m["det"] is not None:
            lane, s, v = m["det"]
            det = EgoDetections(np.array(lane, dtype=str), np.array(s, float), np.array(v, float))
        x = np.array(m["x"], dtype=float)
        delta, a, info = self.cav.step(t, x, m["s"], m["d"], m["dpsi"], det, msgs)
        return {"kind": "step", "delta": delta, "a": a,
                "info": None if info is None else _info_to_wire(info)}  # fmt: skip

    def finish(self) -> dict:
        log = [asdict(r) for r in self.cav.control_log]
        stats = {**self.cav.stats(), "verifier": self.verifier.counts.as_dict(),
                 "vehicle_decode_errors": self.decode_errors}  # fmt: skip
        return {"kind": "finish", "log": log, "stats": stats}


class VehicleLoop:
    """The vehicle process's answers: :meth:`handle` takes a message of ``P/cav/in`` and gives
    the answer for ``P/cav/out``; ``stats`` counts the episodes and steps.

    A ``reset`` carries its episode's token: a reset with the token of the episode in hand (a
    retry by :class:`RemoteCav`, whose first attempt was answered too late) is answered
    again, without building the episode twice or counting it twice."""

    def __init__(self, junction: Junction) -> None:
        self.junction = junction
        self.episode: _Episode | None = None
        self.stats = {"episodes": 0, "steps": 0}
        self.ignored = {"bad_input": 0, "repeated": 0}
        self._last: tuple[tuple, bytes] | None = None  # (id, kind) and answer of the last step
        self.counters = None  # () -> dict: the process's input counters, in each finish answer

    def handle(self, data: bytes) -> bytes | None:
        """The answer to ``data``, None (no answer, counted) for what is not a message of the
        world."""
        try:
            m = msgspec.msgpack.decode(data)
        except msgspec.DecodeError:
            m = None
        if not isinstance(m, dict) or not isinstance(m.get("kind"), str):
            self.ignored["bad_input"] += 1
            return None
        kind, key = m["kind"], (m.get("id"), m["kind"])
        if kind in ("step", "finish") and self._last is not None and self._last[0] == key:
            self.ignored["repeated"] += 1  # a retry whose first answer was lost
            return self._last[1]
        out = self._answer(m)
        self._last = (key, out) if kind in ("step", "finish") and key[0] is not None else None
        return out

    def _answer(self, m: dict) -> bytes:
        try:
            kind = m["kind"]
            if kind == "reset":
                token = m.get("episode")
                if token is None or self.episode is None or self.episode.token != token:
                    self.episode = _Episode(self.junction, m)
                    self.stats["episodes"] += 1
                reply = {"kind": "ack"}
            elif self.episode is None:
                reply = {"kind": "error", "msg": "no episode (send reset first)"}
            elif kind == "step":
                reply = self.episode.step(m)
                self.stats["steps"] += 1
            elif kind == "finish":
                reply, self.episode = self.episode.finish(), None
                inputs = {**self.ignored, **(self.counters() if self.counters else {})}
                reply["stats"]["vehicle_inputs"] = inputs  # since the process started
            else:
                reply = {"kind": "error", "msg": f"unknown message kind {kind!r}"}
        except Exception as exc:  # report to the world, keep serving
            reply = {"kind": "error", "msg": f"{type(exc).__name__}: {exc}"[:300]}
        if isinstance(m, dict) and "id" in m:
            reply["id"] = m["id"]
        return _enc.encode(reply)


def serve_vehicle(p: ZenohParams, junction: Junction, idle_timeout: float = 60.0,
                  max_runtime: float = 3600.0,
                  control_trust: dict | None = None,
                  link_key: bytes | None = None) -> dict:  # fmt: skip
    """Run the vehicle loop (module docstring) until it ends; returns counters.
    ``control_trust``: the world's public key(s) ``{signer id: key}`` for ``P/control``;
    ``link_key``: the run's secret of the link MAC (None: plain ``P/cav/in`` and ``P/cav/out``)."""
    session = open_session(p)
    cav_in, cav_out = f"{p.prefix}/cav/in", f"{p.prefix}/cav/out"
    opener = None if link_key is None else LinkOpener(link_key, cav_in)
    sub_in, inbox = queue_subscriber(session, cav_in, INBOX_SIZE, accept=_maybe_request,
                                     opener=opener)  # fmt: skip
    sub_ctl, control = queue_subscriber(session, f"{p.prefix}/control")
    pub = SealedPublisher(session.declare_publisher(cav_out), cav_out,
                          None if link_key is None else LinkSealer(link_key))  # fmt: skip
    gate = ControlGate(control_trust or {})
    loop = VehicleLoop(junction)

    def mac() -> dict[str, int]:
        return {"bad_mac": 0 if opener is None else opener.bad_mac,
                "mac_replayed": 0 if opener is None else opener.replayed}  # fmt: skip

    loop.counters = lambda: {"cav_in_dropped": inbox.dropped, "not_a_request": inbox.refused,
                             **mac(), "control": gate.counts()}  # fmt: skip
    reason = "max_runtime"
    t0 = last = time.monotonic()
    try:
        while time.monotonic() - t0 < max_runtime:
            if shutdown_requested(control, gate, f"{p.prefix}/control"):
                reason = "shutdown"
                break
            try:
                data = inbox.get(timeout=0.05)
            except queue.Empty:
                data = None
            reply = None if data is None else loop.handle(data)
            if reply is None:  # nothing, or not the world's: not input
                if time.monotonic() - last > idle_timeout:
                    reason = "idle"
                    break
                continue
            last = time.monotonic()
            pub.put(reply)
    finally:
        for sub in (sub_in, sub_ctl):
            sub.undeclare()
        session.close()
    ignored = {**loop.ignored, "bad_input": loop.ignored["bad_input"] + inbox.refused}
    return {**loop.stats, **ignored, **mac(), "reason": reason, "control": gate.counts(),
            "queue_dropped": {"cav_in": inbox.dropped, "control": control.dropped}}  # fmt: skip


class RemoteCav:
    """The world's proxy of the vehicle process: the interface of
    :class:`cavplan.sim.cav.CavStack` that :func:`cavplan.sim.episode.run_episode` uses."""

    wants_raw = True  # give it the envelopes as delivered: it verifies them itself

    def __init__(
        self, world, scn: Scenario, trust_pem: dict[str, str], asn1: Path | None,
        config: PlannerConfig | None = None,
    ):  # fmt: skip
        self._world = world
        self._timeout = world.params.step_timeout
        self._log: list[SolveRecord] = []
        self._stats: dict = {}
        self._id = 0
        reset = {"kind": "reset", "scenario": scn.model_dump_json(), "trust": trust_pem,
                 "asn1": None if asn1 is None else str(asn1),
                 "config": None if config is None else config.model_dump_json(),
                 "episode": secrets.token_hex(8)}  # fmt: skip
        deadline = time.monotonic() + world.params.startup_timeout
        # The vehicle process may still be starting, or building the episode for longer than
        # a try waits: ask until it answers (a retry carries the same episode token).
        while True:
            try:
                self._call(reset, timeout=1.0)
                return
            except LinkError:
                if time.monotonic() > deadline:
                    raise

    def _call(self, msg: dict, timeout: float | None = None) -> dict:
        """Send ``msg`` and wait for the answer with its id (older answers and what is not an
        answer are skipped); sent again every :data:`RETRY_S` while unanswered."""
        self._id += 1
        data = _enc.encode({**msg, "id": self._id})
        self._world.pub_cav.put(data)
        now = time.monotonic()
        deadline, resend = now + (timeout or self._timeout), now + RETRY_S
        while True:
            now = time.monotonic()
            if now >= resend:
                self._world.pub_cav.put(data)
                resend = now + RETRY_S
            wait = min(deadline, resend) - now
            try:
                raw = self._world.cav_out.get(timeout=max(wait, 1e-3))
            except queue.Empty:
                if time.monotonic() >= deadline:
                    raise LinkError("the vehicle process did not answer") from None
                continue
            try:
                reply = msgspec.msgpack.decode(raw)
            except msgspec.DecodeError:
                continue
            if not isinstance(reply, dict) or reply.get("id") != self._id:
                continue
            if reply.get("kind") == "error":
                raise LinkError(f"vehicle process: {reply['msg']}")
            return reply

    def step(self, t, x, s_e, d_e, dpsi_e, det: EgoDetections | None, messages):
        if det is not None and det.objects is not None:
            raise LinkError("the oracle's perception runs in-process only")
        m = {"kind": "step", "t": float(t), "x": _arr(x), "s": float(s_e), "d": float(d_e),
             "dpsi": float(dpsi_e), "env": [bytes(e) for e in messages],
             "det": None if det is None else [[str(v) for v in det.lane], _arr(det.s),
                                               _arr(det.v)]}  # fmt: skip
        r = self._call(m)
        info = None if r["info"] is None else _info_from_wire(r["info"])
        return float(r["delta"]), float(r["a"]), info

    def finish(self) -> None:
        r = self._call({"kind": "finish"})
        self._log = [SolveRecord(**d) for d in r["log"]]
        self._stats = r["stats"]

    @property
    def control_log(self) -> list:
        if not self._stats:
            self.finish()
        return self._log

    def stats(self) -> dict:
        if not self._stats:
            self.finish()
        return self._stats
