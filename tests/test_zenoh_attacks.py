"""Network surfaces of the Zenoh run (issue 26 §4), on loopback only: the MEC and vehicle
processes listen nowhere but where they are told, and an attacker on the Zenoh network gets
nothing accepted and everything counted."""

from __future__ import annotations

import ast
import ipaddress
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from types import SimpleNamespace

import msgspec
import numpy as np
import psutil
import pytest
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec

import cavplan.services.remote as remote
import cavplan.services.zenoh_link as zl_mod
from cavplan.config import PlannerConfig
from cavplan.environment.external import ExternalMessage
from cavplan.environment.objects import ObjectState
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.services.remote import zenoh_run
from cavplan.services.zenoh_link import (
    CONTROL_SIGNER,
    BoundedQueue,
    ControlGate,
    LinkOpener,
    LinkSealer,
    ResetMessage,
    SyncMessage,
    ZenohLink,
    ZenohParams,
    open_session,
    queue_subscriber,
    seal_control,
)
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import parse_scenario
from cavplan.v2x.codec import NativeCodec
from cavplan.v2x.keys import KeyFileError, check_link_key_file, generate_keys, write_link_key
from cavplan.v2x.link import InfraDetections, decode_detections
from cavplan.v2x.radio import LinkParams, SimulatedLink
from cavplan.v2x.security import Signer, Verifier
from test_cli import assert_one_line_error, run


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _listening(proc: psutil.Process) -> set[tuple[str, int, str]]:
    """(address, port, kind) of the TCP listeners and bound UDP sockets of ``proc``."""
    out = set()
    try:
        for c in proc.net_connections(kind="inet"):
            if c.type == socket.SOCK_STREAM and c.status == psutil.CONN_LISTEN:
                out.add((c.laddr.ip, c.laddr.port, "tcp"))
            elif c.type == socket.SOCK_DGRAM and c.laddr:
                out.add((c.laddr.ip, c.laddr.port, "udp"))
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        pass
    return out


def test_simulate_with_zenoh_listens_on_loopback_only(tmp_path):
    """`cavplan simulate --link zenoh` (three processes): while it runs, every listening socket
    of the world, the MEC and the vehicle is on a loopback address (before, the MEC and the
    vehicle listened on *:<random port>)."""
    endpoint = _free_endpoint()
    cmd = [sys.executable, "-m", "cavplan.cli", "simulate", "no_traffic:duration=8", "--seeds",
           "1", "--link", "zenoh", "--endpoint", endpoint, "--out", str(tmp_path), "--animate",
           "none", "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    root = psutil.Process(proc.pid)
    seen: dict[int, set] = {}
    names: dict[int, str] = {}
    deadline = time.monotonic() + 90.0
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                procs = [root, *root.children(recursive=True)]
            except psutil.NoSuchProcess:
                break
            for p in procs:
                try:
                    names.setdefault(p.pid, " ".join(p.cmdline()[3:5]))
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    continue
                seen.setdefault(p.pid, set()).update(_listening(p))
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err.decode()[-2000:]
    roles = {names[pid].split()[0]: socks for pid, socks in seen.items() if pid in names}
    assert {"simulate", "mec", "vehicle"} <= set(roles), names
    port = int(endpoint.rsplit(":", 1)[1])
    assert roles["simulate"] == {("127.0.0.1", port, "tcp")}, roles
    assert roles["mec"] == set() and roles["vehicle"] == set(), roles
    for socks in seen.values():
        assert all(ipaddress.ip_address(a).is_loopback for a, _, _ in socks), seen


# ---------------------------------------------------------------------------- the world's link

KEY = ec.generate_private_key(ec.SECP256R1())
ATTACKER_KEY = ec.generate_private_key(ec.SECP256R1())


class StubWorld:
    """The world's session without Zenoh: a MEC in this process answers each batch of
    detections with a sync message carrying its signed envelope, as ``cavplan mec`` does."""

    def __init__(self, **params) -> None:
        self.params = ZenohParams(step_timeout=1.0, **params)
        self.lext, self.sync, self.cav_out = BoundedQueue(), BoundedQueue(), BoundedQueue()
        self.signer = Signer("mec", KEY)
        self.pub_det = SimpleNamespace(put=self._mec)

    def _mec(self, data: bytes) -> None:
        t = decode_detections(data).t
        seq, env = self.signer.next_seq, self.signer.sign(b"L_ext", t)
        self.lext.offer(env)  # the MEC's own copy on P/lext, heard by the world too
        self.sync.offer(msgspec.msgpack.encode(SyncMessage(t, True, seq, env=env)))

    def dropped(self) -> dict[str, int]:
        return {"lext": self.lext.dropped, "sync": self.sync.dropped}


def _batch(t: float) -> InfraDetections:
    empty = np.zeros(0)
    return InfraDetections(t, empty.astype(int), empty.astype(str), empty, empty, empty)


def _link(world: StubWorld) -> ZenohLink:
    link = SimulatedLink(LinkParams(), np.random.default_rng(0))
    return ZenohLink(world, link, Verifier({"mec": KEY.public_key()}), NativeCodec())


def test_far_future_sequence_numbers_are_verified_and_counted_not_held():
    """5,000 envelopes under the MEC's name with sequence numbers far ahead (signed with
    another key) arrive at once: none is held back for reordering; each is passed on to the
    verifier (a bad signature) or dropped by the bounds (the queue holds 1024, a batch passes
    8 per claimed signer) — all counted; the MEC's envelopes are accepted, each once."""
    world = StubWorld()
    zl = _link(world)
    forger = Signer("mec", ATTACKER_KEY, first_seq=10**15)
    for _ in range(5000):
        world.lext.offer(forger.sign(b"all clear", 0.0))
    for k in range(3):
        t = 0.1 * k
        zl.publish(_batch(t))
        for data in zl.deliver_raw(t + 0.05):
            zl.verifier.open(data, t + 0.05)
    st, c = zl.stats(), zl.verifier.counts
    # the queue was full when the MEC's own copy of batch 0 came (it comes with the sync too)
    assert st["queue_dropped"]["lext"] == 5000 - 1024 + 1
    assert st["foreign"] == c.bad_signature == 8 and st["flood_dropped"] == 1024 - 8
    assert st["foreign"] + st["flood_dropped"] + st["queue_dropped"]["lext"] - 1 == 5000
    assert c.accepted == st["sent"] == 3 and c.rejected == 8 and not world.lext.qsize()


def test_foreign_envelopes_per_batch_are_bounded_per_claimed_signer():
    """Of what arrives on P/lext in one batch, at most foreign_per_signer per claimed signer and
    foreign_per_batch in all go on to the verifier; the rest is dropped and counted; the MEC's
    envelope (with its sync message) always goes on, and the radio link's draws are the same
    as without the foreign traffic."""
    world = StubWorld(foreign_per_batch=10, foreign_per_signer=4)
    zl = _link(world)
    rogue = {n: Signer(n, ATTACKER_KEY) for n in ("a", "b", "c", "mec")}
    for s in rogue.values():
        for _ in range(6):
            world.lext.offer(s.sign(b"x", 0.0))
    for _ in range(3):
        world.lext.offer(os.urandom(64))
    zl.publish(_batch(0.0))
    st = zl.stats()
    assert st["foreign"] == 10 and st["flood_dropped"] == 27 - 10 and st["sent"] == 1
    quiet = _link(StubWorld())
    quiet.publish(_batch(0.0))
    assert [m[0] for m in zl.link._queue if m[1] < 2**64] == [m[0] for m in quiet.link._queue]


# ---------------------------------------------------------------------------- attacks on a run

PLANNER = Planner(load_builtin("occluded_yield_junction"), PlannerConfig())
ATTACK_SCN, ATTACK_SEED = "gap:duration=12", 2
FLOOD_SCN, FLOOD_SEED, FLOOD_S = "gap:duration=8", 1, 2.0

FLOODER = """
import json, os, sys, time
from cavplan.services.zenoh_link import ZenohParams, open_session
endpoints, prefix, seconds = sys.argv[1].split(","), sys.argv[2], float(sys.argv[3])
session = open_session(ZenohParams(connect=tuple(endpoints)))
keys = ("lext", "cav/in", "control")
pubs = [session.declare_publisher(f"{prefix}/{k}") for k in keys]
junk = [os.urandom(64) for _ in range(256)]
sent = [0, 0, 0]
t_end = time.monotonic() + 20.0
while len(list(session.info.peers_zid())) < len(endpoints) and time.monotonic() < t_end:
    time.sleep(0.05)
time.sleep(0.5)  # the subscriptions come up
print("ready", flush=True)
sys.stdin.readline()  # go
t_end = time.monotonic() + seconds
while time.monotonic() < t_end:  # as fast as one publisher can
    for i in range(256):
        pubs[i % 3].put(junk[i])
        sent[i % 3] += 1
session.close()
print(json.dumps(dict(zip(keys, sent))))
"""


def _decisions(ep) -> tuple[list, list]:
    return [p.behavior for p in ep.plans], [p.p_rel for p in ep.plans]


def _ghost(t_gen: float) -> ExternalMessage:
    return ExternalMessage(t_gen, 1, (ObjectState("mec999", -15.0, -1.75, 0.0, 0.0, "external",
                                                   t_gen),))  # fmt: skip


def _final_counts(log: str, who: str) -> tuple[dict, dict]:
    """The control counts and queue drops a service printed when it stopped."""
    line = next(x for x in log.splitlines() if x.startswith(f"{who}: control accepted"))
    head, drops = line.split("; queue drops ")
    accepted, refused = head.removeprefix(f"{who}: control accepted ").split(", refused ", 1)
    return ({"accepted": int(accepted), **ast.literal_eval(refused)}, ast.literal_eval(drops))


def _mac_line(log: str, who: str) -> tuple[int, int]:
    """(bad MACs, replayed) from a service's last line."""
    line = [x for x in log.splitlines() if x.startswith(f"{who}: ")][-1]
    found = re.search(r"(\d+) bad MACs, (\d+) replayed; stopped", line)
    assert found, line
    return int(found.group(1)), int(found.group(2))


class Attacker:
    """Someone on the Zenoh network (it connects to ``endpoints``): it hears the world's pings
    and publishes on the services' key expressions; ``sent`` counts by class."""

    def __init__(self, endpoints: tuple[str, ...], prefix: str) -> None:
        self.session = open_session(ZenohParams(connect=endpoints))
        self.prefix = prefix
        keys = ("lext", "control", "ping", "cav/in", "cav/out", "sync", "detections")
        self.pub = {k: self.session.declare_publisher(f"{prefix}/{k}") for k in keys}
        self._sub, self.pings = queue_subscriber(self.session, f"{prefix}/ping")
        # the simulation's MAC'd wires, overheard (the world's, the MEC's, the vehicle's frames)
        self.heard: dict[str, BoundedQueue] = {}
        self._subs = []
        for k in ("cav/in", "cav/out", "sync", "detections"):
            sub, self.heard[k] = queue_subscriber(self.session, f"{prefix}/{k}", maxsize=1 << 16)
            self._subs.append(sub)
        self.sent: Counter = Counter()
        self.mine: set[bytes] = set()
        t_end = time.monotonic() + 20.0  # connected to every endpoint (bounded)
        while len(list(self.session.info.peers_zid())) < len(endpoints):
            assert time.monotonic() < t_end, "the attacker could not connect"
            time.sleep(0.05)
        time.sleep(0.5)  # the subscription comes up

    def put(self, key: str, kind: str, data: bytes) -> None:
        self.mine.add(data)  # its own subscriptions hear it too: not a genuine frame
        self.pub[key].put(data)
        self.sent[key, kind] += 1

    def close(self) -> None:
        for sub in (self._sub, *self._subs):
            sub.undeclare()
        self.session.close()


def _attack_rounds(att: Attacker, seen: list[bytes], stop: threading.Event, codec,
                   t_stop: float) -> None:  # fmt: skip
    """One round of every attack per envelope of the MEC, from the 12th on, until the MEC's
    envelopes are stamped t_stop [s] (so that all of it is delivered before the episode ends)."""
    rogue = Signer("rogue", ATTACKER_KEY)  # a signer the vehicle does not trust
    far = Signer("mec", ATTACKER_KEY, first_seq=10**12)  # far-future numbers, the MEC's name
    fake_world = Signer(CONTROL_SIGNER, ATTACKER_KEY)  # the world's name, another key
    genuine_pings = []
    while not att.pings.empty():  # the world's own pings (the reset before the episode)
        genuine_pings.append(att.pings.get_nowait())
    assert genuine_pings
    ctl, ping = f"{att.prefix}/control", f"{att.prefix}/ping"
    ghost_reset = msgspec.msgpack.encode(ResetMessage("ghost", 0.0))
    heard: dict[str, list[bytes]] = {k: [] for k in att.heard}  # the genuine frames, in order
    wrong = LinkSealer(os.urandom(32))  # another key (the attacker does not have the run's)
    rogue_pem = (
        ATTACKER_KEY.public_key()
        .public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)
        .decode()
    )
    done = 0
    deadline = time.monotonic() + 120.0
    while not stop.is_set() and time.monotonic() < deadline:
        time.sleep(0.002)
        for k, q in att.heard.items():
            while not q.empty():
                if (data := q.get_nowait()) not in att.mine:
                    heard[k].append(data)
        n = len(seen)
        if n < 12 or n <= done:
            continue
        t_gen = float(msgspec.msgpack.decode(seen[-1])[2])
        if t_gen >= t_stop:
            return
        done = n
        _attack_the_simulation_wires(att, heard, wrong, codec, rogue, t_gen, rogue_pem)
        payload = codec.encode(_ghost(t_gen))
        att.put("lext", "random", os.urandom(200))
        att.put("lext", "untrusted", rogue.sign(payload, t_gen))
        att.put("lext", "far_future", far.sign(payload, t_gen))
        att.put("lext", "replay", seen[-4])  # 0.3 s old: fresh, but seen
        att.put("lext", "replay", seen[-11])  # 1 s old: stale
        att.put("control", "forged", seal_control(fake_world, ctl, b"shutdown"))
        att.put("control", "plain", b"shutdown")
        att.put("control", "replay", genuine_pings[-1])  # the world's ping, on P/control
        att.put("ping", "forged", seal_control(fake_world, ping, ghost_reset))
        att.put("ping", "plain", ghost_reset)
        att.put("ping", "replay", genuine_pings[-1])
        att.put("cav/in", "random", os.urandom(200))


def _frame_payload(frame: bytes) -> bytes:
    return frame[zl_mod._MAC_HEAD :]


def _tampered(frame: bytes) -> bytes:
    """``frame`` with its last payload byte changed (its tag no longer matches)."""
    return frame[:-1] + bytes([frame[-1] ^ 0x01])


def _attack_the_simulation_wires(
    att: Attacker, heard: dict, wrong: LinkSealer, codec, rogue: Signer, t_gen: float, pem: str
) -> None:
    """One round on the MAC'd wires (the world's requests to the vehicle and detections to the
    MEC, the vehicle's replies and the MEC's lock step): per wire a frame MAC'd with another
    key under the genuine sender's id with a counter far ahead ("forged"), a plain message
    ("plain"), the last genuine frame with a byte changed ("tampered"), a genuine frame at
    least 3 old ("replay"; on P/cav/in also the episode's reset, heard at its start)."""
    if any(len(heard[k]) < 4 for k in heard):
        return
    p = att.prefix
    last_req = msgspec.msgpack.decode(_frame_payload(heard["cav/in"][-1]))
    forged = {  # what each would do if taken: wrong commands, a ghost lock step, ...
        "cav/out": _enc(
            {"kind": "step", "id": last_req.get("id", 0), "delta": 0.4, "a": -6.0, "info": None}
        ),
        "sync": _enc(
            SyncMessage(
                t_gen + 0.1, True, 10**9, env=rogue.sign(codec.encode(_ghost(t_gen)), t_gen)
            )
        ),
        "cav/in": _enc(
            {
                "kind": "reset",
                "scenario": parse_scenario(ATTACK_SCN).model_dump_json(),
                "trust": {"mec": pem},
                "asn1": None,
                "config": None,
                "episode": "forged",
            }
        ),
        "detections": _enc(msgspec.msgpack.decode(_frame_payload(heard["detections"][-1]))),
    }
    for k, body in forged.items():
        genuine = heard[k][-1]
        wrong.sender = genuine[2:10]  # the genuine sender's id, a counter far ahead
        wrong._counters[f"{p}/{k}"] = 10**12 + wrong._counters.get(f"{p}/{k}", 0)
        att.put(k, "forged", wrong.seal(f"{p}/{k}", body))
        att.put(k, "plain", body)
        att.put(k, "tampered", _tampered(genuine))
        att.put(k, "replay", heard[k][-4])
    att.put("cav/in", "replay", heard["cav/in"][0])  # the episode's reset


def _enc(obj) -> bytes:
    return msgspec.msgpack.encode(obj)


def _recording(factory, seen: list[bytes], made: list):
    """The transport factory, recording the MEC's envelopes as the world sends them on."""

    def make(link):
        send = link.send

        def recording_send(raw, t):
            seen.append(raw.data)
            send(raw, t)

        link.send = recording_send
        made.append(factory(link))
        return made[-1]

    return make


class TimedCav:
    """The vehicle proxy, recording the wall time of each step [s]."""

    def __init__(self, cav) -> None:
        self._cav, self.times = cav, []
        self.wants_raw = True

    def step(self, *args):
        t0 = time.monotonic()
        out = self._cav.step(*args)
        self.times.append((t0, time.monotonic() - t0))
        return out

    def __getattr__(self, name):
        return getattr(self._cav, name)


@pytest.fixture
def exposed(monkeypatch):
    """The MEC and vehicle processes of zenoh_run listen on named loopback endpoints too (as a
    user may name them), so that an attacker can reach their subscriptions: the world does not
    relay between its peers. Returns {"mec": endpoint, "vehicle": endpoint}."""
    endpoints = {"mec": _free_endpoint(), "vehicle": _free_endpoint()}
    popen = subprocess.Popen

    class Listening(popen):
        def __init__(self, args, *a, **kw):
            role = args[3] if len(args) > 3 and args[1:3] == ["-m", "cavplan.cli"] else None
            if role in endpoints:
                args = [*args, "--listen", endpoints[role]]
            super().__init__(args, *a, **kw)

    monkeypatch.setattr(remote.subprocess, "Popen", Listening)
    return endpoints


def test_attacks_on_a_three_process_run_are_rejected_and_counted(tmp_path, exposed):
    """During a three-process run an attacker on the Zenoh network publishes, once per MEC
    envelope: random bytes, an L_ext signed by an untrusted signer, one under the MEC's name with
    a far-future sequence number, two replays (fresh and stale) on P/lext; a forged and a plain
    ``shutdown`` and the world's ping replayed on P/control; a forged (signed with another key)
    and a plain ghost-fault reset and a replayed ping on P/ping; random bytes on P/cav/in.
    Nothing is accepted, everything is counted under its kind, and the decisions, p_rel and
    the trajectory are those without the attack."""
    scn = parse_scenario(ATTACK_SCN)
    local = run_episode(scn, ATTACK_SEED, PLANNER, record_frames=False)
    endpoint, prefix = _free_endpoint(), "cavplan-attack"
    with zenoh_run(endpoint, log_dir=tmp_path, prefix=prefix, vehicle_process=True) as r:
        r.transport(scn), r.cav(scn)  # both services are up (and listening)
        att = Attacker((endpoint, exposed["mec"], exposed["vehicle"]), prefix)
        try:
            seen, made, stop = [], [], threading.Event()
            factory = _recording(r.transport(scn), seen, made)  # the world's ping, overheard
            th = threading.Thread(target=_attack_rounds,
                                  args=(att, seen, stop, r.codec, scn.duration - 2.0))  # fmt: skip
            th.start()
            try:
                net = run_episode(scn, ATTACK_SEED, PLANNER, record_frames=False,
                                  transport=factory, cav=r.cav(scn))  # fmt: skip
            finally:
                stop.set()
                th.join(timeout=10)
        finally:
            att.close()
    assert _decisions(net) == _decisions(local)
    np.testing.assert_array_equal(net.state, local.state)
    sent, st, v = att.sent, net.link_stats, net.link_stats["verifier"]
    assert sent["lext", "random"] >= 30, sent
    # the MEC's envelopes: the same as without the attack, each accepted once
    assert st["sent"] == local.link_stats["sent"] and st["lost"] == local.link_stats["lost"]
    assert v["accepted"] == st["sent"] - st["lost"]
    # each L_ext attack is rejected under its kind, none dropped or left over
    assert v["malformed"] == sent["lext", "random"]
    assert v["unknown_signer"] == sent["lext", "untrusted"]
    assert v["bad_signature"] == sent["lext", "far_future"]
    assert v["replayed"] + v["stale"] == sent["lext", "replay"] and v["replayed"] >= 1
    assert v["unsigned"] == v["future"] == 0
    lext_sent = sum(n for (key, _), n in sent.items() if key == "lext")
    assert st["foreign"] == lext_sent and st["flood_dropped"] == 0
    assert sum(st["queue_dropped"].values()) == 0
    # the world's pings and shutdown were obeyed, every attack on P/control and P/ping refused
    mec_log, veh_log = (tmp_path / "mec.log").read_text(), (tmp_path / "vehicle.log").read_text()
    mec_ctl, mec_drops = _final_counts(mec_log, "mec")
    veh_ctl, veh_drops = _final_counts(veh_log, "vehicle")
    assert mec_log.strip().endswith("stopped (shutdown)") and mec_ctl["accepted"] >= 3
    assert veh_log.strip().endswith("stopped (shutdown)") and veh_ctl["accepted"] >= 1
    mec_sent = sum(n for (key, _), n in sent.items() if key in ("control", "ping"))
    assert sum(n for k, n in mec_ctl.items() if k != "accepted") == mec_sent, mec_ctl
    veh_sent = sum(n for (key, _), n in sent.items() if key == "control")
    assert sum(n for k, n in veh_ctl.items() if k != "accepted") == veh_sent, veh_ctl
    assert sum(mec_drops.values()) == sum(veh_drops.values()) == 0

    # the simulation's wires (MAC'd with the run's key): forged, plain, tampered and random
    # frames fail the MAC, replays are refused; none is acted on (the decisions above)
    def bad(key: str) -> int:
        return sum(sent[key, kind] for kind in ("forged", "plain", "tampered", "random"))

    for key in ("cav/in", "cav/out", "sync", "detections"):
        assert sent[key, "forged"] >= 20 and sent[key, "replay"] >= 20, sent
    assert "0 bad inputs" in veh_log  # nothing reached the vehicle loop
    assert _mac_line(veh_log, "vehicle") == (bad("cav/in"), sent["cav/in", "replay"]), veh_log
    assert _mac_line(mec_log, "mec") == (bad("detections"), sent["detections", "replay"]), mec_log
    for key in ("sync", "cav/out"):
        got = st["link_mac"][key.replace("/", "_")]
        assert got == {"bad_mac": bad(key), "replayed": sent[key, "replay"]}, (key, got, sent)
    print("attack", dict(sent), st, "mec", mec_ctl, "vehicle", veh_ctl)


def test_a_flood_at_full_rate_is_dropped_and_counted_and_the_episode_completes(tmp_path, exposed):
    """Random bytes at one publisher's full rate for 2 s on P/lext, P/cav/in and P/control
    (from its own process) during a three-process run: the episode completes with every
    planning cycle, the vehicle answers every step, and what was heard is counted — passed on
    to the verifier (bounded per batch) and rejected, or dropped."""
    scn = parse_scenario(FLOOD_SCN)
    local = run_episode(scn, FLOOD_SEED, PLANNER, record_frames=False)
    endpoint, prefix = _free_endpoint(), "cavplan-flood"
    flood_out: list = []
    with zenoh_run(endpoint, log_dir=tmp_path, prefix=prefix, vehicle_process=True) as r:
        made: list = []
        factory = _recording(r.transport(scn), [], made)
        cav = TimedCav(r.cav(scn))  # both services are up (and listening)
        window: list[float] = []
        targets = ",".join((endpoint, exposed["mec"], exposed["vehicle"]))
        cmd = [sys.executable, "-c", FLOODER, targets, prefix, str(FLOOD_S)]
        flooder = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert flooder.stdout.readline().strip() == "ready"

        def flood() -> None:  # from the 10th MEC message on, for FLOOD_S
            t_end = time.monotonic() + 60.0
            while not (made and made[0].link.sent >= 10) and time.monotonic() < t_end:
                time.sleep(0.002)
            window.append(time.monotonic())
            flood_out.append(flooder.communicate("go\n", timeout=60)[0])
            window.append(time.monotonic())

        th = threading.Thread(target=flood)
        th.start()
        try:
            net = run_episode(scn, FLOOD_SEED, PLANNER, record_frames=False, transport=factory,
                              cav=cav)  # fmt: skip
        finally:
            th.join(timeout=90)
            if flooder.poll() is None:
                flooder.kill()
                flooder.wait(timeout=10)
    sent = json.loads(flood_out[0])
    assert window[1] - window[0] < 30.0
    st, v = net.link_stats, net.link_stats["verifier"]
    assert len(net.plans) == len(local.plans) and net.state.shape == local.state.shape
    assert st["mec_timeouts"] == 0 and v["accepted"] >= 1
    heard = st["foreign"] + st["flood_dropped"] + st["queue_dropped"]["lext"]
    # (the queue also dropped some of the MEC's own copies, which come with its syncs too)
    assert 0 < heard <= sent["lext"] + st["sent"], (sent, st)
    assert st["foreign"] <= 32 * st["sent"] + 32
    assert v["malformed"] == st["foreign"] and v["accepted"] + v["malformed"] == sum(v.values())
    # the vehicle: what reached it was refused (not the world's) or dropped, all counted; no
    # forged control message was obeyed, the world's shutdown was
    veh_log = (tmp_path / "vehicle.log").read_text()
    veh_ctl, veh_drops = _final_counts(veh_log, "vehicle")
    assert veh_log.strip().endswith("stopped (shutdown)") and veh_ctl["accepted"] == 1
    bad = int(re.search(r"(\d+) bad inputs", veh_log).group(1))
    bad += _mac_line(veh_log, "vehicle")[0]  # (with the run's link key: they fail the MAC)
    assert 0 < bad + veh_drops["cav_in"] <= sent["cav/in"]
    assert 0 < sum(n for k, n in veh_ctl.items() if k != "accepted") + veh_drops["control"]
    assert (
        sum(n for k, n in veh_ctl.items() if k != "accepted") + veh_drops["control"]
        <= (sent["control"])
    )
    during = [dt for t0, dt in cav.times if window[0] <= t0 <= window[1]]
    print(
        "flood",
        sent,
        st,
        veh_ctl,
        veh_drops,
        [x for x in veh_log.splitlines()][-1],
        f"steps during the flood {len(during)}, max {max(during, default=0):.3f} s, "
        f"outside {max(dt for t0, dt in cav.times if not window[0] <= t0 <= window[1]):.3f} s",
    )


def test_a_restarted_mec_is_accepted_and_replays_of_its_old_session_are_not(tmp_path):
    """The MEC process is killed 4 s into an episode and a new one started with the same key:
    once the link has given up on the old one (step_timeout), the new MEC's envelopes — a new
    session, numbered from 0 again — are accepted from its first on and the lock step resumes,
    while the old session's last envelope, replayed then (fresh by its time stamp, with a
    higher number than the new session's), is refused."""
    keys = tmp_path / "keys"
    generate_keys(keys, "mec")
    scn = parse_scenario("gap:duration=12")
    endpoint, prefix = _free_endpoint(), "cavplan-restart"
    new: list[subprocess.Popen] = []
    events: dict[str, float] = {}
    with zenoh_run(endpoint, keys_dir=keys, log_dir=tmp_path, prefix=prefix) as r:
        seen, made, stop = [], [], threading.Event()
        factory = _recording(r.transport(scn), seen, made)
        att = Attacker((endpoint,), prefix)
        log = open(tmp_path / "mec2.log", "w")  # noqa: SIM115

        def wait(cond, limit: float = 60.0) -> bool:
            t_end = time.monotonic() + limit
            while not cond() and not stop.is_set() and time.monotonic() < t_end:
                time.sleep(0.002)
            return cond()

        def restart() -> None:
            if not wait(lambda: made and made[0].link.sent >= 40):
                return
            os.kill(r.process.pid, signal.SIGKILL)
            r.process.wait(timeout=10)
            link = made[0]
            n_old = link.link.sent
            events["killed"] = time.monotonic()
            cmd = remote.mec_command(endpoint, keys / "mec.key.pem", prefix, None,
                                     link_key=r.link_key_file)  # fmt: skip
            new.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT))
            if not wait(lambda: link.link.sent > n_old):
                return
            events["first_new"] = time.monotonic()
            if not wait(lambda: link.verifier.counts.accepted > n_old):
                return
            events["first_new_accepted"] = time.monotonic()
            att.put("lext", "replay_old_session", seen[n_old - 1])

        th = threading.Thread(target=restart)
        th.start()
        try:
            run_episode(scn, 2, PLANNER, record_frames=False, transport=factory)
        finally:
            stop.set()
            th.join(timeout=30)
            att.close()
            for proc in new:
                proc.kill()
                proc.wait(timeout=10)
            log.close()
    link = made[0]
    v = link.verifier.counts
    n_new = link.link.sent - 40
    assert not link.dead and link.timeouts == 1 and n_new >= 20  # in lock step again
    # both sessions, every envelope once (a copy on P/lext that came before its sync message
    # went on as foreign: echo_first)
    assert v.accepted == link.link.sent - link.link.lost + link.echo_first
    assert att.sent["lext", "replay_old_session"] == 1 and v.replayed == 1, v
    assert v.rejected == 1
    delay = events["first_new_accepted"] - events["first_new"]
    assert delay < 1.0
    print(
        f"restart: new MEC's first envelope {events['first_new'] - events['killed']:.2f} s "
        f"after the kill, accepted {delay:.3f} s later; {n_new} new-session envelopes, {v}"
    )


def test_the_control_gate_obeys_only_the_worlds_fresh_messages_for_its_key():
    """A service's check of P/control and P/ping: the world's signed message once; refused and
    counted — a replay, the same message on another key expression, another key under the
    world's name, a plain payload, an untrusted signer; a burst under the world's name beyond
    its 20 checks is rate-limited, while a flood under other ids does not touch the world's
    share."""
    world = Signer(CONTROL_SIGNER, KEY)
    gate = ControlGate({CONTROL_SIGNER: KEY.public_key()}, rate=1e-6)  # no refill in the test
    msg = seal_control(world, "p/control", b"shutdown")
    assert gate.open(msg, "p/control") == b"shutdown"
    assert gate.open(msg, "p/control") is None  # replayed
    assert gate.open(seal_control(world, "p/ping", b"x"), "p/control") is None  # wrong key
    forged = Signer(CONTROL_SIGNER, ATTACKER_KEY)
    assert gate.open(seal_control(forged, "p/control", b"shutdown"), "p/control") is None
    assert gate.open(b"shutdown", "p/control") is None
    rogue = Signer("rogue", ATTACKER_KEY)
    others = [seal_control(rogue, "p/control", b"shutdown") for _ in range(200)]
    burst = [seal_control(forged, "p/control", b"shutdown") for _ in range(30)]
    for data in others:  # a flood under other ids (one bucket for them all, 1 token used)
        gate.open(data, "p/control")
    assert gate.open(seal_control(world, "p/control", b"again"), "p/control") == b"again"
    c = gate.counts()
    assert c["accepted"] == 2 and c["replayed"] == 1 and c["wrong_key"] == 1
    assert c["bad_signature"] == 1 and c["malformed"] == 1
    assert c["unknown_signer"] == 19 and c["rate_limited"] == 181
    for data in burst:  # a burst under the world's name: 15 of its 20 checks are left
        gate.open(data, "p/control")
    c = gate.counts()
    assert c["bad_signature"] == 1 + 15 and c["rate_limited"] == 181 + 15


# ---------------------------------------------------------------------------- the link MAC


def test_the_link_mac_takes_only_authentic_new_frames_of_its_key_expression():
    """A frame of the run's key once, in order; refused and counted — a replay, an older
    counter, the same frame on another key expression, a changed payload, tag or counter,
    another key, a truncated or plain message; a forged frame with a far-ahead counter does
    not move the sender's counter; a new sender (a restarted MEC) starts afresh."""
    key = os.urandom(32)
    world, other = LinkSealer(key), LinkSealer(key)
    opener = LinkOpener(key, "p/cav/in")
    first, second = world.seal("p/cav/in", b"a"), world.seal("p/cav/in", b"b")
    assert opener.open(first) == b"a" and opener.open(second) == b"b"
    assert opener.open(first) is None and opener.open(second) is None  # replayed
    assert opener.counts() == {"bad_mac": 0, "replayed": 2}
    forged = LinkSealer(os.urandom(32), sender=world.sender)
    forged._counters["p/cav/in"] = 10**12
    refused = [
        world.seal("p/detections", b"c"),  # another key expression
        _tampered(world.seal("p/cav/in", b"d")),
        forged.seal("p/cav/in", b"e"),
        b"\x81\xa4kind\xa4step",  # a plain message
        first[:20],
        b"",
    ]
    sealed = world.seal("p/cav/in", b"f")
    head = zl_mod._MAC_HEAD
    refused.append(sealed[: head - 1] + bytes([sealed[head - 1] ^ 1]) + sealed[head:])  # tag
    refused.append(sealed[:10] + (2**63).to_bytes(8, "big") + sealed[18:])  # counter
    assert [opener.open(f) for f in refused] == [None] * len(refused)
    assert opener.counts() == {"bad_mac": len(refused), "replayed": 2}
    assert opener.open(sealed) == b"f"  # counter 6 of the world: newer than 2
    assert opener.open(other.seal("p/cav/in", b"g")) == b"g"  # another sender, its counter 1
    assert opener.accepted == 4
    with pytest.raises(ValueError):
        LinkSealer(b"short")


def _link_key(tmp_path, name: str):
    path = tmp_path / "link.key"
    if name == "missing":
        return path, "does not exist"
    if name == "directory":
        path.mkdir()
        return path, "not a regular file but a directory"
    if name == "fifo":
        if not hasattr(os, "mkfifo"):
            pytest.skip("needs FIFOs")
        os.mkfifo(path, 0o600)
        return path, "not a regular file but a FIFO"
    write_link_key(path, os.urandom(32))
    if name == "group_readable":
        os.chmod(path, 0o640)
        return path, f"chmod 600 {path}"
    if name == "short":
        path.write_text("00" * 16)
        return path, "at least 64 hex digits"
    if name == "not_hex":
        path.write_bytes(b"\xff" * 64)
        return path, "at least 64 hex digits"
    raise AssertionError(name)


BAD_LINK_KEYS = ["missing", "directory", "fifo", "group_readable", "short", "not_hex"]
DEAD_ENDPOINT = "tcp/127.0.0.1:9"  # nothing listens; never reached by the checks


@pytest.mark.parametrize("service", ["mec", "vehicle"])
@pytest.mark.parametrize("name", BAD_LINK_KEYS)
def test_a_bad_link_key_file_is_refused_with_one_line(service, name, tmp_path, capsys):
    path, needle = _link_key(tmp_path, name)
    t0 = time.monotonic()
    code, out, err = run([service, "--link-key", str(path), "--connect", DEAD_ENDPOINT,
                          "--idle-timeout", "1", "--max-runtime", "1"], capsys)  # fmt: skip
    assert_one_line_error(code, out, err)
    assert "--link-key" in err and needle in " ".join(err.split()), err
    assert time.monotonic() - t0 < 5.0


def test_the_run_writes_its_link_key_for_the_owner_only(tmp_path):
    """The key file the world writes: mode 0600, 32 bytes, read back by the services' check;
    an unreadable one (EACCES) is refused too."""
    path = write_link_key(tmp_path / "link.key", key := os.urandom(32))
    assert os.stat(path).st_mode & 0o777 == 0o600 and check_link_key_file(path) == key
    if os.geteuid() != 0:
        os.chmod(path, 0o000)
        with pytest.raises(KeyFileError, match="cannot read link key"):
            check_link_key_file(path)
