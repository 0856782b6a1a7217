"""The MEC server (fusion, tracking, publication) and the simulated MEC → vehicle link.

Independent truths: hand-computed inverse-variance weighted means for the multi-sensor fusion;
the link's documented model (latency uniform in [latency_min, latency_max], loss Bernoulli(p),
delivery in order of arrival) checked by probing ``deliver`` on a fine clock, with binomial
bounds for the loss rate and our own replay of the observed arrival order for the receiver's
newest-stamp rule; and for the server, the known trajectory of a synthetic car driving at
constant speed along the straight eastbound target lane, where the lane arc length is
s = x + main_road_west. Units: SI (m, s, m/s).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from cavplan.config import PlannerConfig
from cavplan.environment.external import ExternalMessage, ExternalReceiver
from cavplan.environment.objects import EgoState, PlanningInput
from cavplan.environment.relevance import extract_relevant_objects
from cavplan.longitudinal.candidates import time_grid
from cavplan.road import load_builtin
from cavplan.v2x.mec import MecParams, MecServer, fuse_detections
from cavplan.v2x.radio import LinkParams, SimulatedLink

J = load_builtin("occluded_yield_junction")
LANES = {"target": J.target_lane, "opposite": J.opposite_lane}
WEST = J.params.main_road_west
W = J.params.lane_width


# ---------------------------------------------------------------------------- fusion


def _fuse(sensor, lane, s, v, sigma, gate=2.0):
    return fuse_detections(
        np.asarray(sensor), np.asarray(lane), np.asarray(s, float), np.asarray(v, float),
        np.asarray(sigma, float), gate,
    )  # fmt: skip


def test_fusion_two_sensors_inverse_variance_mean():
    """Sensors A (σ = 0.3 m) and B (σ = 0.6 m) 0.8 m apart: weights 1/0.09 : 1/0.36 = 4 : 1,
    so s = (4·10.0 + 1·10.8)/5 = 10.16 m; speeds averaged: (7 + 8)/2 = 7.5 m/s."""
    fl, fs, fv = _fuse(["A", "B"], ["target", "target"], [10.8, 10.0], [8.0, 7.0], [0.6, 0.3])
    assert fl.tolist() == ["target"]
    assert fs[0] == pytest.approx(10.16, abs=1e-12)
    assert fv[0] == pytest.approx(7.5, abs=1e-12)
    # three sensors, equal σ: plain mean
    fl, fs, fv = _fuse(
        ["A", "B", "C"], ["target"] * 3, [20.0, 21.0, 20.5], [5.0, 6.0, 7.0], [0.5] * 3
    )
    assert fl.size == 1 and fs[0] == pytest.approx(20.5) and fv[0] == pytest.approx(6.0)


def test_fusion_same_sensor_gate_and_lanes_keep_detections_apart():
    """The same sensor never reports one object twice, detections beyond the gate are different
    objects, and detections on different lanes are never fused (even at equal s)."""
    fl, fs, _ = _fuse(["A", "A"], ["target"] * 2, [10.0, 10.5], [8.0, 8.0], [0.3, 0.3])
    assert fl.tolist() == ["target", "target"]
    np.testing.assert_allclose(np.sort(fs), [10.0, 10.5])
    fl, fs, _ = _fuse(["A", "B"], ["target"] * 2, [10.0, 12.5], [8.0, 8.0], [0.3, 0.3])
    np.testing.assert_allclose(np.sort(fs), [10.0, 12.5])
    fl, fs, _ = _fuse(["A", "B"], ["target"] * 2, [10.0, 11.9], [8.0, 8.0], [0.3, 0.3])
    assert fs.size == 1 and fs[0] == pytest.approx(10.95)  # within the 2 m gate
    fl, fs, fv = _fuse(["A", "B"], ["target", "opposite"], [30.0, 30.0], [8.0, 6.0], [0.3, 0.3])
    assert sorted(zip(fl.tolist(), fs.tolist(), fv.tolist(), strict=True)) == [
        ("opposite", 30.0, 6.0),
        ("target", 30.0, 8.0),
    ]
    fl, fs, fv = _fuse([], [], [], [], [])
    assert fl.size == fs.size == fv.size == 0


# ---------------------------------------------------------------------------- link


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def _msg(k: int, stamp: float) -> ExternalMessage:
    return ExternalMessage(stamp=stamp, seq=k, objects=())


def test_link_latency_bounds_without_loss():
    """loss = 0, latency U[10 ms, 20 ms]: every message arrives, never before t_send + 10 ms
    and always by t_send + 20 ms; probing every 0.5 ms gives latencies spread over the range."""
    link = SimulatedLink(LinkParams(latency_min=0.01, latency_max=0.02, loss=0.0), _rng(1))
    n, period, probe = 2000, 0.1, 0.0005
    latency = np.full(n, np.nan)
    for k in range(n):
        t_send = k * period
        link.send(_msg(k, t_send), t_send)
        probes = [t_send + j * probe for j in range(40)] + [t_send + 0.02 + 1e-9]
        for t in probes:
            got = link.deliver(t)
            if t - t_send < 0.01 - 1e-12:
                assert got == [], f"message {k} delivered {t - t_send:.4f} s after sending"
            if got:
                assert [m.seq for m in got] == [k]
                latency[k] = t - t_send  # first probe by which it had arrived
                break
        assert np.isfinite(latency[k]), f"message {k} not delivered 20 ms after sending"
    assert link.sent == n and link.lost == 0
    assert link.deliver(np.inf) == []
    assert latency.min() >= 0.01 - 1e-12 and latency.max() <= 0.02 + 1e-8
    # roughly uniform: mean ≈ 15 ms (+ half a probe step), both halves populated
    assert latency.mean() == pytest.approx(0.015 + 0.5 * probe, abs=0.0005)
    assert 0.4 < np.mean(latency <= 0.015) < 0.6


def test_link_loss_rate_binomial():
    """loss = 0.2: delivered fraction within 4σ of the binomial mean 0.8, counters consistent."""
    link = SimulatedLink(LinkParams(latency_min=0.01, latency_max=0.02, loss=0.2), _rng(2))
    n = 2000
    for k in range(n):
        link.send(_msg(k, 0.1 * k), 0.1 * k)
    got = link.deliver(np.inf)
    frac = len(got) / n
    sd = np.sqrt(0.8 * 0.2 / n)
    assert abs(frac - 0.8) <= 4.0 * sd, frac
    assert link.sent == n and link.lost + len(got) == n
    assert len({m.seq for m in got}) == len(got)


def test_link_jitter_reorders_and_receiver_keeps_newest():
    """Latency U[0, 0.3 s] with a message every 0.1 s: messages overtake each other. The
    receiver's latest stamp is the maximum stamp delivered so far (hence non-decreasing), and
    out_of_order equals the number of arrivals not newer than everything before them, counted
    here from the observed arrival order."""
    link = SimulatedLink(LinkParams(latency_min=0.0, latency_max=0.3, loss=0.0), _rng(3))
    rx = ExternalReceiver()
    n, period, tick = 600, 0.1, 0.01
    arrivals: list[float] = []
    latest_stamps: list[float] = []
    k = 0
    for step in range(int((n * period + 1.0) / tick) + 1):
        t = step * tick
        while k < n and k * period <= t + 1e-12:
            link.send(_msg(k, k * period), k * period)
            k += 1
        got = link.deliver(t)
        for m in got:
            assert m.stamp <= t + 1e-12  # nothing arrives before it was sent
        arrivals += [m.stamp for m in got]
        rx.accept(got)
        if rx.latest is not None:
            assert rx.latest.stamp == max(arrivals)
            latest_stamps.append(rx.latest.stamp)
    assert len(arrivals) == n and rx.received == n
    # own replay: a message is discarded iff its stamp is ≤ the newest stamp already accepted
    newest, late = -np.inf, 0
    for s in arrivals:
        if s <= newest:
            late += 1
        else:
            newest = s
    assert late > 0, "the jitter never reordered two messages"
    assert rx.out_of_order == late
    assert np.all(np.diff(latest_stamps) >= 0.0)
    assert rx.latest.stamp == pytest.approx((n - 1) * period)


# ---------------------------------------------------------------------------- MEC server


S0, V_TRUE, SIGMA = 30.0, 8.0, 0.3  # target-lane arc length at t = 0 [m], speed, sensor σ


def _s_true(t):
    return S0 + V_TRUE * np.asarray(t, dtype=float)


def _run_server(t_end: float, seed: int = 11):
    """Two sensors see one car at V_TRUE on the target lane, 10 Hz; yields (t, message)."""
    rng = _rng(seed)
    server = MecServer(LANES, MecParams())
    for k in range(int(round(t_end / 0.1)) + 1):
        t = 0.1 * k
        s = _s_true(t) + rng.normal(0.0, SIGMA, 2)
        v = V_TRUE + rng.normal(0.0, 0.5, 2)
        msg = server.process(
            t, np.array(["infra_a", "infra_b"]), np.array(["target", "target"]), s, v,
            np.full(2, SIGMA),
        )  # fmt: skip
        yield t, msg


def _run_noisy_server(t_end: float, params: MecParams, k: float = 5.0, seed: int = 12):
    """As _run_server with both sensors k × noisier than they report (σ 0.3 m, 0.3 m/s)."""
    rng = _rng(seed)
    server = MecServer(LANES, params)
    for i in range(int(round(t_end / 0.1)) + 1):
        t = 0.1 * i
        s = _s_true(t) + rng.normal(0.0, k * SIGMA, 2)
        v = V_TRUE + rng.normal(0.0, k * 0.3, 2)
        msg = server.process(
            t, np.array(["infra_a", "infra_b"]), np.array(["target", "target"]), s, v,
            np.full(2, SIGMA),
        )  # fmt: skip
        yield t, msg, server


def test_mec_server_finds_noisier_sensors():
    """Both sensors 5 × noisier than nominal, one car, 30 s: after 10 s the MEC's noise
    estimate is above twice nominal, the list holds exactly one object in ≥ 95 % of the cycles
    (the fusion gate widened with the estimate) and |s_est − s_true| ≤ 2σ in ≥ 85 %. With the
    estimate off, the published σ are overconfident: 2σ covers the truth in < 60 %."""

    def run(params):
        one, cover, est = [], [], []
        for t, msg, server in _run_noisy_server(30.0, params):
            if t < 10.0:
                continue
            one.append(len(msg.objects) == 1)
            est.append(server.tracker.noise_variances(params.tracker)[0])
            for o in msg.objects:
                cover.append(abs(float(o.prediction.mu[0]) - _s_true(t)) <= 2.0 * o.sigma_pos)
        return np.mean(one), np.mean(cover), np.min(est)

    adaptive = MecParams()
    one, cover, est = run(adaptive)
    assert est > 2.0 * adaptive.tracker.sigma_s**2, est
    assert one >= 0.95 and cover >= 0.85, (one, cover)
    fixed = adaptive.model_copy(
        update={"tracker": adaptive.tracker.model_copy(update={"adapt_window": None})}
    )
    _, cover_fixed, _ = run(fixed)
    assert cover_fixed < 0.6, cover_fixed


def test_mec_server_tracks_one_car_consistently():
    """After a few cycles each message holds exactly one external object on the target lane;
    its prediction contains the truth within 3σ at τ = 0, 1, 2, 5 s in ≥ 95 % of the cycles,
    |s_est − s_true| ≤ 2σ in ≥ 90 % (covariance consistency), the speed converges (RMS error
    over the last 5 s ≤ 0.5 m/s) and the published σ reach the steady state of the Riccati
    equation of the filter's own model (scipy's DARE)."""
    hits = {tau: [] for tau in (0.0, 1.0, 2.0, 5.0)}
    within_2sigma, speed_err, sigma_v, seqs = [], [], [], []
    for k, (t, msg) in enumerate(_run_server(10.0)):
        assert msg.stamp == pytest.approx(t)
        seqs.append(msg.seq)
        if k < 3:
            continue
        assert len(msg.objects) == 1, f"t = {t}: {len(msg.objects)} objects"
        obj = msg.objects[0]
        assert obj.source == "external" and obj.timestamp == pytest.approx(t)
        pred = obj.prediction
        assert pred is not None and pred.lane == "target"
        s_est = float(pred.mu[0])
        # the published pose is the lane point at s_est (x = s − main_road_west, y = −w/2)
        assert obj.x == pytest.approx(s_est - WEST, abs=1e-9)
        assert obj.y == pytest.approx(-0.5 * W, abs=1e-9)
        assert obj.yaw == pytest.approx(0.0, abs=1e-12)
        assert obj.sigma_pos == pytest.approx(float(pred.sigma[0]))
        for tau in hits:
            i = int(np.argmin(np.abs(pred.t - tau)))
            assert pred.t[i] == pytest.approx(tau)
            hits[tau].append(abs(pred.mu[i] - _s_true(t + tau)) <= 3.0 * pred.sigma[i])
        within_2sigma.append(abs(s_est - _s_true(t)) <= 2.0 * obj.sigma_pos)
        speed_err.append(obj.v - V_TRUE)
        sigma_v.append(obj.sigma_v)
    assert np.all(np.diff(seqs) == 1)
    for tau, h in hits.items():
        assert np.mean(h) >= 0.95, (tau, np.mean(h))
    assert np.mean(within_2sigma) >= 0.9
    # speed: over the last 5 s the RMS error is below 0.5 m/s, every error is within 3 σ_v
    err = np.array(speed_err[-50:])
    assert np.sqrt(np.mean(err**2)) <= 0.5, err
    assert abs(err.mean()) <= 0.5, err
    assert np.all(np.abs(err) <= 3.0 * np.array(sigma_v[-50:])), err
    # published σ equal the steady-state posterior of the CV Kalman filter measuring position
    # and speed (scipy DARE with H = I, R = diag(σ_s², σ_vm²))
    tp = MecParams().tracker
    F = np.array([[1.0, 0.1], [0.0, 1.0]])
    Q = tp.q * np.array([[0.1**3 / 3, 0.1**2 / 2], [0.1**2 / 2, 0.1]])
    H, R = np.eye(2), np.diag([tp.sigma_s**2, tp.sigma_vm**2])
    P = solve_discrete_are(F.T, H.T, Q, R)
    P_post = P - P @ np.linalg.inv(P + R) @ P
    assert obj.sigma_pos == pytest.approx(np.sqrt(P_post[0, 0]), rel=1e-3)
    assert obj.sigma_v == pytest.approx(np.sqrt(P_post[1, 1]), rel=1e-3)


def test_latency_compensation_in_relevance():
    """A message stamped t0 used at t_now = t0 + 0.2 s: the risk object's μ(0) (ego-route
    coordinates, target-lane s − target_offset) is the truth at t0 + 0.2 s within 0.5 m,
    whereas the position reported in the message lags ≈ V_TRUE · 0.2 s = 1.6 m behind it."""
    t0 = 5.0
    t, msg = list(_run_server(t0))[-1]
    assert t == pytest.approx(t0) and len(msg.objects) == 1
    obj = msg.objects[0]
    s_ego = 100.0
    ex, ey = J.ego_route.point_at(np.array([s_ego]))[0]
    ego = EgoState(float(ex), float(ey), float(J.ego_route.heading_at(np.array([s_ego]))[0]), 5.0)
    t_now = t0 + 0.2
    inp = PlanningInput(ego, msg.objects, p_rel=1.0, t_now=t_now, external_timestamp=msg.stamp)
    grid = time_grid(10.0, 0.1)
    rel = extract_relevant_objects(J, s_ego, inp, grid, PlannerConfig(), None)
    assert rel.use_external
    ids = list(rel.risk_objects.ids)
    assert obj.id in ids, (ids, rel.dropped)
    row = ids.index(obj.id)
    truth_ego = float(_s_true(t_now)) - J.target_offset
    mu0 = float(rel.risk_objects.mu[row, 0])
    assert abs(mu0 - truth_ego) < 0.5, (mu0, truth_ego)
    s_reported = obj.x + WEST  # target-lane s of the reported pose (straight eastbound lane)
    lag = float(_s_true(t_now)) - s_reported
    assert 1.1 < lag < 2.1, lag
    # along the grid the compensated prediction keeps containing the truth (within 3σ)
    mu_lane = rel.risk_objects.mu[row] + J.target_offset
    err = np.abs(mu_lane - _s_true(t_now + grid))
    assert np.all(err <= 3.0 * rel.risk_objects.sigma[row]), err


def test_a_track_without_detections_is_published_only_within_publish_coast():
    """The car vanishes (it turned off the road) at t = 2 s: the MEC keeps publishing it while
    its last detection is at most ``publish_coast`` old (its ``coast`` field says how old),
    then no more; the tracker keeps it, so detections that resume within ``max_coast`` carry on
    with the same id."""
    p = MecParams()
    rng = _rng(5)
    server = MecServer(LANES, p)
    seen: dict[float, tuple] = {}
    for k in range(41):
        t = round(0.1 * k, 10)
        gone = 2.0 < t < 2.65
        n = 0 if gone else 2
        s = _s_true(np.full(n, t)) + rng.normal(0.0, SIGMA, n)
        msg = server.process(t, np.array(["infra_a", "infra_b"][:n]), np.array(["target"] * n),
                             s, np.full(n, V_TRUE), np.full(n, SIGMA))  # fmt: skip
        seen[t] = msg.objects
    last = 2.0  # the last cycle with detections before the gap
    for t, objs in seen.items():
        if 0.5 <= t <= last:
            assert len(objs) == 1 and objs[0].coast == pytest.approx(0.0, abs=1e-9)
        elif last < t < 2.65:
            age = t - last
            if age <= p.publish_coast + 1e-9:
                assert len(objs) == 1 and objs[0].coast == pytest.approx(age, abs=1e-9), t
            else:
                assert objs == (), t
    ids = {o.id for t, objs in seen.items() for o in objs if t >= 1.0}
    assert len(ids) == 1  # re-associated after the gap: one track all along
    assert len(seen[4.0]) == 1 and seen[4.0][0].coast == pytest.approx(0.0, abs=1e-9)
