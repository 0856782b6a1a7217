"""The MEC as a separate process over Eclipse Zenoh on loopback: the same decisions as the
in-process link, the fallback when the process is killed mid-manoeuvre, and forged or replayed
messages on the L_ext topic rejected and counted."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.services.remote import zenoh_run
from cavplan.services.zenoh_link import ZenohParams, open_session
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import parse_scenario
from cavplan.v2x.keys import generate_keys, load_private_key
from cavplan.v2x.security import Signer

PLANNER = Planner(load_builtin("occluded_yield_junction"), PlannerConfig())
P_MIN = PlannerConfig().risk.p_rel_min


def _free_endpoint() -> str:
    """A loopback TCP endpoint on a port the OS reports free (not the default 7447)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


ENDPOINT = _free_endpoint()


@pytest.fixture(scope="module")
def remote(tmp_path_factory):
    with zenoh_run(ENDPOINT, log_dir=tmp_path_factory.mktemp("mec"), prefix="cavplan-test") as r:
        yield r


def _capture(factory):
    """Wrap a transport factory so the test can see the episode's link."""
    made = []

    def make(link):
        made.append(factory(link))
        return made[-1]

    return make, made


def test_two_processes_give_the_same_decisions_as_the_in_process_link(remote):
    scn = parse_scenario("gap:duration=30")
    local = run_episode(scn, 1, PLANNER, record_frames=False)
    make, made = _capture(remote.transport(scn))
    net = run_episode(scn, 1, PLANNER, record_frames=False, transport=make)
    assert [p.behavior for p in net.plans] == [p.behavior for p in local.plans]
    assert [p.p_rel for p in net.plans] == [p.p_rel for p in local.plans]
    np.testing.assert_array_equal(net.state, local.state)
    counts = made[0].verifier.counts
    assert counts.accepted == net.link_stats["sent"] - net.link_stats["lost"] > 200
    assert counts.rejected == 0 and not made[0].dead


def test_three_processes_give_the_same_decisions_as_one(tmp_path):
    """World, MEC and vehicle (tracking, verification, p_rel, planner, NMPC) as three
    processes: bit-identical trajectory, decisions and NMPC iterations to the single
    process; the envelopes are verified on the vehicle."""
    scn = parse_scenario("follow:duration=28")
    local = run_episode(scn, 3, PLANNER, record_frames=False)
    with zenoh_run(_free_endpoint(), log_dir=tmp_path, prefix="cavplan-3p",
                   vehicle_process=True) as r:  # fmt: skip
        net = run_episode(scn, 3, PLANNER, record_frames=False, transport=r.transport(scn),
                          cav=r.cav(scn))  # fmt: skip
    np.testing.assert_array_equal(net.state, local.state)
    assert [p.behavior for p in net.plans] == [p.behavior for p in local.plans]
    assert [p.p_rel for p in net.plans] == [p.p_rel for p in local.plans]
    assert [c.iterations for c in net.control] == [c.iterations for c in local.control]
    assert net.link_stats["verifier"]["accepted"] == local.link_stats["sent"] > 200
    assert net.link_stats["received"] == local.link_stats["received"]
    log = (tmp_path / "vehicle.log").read_text()
    assert "1 episodes" in log and "stopped (shutdown)" in log


def test_mec_process_killed_mid_manoeuvre(tmp_path):
    """SIGKILL to the MEC process 14 s into a gap episode (the CAV ~9 m before the stop line):
    the link notices; the last L_ext stays in use until it is max_external_age = 2 s old (the
    virtual vehicle advancing at v_sl), then p_rel falls below p_rel_min and the CAV plans on
    its own perception, unless it is already past the comfort point of no return with a merge
    (then it holds the last L_ext, ``commit_hold``); it merges without a collision."""
    scn = parse_scenario("gap:duration=35")
    with zenoh_run(_free_endpoint(), log_dir=tmp_path, prefix="cavplan-kill") as r:
        make, made = _capture(r.transport(scn))
        stop = threading.Event()

        def killer():
            while not stop.is_set():
                if made and made[0].link.sent >= 140:  # MEC messages of 14 s
                    os.kill(r.process.pid, signal.SIGKILL)
                    return
                time.sleep(0.005)

        th = threading.Thread(target=killer, daemon=True)
        th.start()
        try:
            ep = run_episode(scn, 0, PLANNER, record_frames=False, transport=make)
        finally:
            stop.set()
            th.join(timeout=5)
        assert r.process.wait(timeout=10) == -signal.SIGKILL
    m = episode_metrics(ep, PLANNER)
    link = made[0]
    assert link.dead and link.timeouts == 1
    assert 135 <= ep.link_stats["sent"] <= 150
    assert not m["collision"] and m["outcome"] == "merged"
    assert m["p_rel_min"] < P_MIN
    env = PlannerConfig().environment
    t_dead = max(p.t for p in ep.plans if p.use_external and not p.held)
    assert 14.0 <= t_dead <= 14.5 + env.max_external_age
    # past the comfort point of no return the CAV holds that last L_ext (commit_hold) for
    # its merge, never longer than max_external_age + commit_hold after it was sent
    held = [p.t for p in ep.plans if p.held]
    assert held and all(t_dead < t <= 14.5 + env.max_external_age + env.commit_hold for t in held)


def test_forged_and_replayed_messages_on_the_lext_topic_are_rejected(remote, tmp_path):
    """An attacker on the Zenoh network publishes on the L_ext topic, every 50 ms, replays of
    envelopes it saw 0.3 s and 1 s earlier and a forgery (a ghost car, signed with its own key
    under the MEC's name): every one is rejected and counted, and the CAV merges as without
    the attack (p_rel stays above p_rel_min: nothing of the attacker reaches the planner)."""
    import msgspec

    from cavplan.environment.external import ExternalMessage
    from cavplan.environment.objects import ObjectState

    generate_keys(tmp_path, "mec")
    forger = Signer("mec", load_private_key(tmp_path / "mec.key.pem"))
    session = open_session(ZenohParams(connect=(ENDPOINT,)))
    pub = session.declare_publisher("cavplan-test/lext")
    seen: list[bytes] = []  # the MEC's envelopes as the world forwards them
    sent: set[bytes] = set()  # what the attacker put (the world forwards it too: not in seen)
    stop = threading.Event()

    def ghost_at(t_gen):
        return ObjectState("mec999", -15.0, -1.75, 0.0, 0.0, "external", t_gen)

    rounds = [0]

    def attacker():
        while not stop.is_set():
            time.sleep(0.05)
            if len(seen) < 12:
                continue
            t_gen = float(msgspec.msgpack.decode(seen[-1])[2])
            forged = forger.sign(remote.codec.encode(ExternalMessage(t_gen, 1, (ghost_at(t_gen),))),
                                 t_gen)  # fmt: skip
            sent.update((forged, seen[-4], seen[-11]))
            pub.put(seen[-4])  # replay of a recent message (0.3 s old: fresh, but seen)
            pub.put(seen[-11])  # replay of an old one (1 s: stale)
            pub.put(forged)
            rounds[0] += 1

    scn = parse_scenario("gap:duration=30")
    factory = remote.transport(scn)
    made = []

    def make(link):
        send = link.send

        def recording_send(raw, t):
            if raw.data not in sent:
                seen.append(raw.data)
            send(raw, t)

        link.send = recording_send
        made.append(factory(link))
        return made[-1]

    th = threading.Thread(target=attacker, daemon=True)
    th.start()
    try:
        ep = run_episode(scn, 2, PLANNER, record_frames=False, transport=make)
    finally:
        stop.set()
        th.join(timeout=5)
        session.close()
    c = made[0].verifier.counts
    # replays reach the verifier fresh or stale depending on how far the simulation ran ahead
    # of the wall clock (on a loaded machine, 5 of them fresh in one run): each kind is there;
    # each forgery fails its signature, each replay of the MEC's envelopes is replayed or
    # stale, and every attacker message was rejected but those still in flight at the end
    n = rounds[0]
    assert c.replayed >= 1 and c.stale >= 1, c
    assert n - 10 <= c.bad_signature <= n and 2 * n - 20 <= c.replayed + c.stale <= 2 * n, (c, n)
    assert 3 * n - 30 <= c.rejected <= 3 * n, (c, rounds)
    assert c.accepted >= 200
    m = episode_metrics(ep, PLANNER)
    assert not m["collision"] and m["outcome"] == "merged"
    assert m["p_rel_min"] >= P_MIN


@pytest.mark.parametrize("extra", [[], ["--no-vehicle-process"]])
def test_simulate_with_the_zenoh_link_from_the_command_line(extra, tmp_path, capsys):
    """`cavplan simulate --link zenoh [--no-vehicle-process]` starts the MEC (and by default
    the vehicle) process, runs, and reports the link."""
    import json

    from cavplan.cli import main

    with pytest.raises(SystemExit) as e:
        main(["simulate", "no_traffic:duration=6", "--seeds", "1", "--link", "zenoh",
              "--endpoint", _free_endpoint(), "--out", str(tmp_path), "--animate", "none",
              "--json", *extra])  # fmt: skip
    assert e.value.code == 0
    rows = json.loads(capsys.readouterr().out)["episodes"]
    link = rows[0]["link"]
    assert link["transport"] == "zenoh" and link["verifier"]["accepted"] >= 50
    assert (tmp_path / "mec.log").read_text().strip().endswith("stopped (shutdown)")
    assert (tmp_path / "vehicle.log").exists() == (extra == [])


@pytest.mark.parametrize(
    "args,needle",
    [(["--link", "radio"], "--link"), (["--keys", "k"], "need --link zenoh")],
)
def test_bad_link_arguments_exit_with_code_2(args, needle, capsys):
    from cavplan.cli import main

    with pytest.raises(SystemExit) as e:
        main(["simulate", "no_traffic", "--seeds", "1", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and len(err.strip().splitlines()) == 1


def test_vehicle_process_plans_with_the_configuration_it_is_sent():
    """The reset message carries the simulator's planner configuration to the vehicle
    process (default PlannerConfig() without one), e.g. commit_hold = 0."""
    import queue
    from types import SimpleNamespace

    import msgspec

    from cavplan.config import EnvironmentParams
    from cavplan.services.vehicle_service import RemoteCav, _Episode

    class World:  # the simulator's side of the link: records what RemoteCav publishes
        params = SimpleNamespace(step_timeout=1.0, startup_timeout=1.0)

        def __init__(self):
            self.sent, self.cav_out = [], queue.Queue()
            self.pub_cav = SimpleNamespace(put=self._put)

        def _put(self, data):
            msg = msgspec.msgpack.decode(data)
            self.sent.append(msg)
            self.cav_out.put(msgspec.msgpack.encode({"id": msg["id"], "kind": "ok"}))

    scn = parse_scenario("gap:duration=10")
    cfg = PlannerConfig(environment=EnvironmentParams(commit_hold=0.0))
    for config, expected in ((cfg, cfg), (None, PlannerConfig())):
        world = World()
        RemoteCav(world, scn, {}, None, config)
        (reset,) = world.sent
        assert _Episode(PLANNER.junction, reset).cav.planner.config == expected


def test_a_retried_reset_builds_the_episode_once():
    """RemoteCav retries a reset whose answer is late (here: the first answer is lost, as if it
    came after the try's 1 s): the vehicle loop answers the retry without building or counting
    the episode again. A new RemoteCav (another token) is a new episode; steps go on."""
    import queue
    from types import SimpleNamespace

    import msgspec

    from cavplan.services.vehicle_service import RemoteCav, VehicleLoop

    loop = VehicleLoop(PLANNER.junction)
    built = []

    class World:  # delivers each message to the loop; drops the answer to the first one
        params = SimpleNamespace(step_timeout=5.0, startup_timeout=30.0)

        def __init__(self):
            self.cav_out, self.sent = queue.Queue(), []
            self.pub_cav = SimpleNamespace(put=self._put)

        def _put(self, data):
            self.sent.append(msgspec.msgpack.decode(data))
            before = loop.episode
            reply = loop.handle(data)
            built.append(loop.episode is not before)
            if len(self.sent) > 1:
                self.cav_out.put(reply)

    scn = parse_scenario("gap:duration=10")
    world = World()
    cav = RemoteCav(world, scn, {}, None)
    assert [m["kind"] for m in world.sent] == ["reset", "reset"]
    assert world.sent[0]["episode"] == world.sent[1]["episode"]
    assert built == [True, False] and loop.stats == {"episodes": 1, "steps": 0}
    first = loop.episode
    RemoteCav(world, scn, {}, None)
    assert loop.stats["episodes"] == 2 and loop.episode is not first
    cav.finish()  # the loop answers for the episode in hand and drops it
    assert world.sent[-1]["kind"] == "finish" and loop.episode is None
    assert cav.stats()["verifier"]["accepted"] == 0
    # a reset without a token (an older world) is always a new episode
    old = {k: v for k, v in world.sent[0].items() if k != "episode"}
    for _ in range(2):
        loop.handle(msgspec.msgpack.encode(old))
    assert loop.stats["episodes"] == 4


@pytest.mark.parametrize(
    "fields,needle",
    [
        ({"connect": ("garbage",)}, "PROTOCOL/ADDRESS"),
        ({"listen": ("tcp/127.0.0.1:99999",)}, "port between 1 and 65535"),
        ({"connect": ("tcp/127.0.0.1:7447", "tcp/127.0.0.1")}, "port between"),
        ({"prefix": ""}, "must not be empty"),
        ({"prefix": "a//b"}, "empty chunks"),
        ({"prefix": "a/**"}, "wildcards"),
        ({"step_timeout": float("inf")}, "finite"),
        ({"startup_timeout": 0.0}, "greater than 0"),
    ],
)
def test_zenoh_params_refuse_what_zenoh_would_fail_on(fields, needle):
    """Bad endpoints, key prefixes and time-outs fail when the parameters are made, not when
    a session opens (the CLI reports the same reasons in one line)."""
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=needle):
        ZenohParams(**fields)
    assert ZenohParams(connect=(ENDPOINT,), prefix="cavplan/test").prefix == "cavplan/test"


def test_a_mec_copy_on_lext_before_its_sync_message_goes_on_once(tmp_path):
    """While the link is not waiting (the MEC given up, or a restarted MEC's first answers), the
    MEC's copy on P/lext can come before its sync message: it goes on as foreign, and the sync
    message's envelope is not sent again (a second copy would be refused as replayed). A copy
    that comes after its sync message is dropped as the MEC's own; either way the vehicle's
    verifier accepts each envelope once and refuses none."""
    from types import SimpleNamespace

    import msgspec

    from cavplan.services.zenoh_link import BoundedQueue, SyncMessage, ZenohLink
    from cavplan.v2x.keys import load_trust_store
    from cavplan.v2x.link import InfraDetections
    from cavplan.v2x.radio import LinkParams, SimulatedLink
    from cavplan.v2x.security import Verifier

    generate_keys(tmp_path, "mec")
    signer = Signer("mec", load_private_key(tmp_path / "mec.key.pem"))
    world = SimpleNamespace(
        params=ZenohParams(step_timeout=0.05), lext=BoundedQueue(), sync=BoundedQueue(),
        pub_det=SimpleNamespace(put=lambda data: None), dropped=lambda: {},
    )  # fmt: skip
    radio = SimulatedLink(LinkParams(), np.random.default_rng(0))
    verifier = Verifier(load_trust_store(tmp_path))
    link = ZenohLink(world, radio, verifier, codec=None)
    none = np.zeros(0)

    def batch(t: float) -> None:
        link.publish(InfraDetections(t, none.astype(int), none.astype(str), none, none, none))

    def answer(t: float, env: bytes) -> None:
        world.sync.put(msgspec.msgpack.encode(SyncMessage(t, True, 0, False, env)))

    batch(0.0)  # no MEC answers: given up
    assert link.dead and link.timeouts == 1
    envs = [signer.sign(b"L_ext %d" % i, 0.1 * i) for i in range(1, 5)]
    world.lext.put(envs[0])  # copy first, its sync message one batch later
    batch(0.1)
    answer(0.1, envs[0])
    batch(0.2)
    answer(0.2, envs[1])  # sync message first, its copy a batch later
    batch(0.3)
    world.lext.put(envs[1])
    batch(0.4)
    got = [verifier.check(raw.data, 0.45) for raw in radio.deliver(0.45)]
    assert len(got) == 2 and all(not isinstance(g, str) for g in got), got
    assert verifier.counts.accepted == 2 and verifier.counts.rejected == 0
    assert link.echo_first == 1 and link.foreign == 1
    assert link.stats()["echo_first"] == 1
