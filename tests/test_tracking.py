"""Properties of the 1-D lane Kalman tracker, checked against independent truths."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_discrete_are
from scipy.stats import chi2

from cavplan.environment.tracking import (
    Detections,
    MultiTracker,
    Track,
    TrackerParams,
    censored_variance,
    cv_transition,
    lane_prediction,
    predict,
    track_step,
    update,
    update_speed,
)


def _model(dt: float, q: float):
    """Hand-written CV model with white-noise acceleration (truth for the simulation)."""
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    return F, Q


def test_cv_transition_matches_hand_model_and_is_batched():
    """F, Q equal the textbook matrices and broadcast over a batch of dt."""
    F, Q = cv_transition(np.array([0.1, 0.7]), q=0.3)
    for k, dt in enumerate([0.1, 0.7]):
        Fh, Qh = _model(dt, 0.3)
        np.testing.assert_allclose(F[k], Fh)
        np.testing.assert_allclose(Q[k], Qh)


def test_nees_consistent_over_monte_carlo():
    """Mean NEES (and NIS) over 200 runs of simulated CV motion lie in the 95 % χ² interval.

    The truth starts from the filter's prior and moves with x_{k+1} = F x_k + w, w ~ N(0, Q);
    a consistent filter has N·NEES̄ ~ χ²(2N) and N·NIS̄ ~ χ²(N).
    """
    rng = np.random.default_rng(1)
    p, n_mc, dt, steps = TrackerParams(), 200, 0.1, 60
    F, Q = _model(dt, p.q)
    LQ = np.linalg.cholesky(Q)
    P0 = np.diag([p.sigma_s**2, 3.0**2])
    xh = np.tile([0.0, 10.0], (n_mc, 1))
    P = np.broadcast_to(P0, (n_mc, 2, 2)).copy()
    xt = xh + rng.standard_normal((n_mc, 2)) @ np.linalg.cholesky(P0).T
    lo2, hi2 = chi2.ppf([0.025, 0.975], 2 * n_mc) / n_mc
    lo1, hi1 = chi2.ppf([0.025, 0.975], n_mc) / n_mc
    nees_means = []
    for k in range(steps):
        xt = xt @ F.T + rng.standard_normal((n_mc, 2)) @ LQ.T
        z = xt[:, 0] + p.sigma_s * rng.standard_normal(n_mc)
        xh, P = predict(xh, P, dt, p)
        xh, P, nis = update(xh, P, z, p)
        e = xt - xh
        nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e)
        nees_means.append(nees.mean())
        if k in (9, 29, steps - 1):
            assert lo2 <= nees.mean() <= hi2, (k, nees.mean())
            assert lo1 <= nis.mean() <= hi1, (k, nis.mean())
    # time average: loose check that the filter is neither over- nor under-confident
    assert 1.8 <= np.mean(nees_means) <= 2.2


def test_steady_state_gain_matches_dare():
    """After many cycles the posterior covariance and gain equal the DARE steady state."""
    p, dt = TrackerParams(q=0.8, sigma_s=0.4), 0.1
    F, Q = _model(dt, p.q)
    H, R = np.array([[1.0, 0.0]]), np.array([[p.sigma_s**2]])
    Pm = solve_discrete_are(F.T, H.T, Q, R)  # steady-state prior covariance
    K_are = (Pm @ H.T / (H @ Pm @ H.T + R)).ravel()
    x, P = np.zeros((1, 2)), np.diag([1.0, 9.0])[None]
    for _ in range(800):
        x, P = predict(x, P, dt, p)
        Pprior = P[0].copy()
        x, P, _ = update(x, P, 0.0, p)
    np.testing.assert_allclose(Pprior, Pm, rtol=1e-8)
    np.testing.assert_allclose(P[0][:, 0] / p.sigma_s**2, K_are, rtol=1e-8)  # K = P⁺Hᵀ/R


def _track(s=5.0, v=12.0, P=None, t=0.0, lane="main"):
    P = np.array([[0.3, 0.1], [0.1, 0.8]]) if P is None else P
    return Track(0, lane, np.array([s, v]), np.asarray(P, float), t, 3)


def test_predicted_sigma_grows_and_matches_closed_form():
    """σ(τ) is increasing and equals sqrt(P00 + 2 P01 τ + P11 τ² + q τ³/3); μ = s + v τ."""
    p, tr = TrackerParams(q=0.5), _track()
    pred = lane_prediction(tr, t_now=0.0, horizon=10.0, dt=0.1, p=p)
    tau = pred.t
    assert tau[0] == 0.0 and np.isclose(tau[-1], 10.0) and tau.size == 101
    Pm = tr.P
    closed = np.sqrt(Pm[0, 0] + 2 * Pm[0, 1] * tau + Pm[1, 1] * tau**2 + p.q * tau**3 / 3)
    np.testing.assert_allclose(pred.sigma, closed, rtol=1e-12)
    np.testing.assert_allclose(pred.mu, 5.0 + 12.0 * tau)
    assert np.all(np.diff(pred.sigma) > 0)
    assert pred.lane == "main"


def test_latency_compensation_equals_predicting_extra_time():
    """A prediction at t_now from an update at t0 = the hand-propagated state at t_now − t0."""
    p, tr, lag = TrackerParams(q=0.5), _track(t=2.0), 0.3
    pred = lane_prediction(tr, t_now=2.0 + lag, horizon=2.0, dt=0.1, p=p)
    (P00, P01), (_, P11) = tr.P
    q = p.q
    # hand check of the covariance after the lag (F P Fᵀ + Q written out)
    P00l = P00 + 2 * lag * P01 + lag**2 * P11 + q * lag**3 / 3
    P01l = P01 + lag * P11 + q * lag**2 / 2
    P11l = P11 + q * lag
    tau = pred.t
    closed = np.sqrt(P00l + 2 * P01l * tau + P11l * tau**2 + q * tau**3 / 3)
    np.testing.assert_allclose(pred.sigma, closed, rtol=1e-12)
    np.testing.assert_allclose(pred.mu, 5.0 + 12.0 * (lag + tau))
    # same as the prediction from t0, shifted by the lag (3 samples of 0.1 s)
    ref = lane_prediction(tr, t_now=2.0, horizon=3.0, dt=0.1, p=p)
    np.testing.assert_allclose(pred.sigma, ref.sigma[3 : 3 + tau.size], rtol=1e-10)
    with pytest.raises(ValueError, match="out-of-order"):
        lane_prediction(tr, t_now=1.9, p=p)


def test_crossing_objects_are_not_swapped():
    """Two objects passing each other on one lane keep their track ids when every detection
    pair is more than 4 innovation σ apart."""
    rng = np.random.default_rng(7)
    p, dt = TrackerParams(sigma_s=0.1, sigma_v0=15.0), 0.1
    tracker = MultiTracker()
    id_of = {}
    for k in range(45):
        t = k * dt
        s_true = np.array([10.0 * t, 41.0 - 10.0 * t])  # A forward, B backward; cross at 2.05 s
        z = s_true + p.sigma_s * rng.standard_normal(2)
        if k >= 2:  # precondition: true separation > 4 σ of the innovation of both tracks
            sig = [
                np.sqrt(predict(tr.x, tr.P, t - tr.t_last_update, p)[1][0, 0] + 0.01)
                for tr in tracker
            ]
            assert abs(s_true[0] - s_true[1]) > 4 * max(sig)
        tracker = track_step(tracker, Detections(["main", "main"], z, t), t, p)
        assert len(tracker) == 2
        if k == 0:
            id_of = {"A": tracker.tracks[0].id, "B": tracker.tracks[1].id}
        by_id = {tr.id: tr for tr in tracker}
        assert abs(by_id[id_of["A"]].s - s_true[0]) < 0.5
        assert abs(by_id[id_of["B"]].s - s_true[1]) < 0.5
    assert by_id[id_of["A"]].v > 8 and by_id[id_of["B"]].v < -8
    assert all(tr.hits == 45 for tr in tracker)


def test_out_of_order_batch_raises():
    """A detection older than the last update of the tracker, or a step back in time, raises."""
    tracker = track_step(MultiTracker(), Detections(["main"], [3.0], 1.0), 1.0)
    with pytest.raises(ValueError, match="out-of-order"):
        track_step(tracker, Detections(["main"], [3.5], 0.9), 1.1)
    with pytest.raises(ValueError, match="out-of-order"):
        track_step(tracker, Detections.empty(), 0.5)
    with pytest.raises(ValueError, match="out-of-order"):
        track_step(tracker.tracks, Detections(["main"], [3.5], 0.95), 1.1)
    with pytest.raises(ValueError, match="future"):
        track_step(tracker, Detections(["main"], [3.5], 1.3), 1.2)


def test_new_tracks_lanes_coasting_and_dropping():
    """Unassociated detections start tracks, lanes never mix, tracks coast ≤ max_coast."""
    p = TrackerParams(max_coast=1.0)
    tr = track_step(MultiTracker(), Detections(["a", "b"], [0.0, 0.0], 0.0), 0.0, p)
    assert sorted(t.lane for t in tr) == ["a", "b"] and len({t.id for t in tr}) == 2
    tr = track_step(tr, Detections(["a", "c"], [0.1, 0.0], 0.5), 0.5, p)
    assert len(tr) == 3 and {t.lane: t.hits for t in tr} == {"a": 2, "b": 1, "c": 1}
    tr = track_step(tr, Detections.empty(), 1.0, p)  # b has coasted exactly 1.0 s
    assert sorted(t.lane for t in tr) == ["a", "b", "c"]
    tr = track_step(tr, Detections.empty(), 1.2, p)
    assert sorted(t.lane for t in tr) == ["a", "c"]
    far = track_step(tr, Detections(["a"], [50.0], 1.3), 1.3, p)  # outside the gate: new track
    assert len(far) == 3 and max(t.id for t in far) == 3


@settings(max_examples=50, deadline=None)
@given(
    s=st.floats(-100, 100),
    v=st.floats(-30, 30),
    z=st.floats(-100, 100),
    dt=st.floats(0.0, 2.0),
)
def test_update_shrinks_position_variance_and_keeps_p_spd(s, v, z, dt):
    """A measurement never increases P_ss; P stays symmetric positive definite."""
    p = TrackerParams()
    x, P = predict(np.array([[s, v]]), np.diag([0.5, 4.0])[None], dt, p)
    xu, Pu, nis = update(x, P, np.array([z]), p)
    assert Pu[0, 0, 0] <= P[0, 0, 0] and Pu[0, 0, 0] <= p.sigma_s**2 + 1e-12
    np.testing.assert_allclose(Pu, np.swapaxes(Pu, -1, -2))
    assert np.all(np.linalg.eigvalsh(Pu) > 0) and nis[0] >= 0


def test_manoeuvring_object_is_reacquired_not_duplicated():
    """An object at 10 m/s brakes at 8 m/s² to rest: a constant-velocity track falls out of its
    gate, but the detections stay within the re-acquisition distance, so there is always one
    track, with one id. Without re-acquisition (distance 0) duplicates appear (the control)."""

    def run(reacquire: float):
        p = TrackerParams(q=0.05, sigma_s=0.1, reacquire_distance=reacquire)
        trk = MultiTracker()
        ids, counts = set(), []
        for k in range(40):
            t = 0.1 * k
            tb = min(t, 1.25)  # at rest from 1.25 s on
            s_true = 10.0 * tb - 4.0 * tb * tb
            trk = track_step(trk, Detections(["a"], [s_true], t, [np.nan]), t, p)
            counts.append(len(trk))
            ids |= {tr.id for tr in trk}
        return counts, ids

    counts, ids = run(3.0)
    assert max(counts) == 1 and len(ids) == 1
    counts0, ids0 = run(0.0)
    assert max(counts0) > 1 or len(ids0) > 1


@settings(max_examples=50, deadline=None)
@given(
    s=st.floats(-100, 100),
    v=st.floats(-30, 30),
    z=st.floats(-100, 100),
    zv=st.floats(-30, 30),
    dt=st.floats(0.0, 2.0),
)
def test_position_then_speed_update_equals_joint_update(s, v, z, zv, dt):
    """The two scalar updates give the textbook joint update with H = I, R = diag(σ_s², σ_vm²):
    K = P⁻ (P⁻ + R)⁻¹, x⁺ = x⁻ + K (z − x⁻), P⁺ = (I − K) P⁻."""
    p = TrackerParams(sigma_vm=0.4)
    x, P = predict(np.array([[s, v]]), np.array([[[0.5, 0.3], [0.3, 4.0]]]), dt, p)
    xu, Pu, _ = update(x, P, np.array([z]), p)
    xu, Pu = update_speed(xu, Pu, np.array([zv]), p.sigma_vm)
    R = np.diag([p.sigma_s**2, p.sigma_vm**2])
    K = P[0] @ np.linalg.inv(P[0] + R)
    np.testing.assert_allclose(xu[0], x[0] + K @ (np.array([z, zv]) - x[0]), atol=1e-9)
    np.testing.assert_allclose(Pu[0], (np.eye(2) - K) @ P[0], atol=1e-9)


def test_speed_update_skips_missing_speeds():
    """A NaN speed leaves that row as the position update left it; the others are updated."""
    x = np.array([[0.0, 10.0], [5.0, 8.0]])
    P = np.array([[[0.2, 0.1], [0.1, 1.0]]] * 2)
    xu, Pu = update_speed(x, P, np.array([np.nan, 9.0]), 0.3)
    np.testing.assert_array_equal(xu[0], x[0])
    np.testing.assert_array_equal(Pu[0], P[0])
    assert xu[1, 1] < 8.0 + 1.0 and xu[1, 1] > 8.0 and Pu[1, 1, 1] < P[1, 1, 1]


def test_nees_consistent_with_speed_measurements():
    """With speeds measured (σ_vm), mean NEES over 200 simulated CV runs stays in the 95 % χ²
    interval, and the speed σ settles well below the position-only filter's."""
    rng = np.random.default_rng(2)
    p, n_mc, dt, steps = TrackerParams(sigma_vm=0.3), 200, 0.1, 60
    F, Q = _model(dt, p.q)
    LQ = np.linalg.cholesky(Q)
    P0 = np.diag([p.sigma_s**2, p.sigma_vm**2])
    xh = np.tile([0.0, 10.0], (n_mc, 1))
    P = np.broadcast_to(P0, (n_mc, 2, 2)).copy()
    xt = xh + rng.standard_normal((n_mc, 2)) @ np.linalg.cholesky(P0).T
    lo2, hi2 = chi2.ppf([0.025, 0.975], 2 * n_mc) / n_mc
    P_pos = np.broadcast_to(np.diag([p.sigma_s**2, 3.0**2]), (1, 2, 2)).copy()
    x_pos = np.zeros((1, 2))
    for k in range(steps):
        xt = xt @ F.T + rng.standard_normal((n_mc, 2)) @ LQ.T
        z = xt[:, 0] + p.sigma_s * rng.standard_normal(n_mc)
        zv = xt[:, 1] + p.sigma_vm * rng.standard_normal(n_mc)
        xh, P = predict(xh, P, dt, p)
        xh, P, _ = update(xh, P, z, p)
        xh, P = update_speed(xh, P, zv, p.sigma_vm)
        x_pos, P_pos = predict(x_pos, P_pos, dt, p)
        x_pos, P_pos, _ = update(x_pos, P_pos, 0.0, p)
        e = xt - xh
        nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e)
        if k in (9, 29, steps - 1):
            assert lo2 <= nees.mean() <= hi2, (k, nees.mean())
    assert np.sqrt(P[0, 1, 1]) < 0.7 * np.sqrt(P_pos[0, 1, 1])


def test_track_started_from_a_measured_speed_has_sigma_vm():
    """A new track gets σ_v = σ_vm from a measured speed, σ_v0 without one; its next update
    uses the speed (the estimate moves towards the measurement)."""
    p = TrackerParams(sigma_vm=0.3, sigma_v0=1.5)
    tr = track_step(MultiTracker(), Detections(["a", "b"], [0.0, 0.0], 0.0, [8.0, np.nan]), 0.0, p)
    by = {t.lane: t for t in tr}
    assert np.isclose(by["a"].P[1, 1], 0.09) and np.isclose(by["b"].P[1, 1], 1.5**2)
    tr = track_step(tr, Detections(["a"], [0.8], 0.1, [9.0]), 0.1, p)
    a = next(t for t in tr if t.lane == "a")
    assert 8.0 < a.x[1] < 9.0 and a.P[1, 1] < 0.09
    position_only = track_step(
        track_step(MultiTracker(), Detections(["a"], [0.0], 0.0, [8.0]), 0.0, p),
        Detections(["a"], [0.8], 0.1, [8.0]), 0.1, p.model_copy(update={"sigma_vm": None}),
    )  # fmt: skip
    assert next(iter(position_only)).x[1] == pytest.approx(8.0)


def test_censored_variance_recovers_the_generating_noise():
    """Innovations ν ~ N(0, H P⁻ Hᵀ + R_true), kept only inside the gate of the filter's S (with
    the nominal R, too small). For R_true 3 and 6 × nominal the censored ML estimates from 1000
    kept ones are unbiased (mean over 30 draws within 6 % of R_true), where the plain mean of
    the kept ν² − H P⁻ Hᵀ is well below R_true. At 25 × the kept ones are nearly uniform in the
    gate, so one window only shows that R is larger (the tracker's gate then widens and the next
    windows see more: test below)."""
    nominal, hph, gate = 0.09, 0.03, 6.63
    S = hph + nominal
    for k in (3.0, 6.0, 25.0):
        true, ests, plain = k * nominal, [], []
        for seed in range(30):
            nu = np.random.default_rng(seed).normal(0.0, np.sqrt(hph + true), 40000)
            kept = nu[nu**2 <= gate * S][:1000]
            rows = np.stack([kept**2, np.full(kept.size, S), np.full(kept.size, hph)], -1)
            ests.append(censored_variance(rows, gate, nominal))
            plain.append(np.mean(kept**2) - hph)
        if k < 10:
            assert np.mean(ests) == pytest.approx(true, rel=0.06), (true, np.mean(ests))
            assert np.mean(plain) < 0.8 * true
        else:
            assert min(ests) > 2.0 * nominal and 0.5 * true < np.median(ests) < 2.0 * true, ests


def _run_one_object(noise_k: float, steps: int, p: TrackerParams, seed: int = 5):
    """One object in CV motion seen at 10 Hz with position and speed noise noise_k × 0.3
    (m, m/s); returns the tracker and the true state at the end."""
    rng = np.random.default_rng(seed)
    F, Q = _model(0.1, p.q)
    xt = np.array([0.0, 10.0])
    tr = MultiTracker()
    for k in range(steps):
        xt = F @ xt + np.linalg.cholesky(Q) @ rng.standard_normal(2)
        z = xt + noise_k * 0.3 * rng.standard_normal(2)
        tr = track_step(tr, Detections(["a"], [z[0]], 0.1 * k, [z[1]]), 0.1 * k, p)
    return tr, xt


def _nees(tr: MultiTracker, xt: np.ndarray) -> float:
    best = max(tr.tracks, key=lambda k: k.hits)
    e = xt - best.x
    return float(e @ np.linalg.solve(best.P, e))


_ADAPTIVE = TrackerParams(
    sigma_s=0.3, sigma_vm=0.3, sigma_v0=1.5, adapt_window=100, merge_distance=3.0
)


def test_noisier_sensor_is_found_and_tracked_consistently():
    """Sensor noise 5 × nominal, one object, 30 s, 20 seeds: every run finds the sensor
    noisier; the estimates' median is within 25 % of the true 25 × nominal variances; and the
    track is as consistent as the same tracker told the true noise (median NEES within 20 % of
    it; gating leaves both a few lost-track outliers), while the tracker at the nominal noise is
    overconfident (median NEES > 10 × the informed one's)."""
    informed = _ADAPTIVE.model_copy(update={"sigma_s": 1.5, "sigma_vm": 1.5, "adapt_window": None})
    nominal = _ADAPTIVE.model_copy(update={"adapt_window": None})
    est, nees = [], {"adaptive": [], "informed": [], "nominal": []}
    for seed in range(20):
        for name, p in (("adaptive", _ADAPTIVE), ("informed", informed), ("nominal", nominal)):
            tr, xt = _run_one_object(5.0, 300, p, seed=seed)
            nees[name].append(_nees(tr, xt))
            if name == "adaptive":
                est.append(tr.noise_variances(p))
    assert np.min(est) > 4 * 0.09, np.min(est)
    np.testing.assert_allclose(np.median(est, axis=0), [2.25, 2.25], rtol=0.25)
    med = {k: float(np.median(v)) for k, v in nees.items()}
    assert med["adaptive"] == pytest.approx(med["informed"], rel=0.2), med
    assert med["nominal"] > 10 * med["informed"], med


def test_nominal_sensor_keeps_the_nominal_noise():
    """At the nominal noise the estimate never replaces σ_s, σ_vm over 60 s: the tracker works
    exactly as without the estimate."""
    tr, _ = _run_one_object(1.0, 600, _ADAPTIVE, seed=8)
    assert tr.noise_variances(_ADAPTIVE) == (0.09, 0.09)
    ref, _ = _run_one_object(1.0, 600, _ADAPTIVE.model_copy(update={"adapt_window": None}), 8)
    np.testing.assert_array_equal(tr.tracks[0].x, ref.tracks[0].x)


def test_duplicate_tracks_of_a_lane_are_merged():
    """Two tracks of one lane closer than merge_distance: the one with fewer hits goes; tracks
    on other lanes or farther apart stay; without merge_distance both stay."""
    p = TrackerParams(merge_distance=3.0, max_coast=1.0)
    tracks = (
        Track(0, "a", np.array([10.0, 8.0]), np.diag([0.1, 0.1]), 0.0, 9),
        Track(1, "a", np.array([12.0, 8.0]), np.diag([0.1, 0.1]), 0.0, 2),
        Track(2, "b", np.array([11.0, 8.0]), np.diag([0.1, 0.1]), 0.0, 1),
        Track(3, "a", np.array([20.0, 8.0]), np.diag([0.1, 0.1]), 0.0, 1),
    )
    tr = track_step(MultiTracker.from_tracks(tracks), Detections.empty(), 0.1, p)
    assert sorted(k.id for k in tr) == [0, 2, 3]
    off = track_step(MultiTracker.from_tracks(tracks), Detections.empty(), 0.1,
                     p.model_copy(update={"merge_distance": 0.0}))  # fmt: skip
    assert sorted(k.id for k in off) == [0, 1, 2, 3]
