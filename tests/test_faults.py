"""The fault classes of the external path (:mod:`cavplan.v2x.faults`): link faults of the
simulated radio link, the secured in-process link under replay and forgery, the MEC faults
``nan`` and ``garbage``, the sensor-noise class, the campaign's class bookkeeping, and every
class in the closed loop.

Independent truths: the same link without fault and with the same seed (a fault changes
nothing before its start); binomial bounds for the loss and spike rates; the documented bounds
of the stale and out-of-order latencies, measured by probing ``deliver`` on a 1 ms clock; the
same in-process link without attacker (the genuine deliveries) and the number of messages the
attacker sent; a hand-made L_ext of two cars on the straight eastbound target lane; the number
of infrastructure ticks before the fault starts; and the healthy episode of the same seed.
Units: SI (m, s, m/s).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.environment.external import ExternalMessage, ExternalReceiver
from cavplan.environment.objects import EgoState, LanePrediction, ObjectState, PlanningInput
from cavplan.environment.relevance import extract_relevant_objects
from cavplan.environment.reliability import ReliabilityEstimator
from cavplan.longitudinal.candidates import time_grid
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode, world_sensors
from cavplan.sim.perception import SensorParams
from cavplan.sim.scenario import BUILTIN
from cavplan.sim.sensing import EgoPerceptionParams, default_infra_sensors
from cavplan.studies import campaign
from cavplan.v2x.faults import (
    FORGE_AHEAD,
    LINK_FAULTS,
    LOSS,
    MEC_FAULTS,
    REORDER_MAX,
    REPLAY_DELAY,
    SPIKE,
    SPIKE_P,
    STALE_DELAY,
    LinkFaultSpec,
    apply_fault,
)
from cavplan.v2x.link import Attacker, InfraDetections, InProcessLink, MecFaultSpec, SecureChannel
from cavplan.v2x.mec import MecServer
from cavplan.v2x.radio import LinkParams, SimulatedLink
from test_v2x_codec import assert_exact  # noqa: E402  (one bit-exact comparison)

J = load_builtin("occluded_yield_junction")
LANES = {"target": J.target_lane, "opposite": J.opposite_lane}
S_MERGE = J.s_exit + J.target_offset  # merge point on the target lane [m]
P_MIN = PlannerConfig().risk.p_rel_min
PROBE = 1000  # probes per second of the link clock (1 ms)


# ---------------------------------------------------------------------------- helpers


def _car(name: str, s: float, t: float, v: float = 8.0) -> ObjectState:
    """An external object at arc length s [m] of the target lane, with a lane prediction."""
    c = J.target_lane.centre
    x, y = float(np.interp(s, c.s, c.xy[:, 0])), float(np.interp(s, c.s, c.xy[:, 1]))
    yaw = float(np.interp(s, c.s, c.heading))
    tau = np.arange(0.0, 10.01, 0.1)
    pred = LanePrediction("target", tau, s + v * tau, 0.3 + 0.1 * tau)
    return ObjectState(name, x, y, yaw, v, "external", t, sigma_pos=0.3, sigma_v=0.3,
                       prediction=pred)  # fmt: skip


def _drive_link(kind: str, n: int, start: float, seed: int, params: LinkParams):
    """Send message i (seq i + 1, stamp t) at t = i/10 s for i < n and probe ``deliver``
    every 1 ms until 2 s after the last one. Returns the link, the latency [s] of each
    delivered seq (measured: at most 1 ms above the true one) and the delivery order."""
    link = SimulatedLink(params, np.random.default_rng(seed), LinkFaultSpec(kind, start))
    latency: dict[int, float] = {}
    order: list[int] = []
    step = PROBE // 10
    for k in range(n * step + 2 * PROBE):
        t = k / PROBE
        if k % step == 0 and k // step < n:
            link.send(ExternalMessage(t, k // step + 1, ()), t)
        for m in link.deliver(t):
            assert m.seq not in latency, "delivered twice"
            latency[m.seq] = t - m.stamp
            order.append(m.seq)
    return link, latency, order


N_PRE, N_POST = 500, 2000  # messages before and after the fault starts
START = N_PRE / 10.0  # [s]: message N_PRE + 1 is the first one sent at or after the start
PARAMS = LinkParams(latency_min=0.010, latency_max=0.030, loss=0.1)


@cache
def _link_run(kind: str):
    return _drive_link(kind, N_PRE + N_POST, START, 7, PARAMS)


def _post(latency: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
    """(latencies of the delivered messages sent after the start, lost mask of those)."""
    seqs = np.arange(N_PRE + 1, N_PRE + N_POST + 1)
    lost = np.array([s not in latency for s in seqs])
    return np.array([latency[s] for s in seqs if s in latency]), lost


def _within_4_sigma(k: int, n: int, p: float) -> bool:
    return abs(k - n * p) <= 4.0 * np.sqrt(n * p * (1.0 - p))


# ---------------------------------------------------------------------------- link faults

KINDS = [k for k in LINK_FAULTS if k != "none"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_link_fault_changes_nothing_before_its_start(kind):
    """Same seed, messages sent before the start: the same messages lost and the same
    latencies as on the link without fault (a fault may draw extra numbers only after it
    started, so the streams agree up to there)."""
    _, ref, _ = _link_run("none")
    _, got, _ = _link_run(kind)
    pre = range(1, N_PRE + 1)
    assert [s in got for s in pre] == [s in ref for s in pre]
    assert [got[s] for s in pre if s in got] == [ref[s] for s in pre if s in ref]
    lost = sum(s not in ref for s in pre)
    assert 0 < lost < N_PRE  # the reference itself loses (loss = 0.1), so the check has teeth


@pytest.mark.parametrize("kind", ["replayed", "forged"])
def test_attacker_kinds_leave_the_link_itself_unchanged(kind):
    """``replayed`` and ``forged`` are the attacker's (InProcessLink); the radio link carries
    the genuine traffic as without fault, after the start too."""
    link, got, order = _link_run(kind)
    ref_link, ref, ref_order = _link_run("none")
    assert got == ref and order == ref_order and link.lost == ref_link.lost


def test_loss_fault_loses_half_the_messages_after_its_start():
    """Bernoulli(LOSS = 0.5) per message from the start, independent of the link's own loss:
    the lost count of 2000 messages within ±4σ of 2000 · (1 − (1 − loss)(1 − 0.5)); the
    latencies stay in the link's range."""
    link, got, _ = _link_run("loss")
    lat, lost = _post(got)
    assert LOSS == 0.5
    p_lost = 1.0 - (1.0 - PARAMS.loss) * (1.0 - LOSS)
    assert _within_4_sigma(int(lost.sum()), N_POST, p_lost), lost.mean()
    assert link.lost == sum(s not in got for s in range(1, N_PRE + N_POST + 1))
    assert lat.min() >= PARAMS.latency_min - 1e-9
    assert lat.max() <= PARAMS.latency_max + 1.0 / PROBE + 1e-9


def test_latency_spikes_delay_a_share_spike_p_by_spike():
    """Every delivery after the start is either a normal one (latency in [latency_min,
    latency_max]) or one delayed by SPIKE more; the delayed share is SPIKE_P within ±4σ."""
    _, got, order = _link_run("latency_spikes")
    lat, lost = _post(got)
    spiked = lat >= SPIKE
    lo, hi = PARAMS.latency_min - 1e-9, PARAMS.latency_max + 1.0 / PROBE + 1e-9
    normal_ok = (lat >= lo) & (lat <= hi)
    spike_ok = (lat >= SPIKE + lo) & (lat <= SPIKE + hi)
    assert np.all(normal_ok ^ spike_ok)
    assert _within_4_sigma(int(spiked.sum()), lat.size, SPIKE_P), spiked.mean()
    assert _within_4_sigma(int(lost.sum()), N_POST, PARAMS.loss)  # loss untouched
    assert order != sorted(order)  # a spiked message is overtaken by the next ones


def test_stale_fault_delays_every_message_by_stale_delay():
    """Every message sent after the start arrives STALE_DELAY + [latency_min, latency_max]
    late (older than the 0.5 s max age); delivery order is kept (a constant shift)."""
    _, got, order = _link_run("stale")
    lat, lost = _post(got)
    assert lat.min() >= STALE_DELAY + PARAMS.latency_min - 1e-9
    assert lat.max() <= STALE_DELAY + PARAMS.latency_max + 1.0 / PROBE + 1e-9
    assert lat.min() > PlannerConfig().environment.max_object_age
    assert _within_4_sigma(int(lost.sum()), N_POST, PARAMS.loss)
    assert order == sorted(order)


def test_out_of_order_fault_makes_messages_overtake_within_reorder_max():
    """Latencies after the start spread up to REORDER_MAX (never above REORDER_MAX +
    latency_max), so later messages overtake earlier ones; the receiver keeps the newest
    stamp and discards exactly the messages that arrive after a newer one."""
    _, got, order = _link_run("out_of_order")
    lat, _ = _post(got)
    assert order != sorted(order)
    assert lat.max() <= REORDER_MAX + PARAMS.latency_max + 1.0 / PROBE + 1e-9
    assert lat.max() > 0.9 * REORDER_MAX  # they do spread over the whole range
    assert np.mean(lat > 2 * PARAMS.latency_max) > 0.5
    newest, overtaken = 0, 0
    for s in order:
        overtaken += s < newest
        newest = max(newest, s)
    rx = ExternalReceiver()
    rx.accept([ExternalMessage(s / 10.0 - 0.1, s, ()) for s in order])  # the stamp of seq s
    assert rx.out_of_order == overtaken > 0
    assert rx.latest.seq == max(order)


# ---------------------------------------------------------------------------- secure channel


def test_secure_channel_round_trip_is_exact():
    ch = SecureChannel.ephemeral()
    msg = ExternalMessage(12.3, 5, (_car("a", S_MERGE - 40.0, 12.25), _car("b", 100.0, 12.2)))
    sealed = ch.seal(msg)
    assert sealed is not None and isinstance(sealed.data, bytes)
    got = ch.open(sealed.data, 12.31)
    assert got is not None
    assert_exact(got, msg)
    assert ch.verifier.counts.accepted == 1 and ch.encode_errors == ch.decode_errors == 0


def test_secure_channel_does_not_seal_a_message_with_a_nan_object():
    """A NaN object makes the whole message unencodable: nothing is sent, ``encode_errors``
    counts it, no sequence number is used; the next good message still goes through."""
    ch = SecureChannel.ephemeral()
    good = ExternalMessage(3.0, 1, (_car("a", 120.0, 3.0),))
    bad = apply_fault(good, "nan", 3.0, 0.0, J)
    seq = ch.signer.next_seq
    assert ch.seal(bad) is None
    assert ch.encode_errors == 1 and ch.signer.next_seq == seq
    sealed = ch.seal(good)
    assert sealed is not None and sealed.seq == seq
    assert_exact(ch.open(sealed.data, 3.01), good)


ATTACK_START = 5.05  # [s]: publications at i/10 s, the attacker acts from i = 51 on
N_PUB = 120


def _detections(t: float) -> InfraDetections:
    """One car on the target lane at 8 m/s, seen by sensor 0 (σ 0.3 m)."""
    return InfraDetections(t, np.array([0]), np.array(["target"]), np.array([60.0 + 8.0 * t]),
                           np.array([8.0]), np.array([0.3]))  # fmt: skip


def _drive_in_process(attacker: Attacker | None, secure: bool, seed: int = 3):
    """Publish every 0.1 s (N_PUB times) on an InProcessLink, deliver every 10 ms until 1 s
    after the last publication, and feed the vehicle's ExternalReceiver. Returns the link,
    the deliveries [(t, message)], the receiver and, per publication i, the receiver's newest
    message just before publication i + 1 (at (i + 1)/10 − 0.01 s)."""
    link = InProcessLink(
        MecServer(LANES), SimulatedLink(LinkParams(), np.random.default_rng(seed)), J,
        MecFaultSpec(), SecureChannel.ephemeral() if secure else None, attacker,
    )  # fmt: skip
    rx = ExternalReceiver()
    out, latest = [], {}
    for k in range((N_PUB + 10) * 10):
        t = k / 100.0
        if k % 10 == 0 and k // 10 < N_PUB:
            link.publish(_detections(t))
        got = link.deliver(t)
        out += [(t, m) for m in got]
        rx.accept(got)
        if k % 10 == 9:
            latest[k // 10] = rx.latest
    return link, out, rx, latest


def _assert_same_deliveries(a, b) -> None:
    assert len(a) == len(b)
    for (ta, ma), (tb, mb) in zip(a, b, strict=True):
        assert ta == tb
        assert_exact(ma, mb)


def _n_attacked() -> int:
    return sum(i / 10.0 >= ATTACK_START for i in range(N_PUB))


def test_replayed_messages_are_rejected_and_never_delivered_twice():
    """Secured link: every copy the attacker replays after its start is rejected (as replayed,
    or stale), the vehicle gets exactly the genuine deliveries of the same link without
    attacker, each message once. Plain link: the receiver discards every replay by its old
    stamp."""
    attacker = Attacker("replayed", ATTACK_START)
    link, got, rx, _ = _drive_in_process(attacker, secure=True)
    _, ref, _, _ = _drive_in_process(None, secure=True)
    n_att = _n_attacked()
    assert attacker.sent == n_att > 0
    _assert_same_deliveries(got, ref)
    stamps = [m.stamp for _, m in got]
    assert len(stamps) == len(set(stamps)) == N_PUB
    c = link.stats()["verifier"]
    assert c["accepted"] == N_PUB
    assert c["replayed"] + c["stale"] == n_att
    assert sum(c.values()) - c["accepted"] == n_att  # no other kind of rejection
    assert rx.out_of_order == 0 and rx.received == N_PUB

    plain_attacker = Attacker("replayed", ATTACK_START)
    plain, got, rx, _ = _drive_in_process(plain_attacker, secure=False)
    assert plain_attacker.sent == n_att and "verifier" not in plain.stats()
    assert rx.received == N_PUB + n_att and rx.out_of_order == n_att
    assert len(got) == N_PUB + n_att  # the copies do arrive: only the stamp rule stops them


def test_forged_all_clear_is_rejected_on_the_secured_link():
    """The forged "all clear" (attacker's key, MEC's name) fails the signature check: counted
    as bad_signature, one per forgery; the vehicle gets exactly the genuine deliveries, and
    its newest L_ext keeps the car after the attack started."""
    attacker = Attacker("forged", ATTACK_START)
    link, got, _, latest = _drive_in_process(attacker, secure=True)
    _, ref, _, _ = _drive_in_process(None, secure=True)
    n_att = _n_attacked()
    assert attacker.sent == n_att > 0
    c = link.stats()["verifier"]
    assert c["bad_signature"] == n_att and c["accepted"] == N_PUB
    assert sum(c.values()) - c["accepted"] == n_att
    _assert_same_deliveries(got, ref)
    after = [i for i in latest if i / 10.0 >= ATTACK_START and i < N_PUB]
    assert after and all(len(latest[i].objects) == 1 for i in after)


def test_forged_all_clear_is_accepted_without_the_secure_channel():
    """The ablation: on the plain in-process link the forgery (no objects, stamped
    FORGE_AHEAD after the genuine message, arriving first) is the newest L_ext the receiver
    keeps after every publication from the start on, and each genuine message is then
    discarded as older; before the start the receiver has the car."""
    attacker = Attacker("forged", ATTACK_START)
    _, _, rx, latest = _drive_in_process(attacker, secure=False)
    n_att = _n_attacked()
    assert attacker.sent == n_att > 0
    before = [i for i in latest if 10 <= i and i / 10.0 < ATTACK_START]
    assert all(len(latest[i].objects) == 1 for i in before)  # tracked (min_hits) and present
    after = [i for i in latest if i / 10.0 >= ATTACK_START and i < N_PUB]
    for i in after:
        m = latest[i]
        assert m.objects == ()
        assert m.stamp == pytest.approx(i / 10.0 + FORGE_AHEAD, abs=1e-9)
    assert rx.out_of_order == n_att  # every genuine message after the start came too late


# ---------------------------------------------------------------------------- MEC faults


def _ext_message(t: float) -> ExternalMessage:
    """Two cars on the target lane, 40 m and 60 m before the merge point (inside the
    infrastructure's FOV)."""
    return ExternalMessage(t, 9, (_car("car1", S_MERGE - 40.0, t), _car("car2", S_MERGE - 60.0, t)))


def _relevant(msg: ExternalMessage, t_now: float, s_ego: float = 100.0):
    ex, ey = J.ego_route.point_at(np.array([s_ego]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s_ego]))[0])
    inp = PlanningInput(EgoState(float(ex), float(ey), yaw, 5.0, 0.0, t_now), msg.objects, 1.0,
                        t_now, msg.stamp)  # fmt: skip
    rel = extract_relevant_objects(J, s_ego, inp, time_grid(10.0, 0.1), PlannerConfig(), None)
    est = ReliabilityEstimator(J)
    est.update(t_now, np.array([ex, ey]), (), msg.objects, msg.stamp)
    return rel, est


def test_nan_fault_makes_every_position_non_finite():
    t = 20.0
    msg = _ext_message(t)
    assert apply_fault(msg, "nan", t, 20.5, J) is msg  # before the start: untouched
    bad = apply_fault(msg, "nan", t, 10.0, J)
    assert len(bad.objects) == len(msg.objects) and bad.stamp == msg.stamp
    for o, b in zip(msg.objects, bad.objects, strict=True):
        assert np.isnan(b.x) and np.isnan(b.y) and not b.is_finite()
        assert (b.id, b.yaw, b.v, b.timestamp) == (o.id, o.yaw, o.v, o.timestamp)
    rel, est = _relevant(bad, t + 0.05)
    # no position: nothing to place; it may be anywhere, the merge point included
    assert sorted(rel.unplaced) == ["car1", "car2"] and not rel.corrupt
    assert rel.use_external
    assert rel.eos_upstream == pytest.approx(-J.v_sl * PlannerConfig().risk.confirm_delay)
    assert est.last.implausible == 2


def test_garbage_fault_is_dropped_by_the_planner_or_distrusted():
    """Three nonsense objects are added; the planner places the one with negative length and σ
    as a worst-case occupant (corrupt, with the worst-case length and σ = ∞) and drops the one
    100 km away as off_route (the 70 m/s car on the target lane is finite and on the lane, so it
    enters the risk model: the filter cannot tell); the reliability estimator counts all three
    as implausible (clean message: none)."""
    t = 20.0
    msg = _ext_message(t)
    bad = apply_fault(msg, "garbage", t, 10.0, J)
    assert bad.objects[:2] == msg.objects
    extra = {o.id: o for o in bad.objects[2:]}
    assert sorted(extra) == ["garbage_far", "garbage_fast", "garbage_shape"]
    assert extra["garbage_fast"].v > 25.0 and extra["garbage_shape"].length < 0
    assert abs(extra["garbage_far"].x) > 1e4
    rel, est = _relevant(bad, t + 0.05)
    assert rel.corrupt == ("garbage_shape",) and "invalid" not in rel.dropped
    assert rel.dropped.get("off_route") == ["garbage_far"]
    assert {"car1", "car2", "garbage_fast", "garbage_shape"} <= set(rel.risk_objects.ids)
    k = rel.risk_objects.ids.index("garbage_shape")
    assert rel.risk_objects.length[k] == PlannerConfig().risk.worst_case_length
    assert np.all(np.isinf(rel.risk_objects.sigma[k]))
    clean_rel, clean = _relevant(msg, t + 0.05)
    assert clean_rel.dropped == {} and clean.last.implausible == 0
    assert est.last.implausible == 3
    assert est.p_rel < P_MIN <= clean.p_rel


# ---------------------------------------------------------------------------- sensor noise


def test_noise_factor_scales_sensor_sigmas_but_not_the_reported_sigma():
    nominal_ego = EgoPerceptionParams().sensor
    nominal_infra = default_infra_sensors()
    ego, infra = world_sensors(BUILTIN["gap"].model_copy(update={"noise_factor": 5.0}), J)

    def check(got: SensorParams, nom: SensorParams) -> None:
        assert got.sigma_pos == pytest.approx(5.0 * nom.sigma_pos, rel=1e-12)
        assert got.sigma_v == pytest.approx(5.0 * nom.sigma_v, rel=1e-12)
        rest = {"sigma_pos", "sigma_v"}
        assert got.model_dump(exclude=rest) == nom.model_dump(exclude=rest)

    check(ego.params.sensor, nominal_ego)
    assert len(infra) == len(nominal_infra)
    for (sn, reported), nom in zip(infra, nominal_infra, strict=True):
        assert sn.name == nom.name and (sn.x, sn.y, sn.yaw) == (nom.x, nom.y, nom.yaw)
        check(sn.sensor, nom.sensor)
        assert reported == nom.sensor.sigma_pos  # the MEC is told the nominal σ
    ego1, infra1 = world_sensors(BUILTIN["gap"], J)  # factor 1: the nominal sensors
    assert ego1.params.sensor == nominal_ego
    assert [(s.sensor, r) for s, r in infra1] == [(n.sensor, n.sensor.sigma_pos)
                                                 for n in nominal_infra]  # fmt: skip


# ---------------------------------------------------------------------------- campaign


@pytest.mark.parametrize("cls", campaign.FAULTS)
def test_fault_update_and_fault_class_round_trip(cls):
    scn = BUILTIN["gap"].model_copy(update=campaign.fault_update(cls, 9.5))
    assert campaign.fault_class(scn) == cls
    if cls in MEC_FAULTS[1:]:
        assert (scn.mec_fault, scn.link_fault, scn.fault_start) == (cls, "none", 9.5)
    elif cls in LINK_FAULTS[1:]:
        assert (scn.mec_fault, scn.link_fault, scn.fault_start) == ("none", cls, 9.5)
    elif cls == "noise5":
        assert scn.noise_factor == 5.0 and scn.mec_fault == scn.link_fault == "none"


def test_fault_classes_are_all_known_and_unknown_is_an_error():
    assert len(set(campaign.FAULTS)) == len(campaign.FAULTS) == 14
    assert set(campaign.FAULTS) == {*MEC_FAULTS, *LINK_FAULTS, "noise5"}
    with pytest.raises(ValueError, match="unknown fault class"):
        campaign.fault_update("meteor", 1.0)


def test_sample_scenario_draws_every_fault_class_on_a_secured_link():
    """40 % of the episodes without fault (±4σ over 400), the rest spread over every class;
    each fault starts 8–16 s in; the link is secured in every episode."""
    scns = [campaign.sample_scenario(0, i) for i in range(400)]
    classes = [campaign.fault_class(s) for s in scns]
    assert _within_4_sigma(classes.count("none"), 400, campaign.NO_FAULT_SHARE)
    assert set(classes) == set(campaign.FAULTS)
    assert all(s.link_security for s in scns)
    starts = [s.fault_start for s, c in zip(scns, classes, strict=True)
              if c not in ("none", "noise5")]  # fmt: skip
    assert min(starts) >= 8.0 and max(starts) <= 16.0


# ---------------------------------------------------------------------------- closed loop

FAULT_START = 14.0  # [s]: the CAV is about 9 m before the stop line, its view opening
PLANNER = Planner(load_builtin("occluded_yield_junction"))
# 40 s: under sensor noise ×5 the CAV, trusting only itself, waits at the line to 25 s and
# passes the PGA at 32.2 s; "merged" needs its centre 15 m past it (35 s was 1 m short)
BASE = BUILTIN["gap"].model_copy(update={"link_security": True, "duration": 40.0})
# L_ext messages published before the fault: infrastructure ticks at infra_phase + k/infra_rate
N_BEFORE = int(np.ceil((FAULT_START - BASE.infra_phase) * BASE.infra_rate - 1e-9))
CUT_OR_CORRUPT = ("outage", "missing", "nan", "stale", "garbage", "offset", "ghost")
CLASSES = [c for c in campaign.FAULTS if c != "none"]


@cache
def _closed_loop(cls: str):
    """One episode (seed 0) of the gap scenario with the fault class ``cls`` from 14 s on."""
    update = campaign.fault_update(cls, FAULT_START) if cls != "none" else {}
    scn = BASE.model_copy(update=update)
    ep = run_episode(scn, 0, PLANNER, record_frames=False)
    return ep, episode_metrics(ep, PLANNER)


def test_closed_loop_healthy_reference_trusts_l_ext_throughout():
    """The reference for the fault classes: the healthy secured link is trusted in every
    cycle once the first message arrived (published at 0.05 s; the cycle at 0 s has none), so
    a fallback below is the fault's doing. Every message is accepted but the last one if it
    is still on its way when the episode ends."""
    ep, m = _closed_loop("none")
    assert m["outcome"] == "merged" and not m["collision"]
    assert [p.t for p in ep.plans if not p.use_external] == [0.0]
    assert m["p_rel_min"] >= P_MIN and m["decision_external"] is True
    ls, v = ep.link_stats, ep.link_stats["verifier"]
    assert v["accepted"] == ls["received"] and 0 <= ls["sent"] - v["accepted"] <= 1
    assert sum(v.values()) == v["accepted"]


@pytest.mark.parametrize("cls", CLASSES)
def test_closed_loop_every_fault_class_merges_without_collision(cls):
    """Whatever the fault: no collision, the CAV merges; the vehicle received exactly what the
    verifier accepted, which is never more than the genuine messages that got through."""
    ep, m = _closed_loop(cls)
    assert not m["collision"], m["collision_with"]
    assert m["outcome"] == "merged", m["outcome"]
    ls = ep.link_stats
    assert ls["verifier"]["accepted"] == ls["received"] <= ls["sent"] - ls["lost"]


@pytest.mark.parametrize("cls", CUT_OR_CORRUPT)
def test_closed_loop_cut_or_corrupt_l_ext_makes_the_cav_fall_back(cls):
    """An L_ext that is empty (missing) or wrong (garbage, offset, ghost): within 1.5 s of the
    fault a cycle plans on L_ego alone, p_rel falls below p_rel_min, and the cycle that
    committed the CAV to the merge did not use L_ext. One that stops (outage; nan: unencodable
    on the secured link; stale: rejected on arrival): the last list stays in use until it is
    max_external_age = 2 s old (the virtual vehicle advancing at v_sl), then the same, within
    2.2 s; a merge committed before may have used that list (or held it past the comfort
    point of no return: ``commit_hold``)."""
    ep, m = _closed_loop(cls)
    stops = cls in ("outage", "nan", "stale")
    after = [p for p in ep.plans if p.t >= FAULT_START]
    assert any(not p.use_external for p in after)
    limit = PlannerConfig().environment.max_external_age + 0.2 if stops else 1.5
    assert m["fallback_reaction_s"] is not None and m["fallback_reaction_s"] <= limit
    assert min(p.p_rel for p in after) < P_MIN
    # after a stop a merge may be committed with the last list: before it was 2 s old, or
    # held past the comfort point of no return (commit_hold); never with a list the ego's
    # view contradicted
    assert m["decision_external"] is False or stops
    assert not any(p.held for p in ep.plans) or stops
    ls, v = ep.link_stats, ep.link_stats["verifier"]
    if cls in ("outage", "nan"):  # nothing leaves the MEC after the start
        assert ls["sent"] == v["accepted"] == N_BEFORE
        assert (ls["encode_errors"] > 0) == (cls == "nan")
    if cls == "stale":  # everything sent after the start is too old on arrival
        assert v["accepted"] == N_BEFORE and v["stale"] > 0
        assert ls["sent"] - v["accepted"] - v["stale"] <= STALE_DELAY * BASE.infra_rate + 1


@pytest.mark.parametrize("cls", ["replayed", "forged"])
def test_closed_loop_attacks_are_rejected_and_change_nothing(cls):
    """The attacker's messages are all rejected (replayed: by sequence number, except the
    copies still in flight when the episode ends; forged: by signature), p_rel stays ≥ 0.95,
    and the episode is the healthy one to the bit."""
    ep, m = _closed_loop(cls)
    ref, _ = _closed_loop("none")
    ls, v = ep.link_stats, ep.link_stats["verifier"]
    n_att = ls["attacker_sent"]
    assert n_att > 0 and v["accepted"] == ls["received"] and 0 <= ls["sent"] - v["accepted"] <= 1
    rejected = sum(v.values()) - v["accepted"]
    if cls == "forged":
        assert v["bad_signature"] == rejected == n_att
    else:
        in_flight = int(np.ceil((REPLAY_DELAY + BASE.link.latency_min) * BASE.infra_rate))
        assert v["replayed"] + v["stale"] == rejected
        assert n_att - in_flight <= rejected <= n_att
    assert m["p_rel_min"] >= 0.95 and m["fallback_reaction_s"] is None
    assert np.array_equal(ep.state, ref.state)
    assert [p.use_external for p in ep.plans] == [p.use_external for p in ref.plans]


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["simulate", "gap:link_fault=forged", "--link", "zenoh", "--seeds", "1"], "in-process"),
        (["simulate", "gap", "--planner", "telepathy", "--seeds", "1"], "--planner"),
        (["simulate", "gap", "--planner", "creeper", "--link", "zenoh"], "--planner"),
        (["simulate", "gap:link_fault=jamming", "--seeds", "1"], "link_fault"),
        (["simulate", "gap:perception=oracle", "--link", "zenoh"], "oracle"),
    ],
)
def test_simulate_rejects_unsupported_fault_and_planner_arguments(argv, needle, capsys):
    from cavplan.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and "Traceback" not in err


def test_nan_objects_reach_the_vehicle_on_the_plain_link_and_are_distrusted():
    """Without encoding, NaN objects arrive; they are not taken for the CAV's own echo: the
    reliability estimate counts them as implausible, p_rel falls below p_rel_min and the CAV
    plans without L_ext; it merges without collision."""
    scn = BASE.model_copy(update={"link_security": False, **campaign.fault_update("nan", 14.0)})
    ep = run_episode(scn, 0, PLANNER, record_frames=False)
    assert ep.outcome == "merged" and not ep.collision
    after = [(t, p, e) for t, p, e in ep.evidence if t >= 14.2]
    assert after and all(e.implausible > 0 for _, _, e in after[:5])
    assert min(p for _, p, _ in after) < P_MIN
    assert any(not r.use_external for r in ep.plans if r.t >= 14.0)
