"""Compiled fast paths of the simulator against their readable numpy references.

Independent truth: the numpy implementations that the kernels claim to reproduce
(``traffic.step`` / ``traffic.accelerations``, ``vehicle.step``, ``lane_prediction`` per track,
``ReferencePath.to_frenet``), plus hand-built geometry where it exists: points constructed with
``from_frenet`` at known (s, d), and the straight main-road lanes of the built-in junction whose
arc length is s = x + main_road_west (eastbound) or s = main_road_east − x (westbound). All
random inputs come from seeded numpy Generators. Units: SI (m, s, m/s, m/s², rad).
"""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.environment.lanes import assign_lanes
from cavplan.environment.tracking import Track, TrackerParams, lane_prediction, lane_predictions
from cavplan.road import load_builtin
from cavplan.sim import traffic
from cavplan.sim.kernels import idm_accelerations
from cavplan.sim.traffic import IDMParams, idm_param_vector, spawn
from cavplan.vehicle import model as vehicle
from cavplan.vehicle.model import VehicleModel, param_vector

J = load_builtin("occluded_yield_junction")
LANE = J.target_lane
W = J.params.lane_width
WEST = J.params.main_road_west
EAST = J.params.main_road_east

RTOL, ATOL = 1e-12, 1e-9


# ---------------------------------------------------------------------------- IDM traffic


def _random_params(rng: np.random.Generator) -> IDMParams:
    if rng.random() < 0.5:
        return IDMParams()
    return IDMParams(
        a_max=float(rng.uniform(0.8, 2.5)),
        b_comf=float(rng.uniform(1.0, 3.0)),
        T=float(rng.uniform(0.5, 2.0)),
        s0=float(rng.uniform(0.5, 3.0)),
        delta=float(rng.choice([2.0, 4.0, 3.3])),
        length=float(rng.uniform(3.5, 6.0)),
        turn_speed=float(rng.uniform(2.0, 5.0)),
        turn_distance=float(rng.uniform(10.0, 30.0)),
    )


def _random_case(rng: np.random.Generator):
    """(traffic, obstacle kwargs, dt) of one random lane situation."""
    p = _random_params(rng)
    n = int(rng.integers(0, 9))
    gaps = []
    for _ in range(max(n - 1, 0)):
        kind = rng.random()
        if kind < 0.6:  # ordinary following distance
            gaps.append(p.length + rng.uniform(1.0, 40.0))
        elif kind < 0.8:  # near collision: bumpers a few cm apart
            gaps.append(p.length + rng.uniform(0.01, 0.5))
        else:  # overlapping vehicles (bumper gap ≤ 0), positions still distinct
            gaps.append(rng.uniform(0.2, p.length))
    span = float(np.sum(gaps))
    # some lanes end within a step of the lane end, so vehicles leave
    if rng.random() < 0.2:
        start = LANE.centre.length - span - rng.uniform(0.05, 1.0)
    else:
        start = rng.uniform(0.0, max(LANE.centre.length - span - 2.0, 0.0))
    s = start + np.concatenate([[0.0], np.cumsum(gaps)]) if n else np.zeros(0)
    v = rng.uniform(0.0, 15.0, n)
    v[rng.random(n) < 0.15] = 0.0
    exit_s = np.full(n, np.nan)
    for i in range(n):
        r = rng.random()
        if r < 0.2:  # turning vehicle inside the slow-down zone
            exit_s[i] = s[i] + rng.uniform(0.01, p.turn_distance)
        elif r < 0.3:  # about to turn off within this step
            exit_s[i] = s[i] + rng.uniform(0.0, 0.3)
        elif r < 0.4:  # turner still before its zone
            exit_s[i] = s[i] + p.turn_distance + rng.uniform(0.1, 30.0)
    v_sl = float(rng.uniform(5.0, 20.0))
    t = spawn(LANE, s, v, v_sl, rng=rng, params=p, exit_s=exit_s, ids=rng.permutation(n) + 10)
    obs: dict = {}
    if rng.random() < 0.5:
        if n and rng.random() < 0.15:
            o_s = float(t.s[int(rng.integers(0, n))])  # exact tie with a vehicle
        elif n:
            o_s = float(rng.uniform(t.s[0] - 10.0, t.s[-1] + 30.0))
        else:
            o_s = float(rng.uniform(0.0, 300.0))
        obs["obstacle_s"] = o_s
        obs["obstacle_v"] = float(rng.uniform(0.0, 15.0))
        if rng.random() < 0.5:
            obs["obstacle_length"] = float(rng.uniform(3.0, 12.0))
    dt = float(rng.choice([0.01, 0.1]))
    return t, obs, dt


def _cases(seed: int, n: int):
    rng = np.random.default_rng(seed)
    return [_random_case(rng) for _ in range(n)]


SEEDS = list(range(8))  # 8 × 25 = 200 random lanes


@pytest.mark.parametrize("seed", SEEDS)
def test_traffic_step_fast_equals_numpy_step(seed):
    """step_fast gives the same ids (hence the same removals and order), s and v as step,
    over three chained steps (both fed the reference's previous output)."""
    n_removed = 0
    for k, (t, obs, dt) in enumerate(_cases(seed, 25)):
        for _ in range(3):
            ref = traffic.step(t, dt, **obs)
            fast = traffic.step_fast(t, dt, **obs)
            msg = f"seed {seed} case {k}: s={t.s}, v={t.v}, exit={t.exit_s}, obs={obs}, dt={dt}"
            np.testing.assert_array_equal(fast.ids, ref.ids, err_msg=msg)
            np.testing.assert_allclose(fast.s, ref.s, rtol=RTOL, atol=ATOL, err_msg=msg)
            np.testing.assert_allclose(fast.v, ref.v, rtol=RTOL, atol=ATOL, err_msg=msg)
            for name in ("v0", "length", "exit_s"):
                np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), msg)
            assert fast.lane_length == ref.lane_length and fast.params == ref.params
            assert np.all(np.diff(fast.s) >= 0.0), msg
            assert np.all(fast.v >= 0.0), msg
            n_removed += t.n - ref.n
            t = ref
    assert n_removed > 0  # the cases do exercise the removal of turners / leavers


@pytest.mark.parametrize("seed", SEEDS)
def test_idm_accelerations_kernel_equals_numpy(seed):
    """The compiled acceleration kernel equals traffic.accelerations on the same inputs."""
    for k, (t, obs, _dt) in enumerate(_cases(seed, 25)):
        ref = traffic.accelerations(t, **obs)
        if "obstacle_s" in obs:
            o_s = np.array([obs["obstacle_s"]])
            o_v = np.array([obs["obstacle_v"]])
            o_l = np.array([obs.get("obstacle_length", t.params.length)])
        else:
            o_s = o_v = o_l = np.zeros(0)
        a = idm_accelerations(
            t.s, t.v, t.v0, t.length, t.exit_s, o_s, o_v, o_l, idm_param_vector(t.params)
        )
        msg = f"seed {seed} case {k}: s={t.s}, v={t.v}, exit={t.exit_s}, obs={obs}"
        np.testing.assert_allclose(a, ref, rtol=RTOL, atol=ATOL, err_msg=msg)
        p = t.params
        assert np.all((a >= -p.a_phys) & (a <= p.a_max)), msg


def test_idm_kernel_equals_numpy_on_obstacle_ties():
    """Exact ties the random cases never hit: an obstacle whose rear is exactly at a
    vehicle's front (followed), one just behind it (alongside: not followed), two obstacles,
    a duplicate, one of zero length, and an obstacle level with the next vehicle."""
    p = IDMParams()
    t = spawn(LANE, [40.0, 50.0, 60.0], [8.0, 6.0, 5.0], 10.0, params=p)
    front = t.s + 0.5 * t.length
    half = 0.5 * p.length
    cases = [
        [front[0] + half],  # rear exactly at vehicle 0's front: followed
        [front[0] + half - 1e-9],  # a hair behind: alongside, not followed
        [front[1] + half, front[1] + half],  # a duplicate
        [front[0] + 3.0 + half, front[1] + 0.5 + half],
        [t.s[1]],  # level with vehicle 1: vehicle 0 follows vehicle 1 (tie: the vehicle)
    ]
    for o_s in cases:
        o_s = np.array(o_s, dtype=float)
        for o_l in (np.full(o_s.size, p.length), np.zeros(o_s.size)):
            o_v = np.full(o_s.size, 2.0)
            ref = traffic.accelerations(t, o_s, o_v, o_l)
            a = idm_accelerations(t.s, t.v, t.v0, t.length, t.exit_s, o_s, o_v, o_l,
                                  idm_param_vector(p))  # fmt: skip
            np.testing.assert_allclose(a, ref, rtol=RTOL, atol=ATOL, err_msg=str((o_s, o_l)))
    # the hair: vehicle 0 is free of the obstacle (its leader is vehicle 1, 5.5 m ahead)
    free = traffic.accelerations(t)
    got = traffic.accelerations(t, [front[0] + half - 1e-9], [0.0], [p.length])
    assert got[0] == free[0]
    assert traffic.accelerations(t, [front[0] + half + 0.2], [0.0], [p.length])[0] == -p.a_phys


def test_idm_step_fast_hand_cases():
    """Two situations evaluated by hand: a free vehicle and one stopping behind a wall."""
    p = IDMParams()
    # free road, v = v0/2: a = a_max (1 − 0.5⁴), ballistic update
    t = spawn(LANE, [50.0], [5.0], 10.0, params=p)
    a = p.a_max * (1.0 - 0.5**4)
    out = traffic.step_fast(t, 0.1)
    assert out.v[0] == pytest.approx(5.0 + a * 0.1, rel=1e-14)
    assert out.s[0] == pytest.approx(50.0 + 0.5 + 0.5 * a * 0.01, rel=1e-14)
    # 0.1 m behind a standing obstacle: the IDM term exceeds a_phys, so −a_phys; it stops
    # within the step at s + v²/(2 a_phys)
    t = spawn(LANE, [50.0], [0.5], 10.0, params=p)
    out = traffic.step_fast(t, 0.1, obstacle_s=54.6, obstacle_v=0.0)
    assert out.v[0] == 0.0
    assert out.s[0] == pytest.approx(50.0 + 0.25 / (2.0 * p.a_phys), rel=1e-14)
    # alongside an obstacle (its rear 0.25 m behind the front): not followed, free road
    t = spawn(LANE, [50.0], [5.0], 10.0, params=p)
    for step in (traffic.step_fast, traffic.step):
        out = step(t, 0.1, obstacle_s=54.25, obstacle_v=0.0)
        assert out.v[0] == pytest.approx(5.0 + a * 0.1, rel=1e-14)


# ---------------------------------------------------------------------------- vehicle model


def _random_model(rng: np.random.Generator) -> VehicleModel:
    if rng.random() < 0.5:
        return VehicleModel()
    return VehicleModel(
        wheelbase=float(rng.uniform(2.3, 3.2)),
        v_char=float(rng.uniform(10.0, 30.0)),
        delta_max=float(rng.uniform(0.3, 0.7)),
        delta_rate_max=float(rng.uniform(0.3, 1.5)),
        tau_delta=float(rng.uniform(0.05, 0.3)),
        tau_a=float(rng.uniform(0.1, 0.5)),
        a_min=float(rng.uniform(-9.0, -3.0)),
        a_max=float(rng.uniform(1.5, 4.0)),
    )


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_vehicle_step_fast_equals_numpy_rk4(seed):
    """vehicle.step_fast (one state) equals vehicle.step over 150 chained RK4 steps, including
    standstill with braking commands, commands beyond the limits and full steering."""
    rng = np.random.default_rng(100 + seed)
    n_stopped = 0
    for case in range(12):
        m = _random_model(rng)
        pv = param_vector(m)
        x = np.array(
            [
                rng.uniform(-100, 100),
                rng.uniform(-100, 100),
                rng.uniform(-np.pi, np.pi),
                0.0 if case % 3 == 0 else rng.uniform(0.0, 20.0),
                rng.uniform(-m.delta_max, m.delta_max),
                rng.uniform(m.a_min, m.a_max),
            ]
        )
        dt = float(rng.choice([0.01, 0.02, 0.05, 0.1]))
        xr, xf = x.copy(), x.copy()
        ref, fast, cmds = [], [], []
        for k in range(150):
            if k % 25 == 0:  # new command every 25 steps, often beyond the limits
                u = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-12.0, 8.0)])
                if case % 3 == 0 and k == 0:
                    u[1] = -10.0  # standing vehicle commanded to brake hard
            xr = vehicle.step(xr, u, dt, m)
            xf = vehicle.step_fast(xf, u, dt, pv)
            ref.append(xr)
            fast.append(xf)
            cmds.append(u)
        ref, fast = np.array(ref), np.array(fast)
        msg = f"seed {seed} case {case}: x0={x}, commands={np.array(cmds)[::25]}, dt={dt}, {m}"
        np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-9, err_msg=msg)
        assert np.all(fast[:, 3] >= 0.0), msg
        assert np.all(np.abs(fast[:, 4]) <= m.delta_max + 1e-15), msg
        assert np.all((fast[:, 5] >= m.a_min - 1e-15) & (fast[:, 5] <= m.a_max + 1e-15)), msg
        n_stopped += int(np.count_nonzero(fast[:, 3] == 0.0))
    assert n_stopped > 0  # standstill was exercised


def test_vehicle_step_fast_standstill_by_hand():
    """At rest with a braking command the vehicle does not move and its acceleration is 0."""
    m = VehicleModel()
    x = np.array([1.0, 2.0, 0.3, 0.0, 0.1, -2.0])
    out = vehicle.step_fast(x, np.array([0.0, -20.0]), 0.05, param_vector(m))
    np.testing.assert_array_equal(out[:4], x[:4])
    assert out[5] == 0.0


def test_vehicle_step_fast_rejects_non_finite():
    m = VehicleModel()
    x = np.zeros(6)
    with pytest.raises(ValueError):
        vehicle.step_fast(x, np.array([np.nan, 0.0]), 0.1, param_vector(m))
    with pytest.raises(ValueError):
        vehicle.step_fast(np.array([0, 0, 0, np.inf, 0, 0.0]), np.zeros(2), 0.1, param_vector(m))


# ---------------------------------------------------------------------------- lane predictions


def _random_tracks(rng: np.random.Generator, n: int) -> list[Track]:
    out = []
    for i in range(n):
        A = rng.normal(size=(2, 2))
        P = A @ A.T + np.diag([0.01, 0.01])
        x = np.array([rng.uniform(0, 300), rng.uniform(-2, 15)])
        tlu = float(rng.uniform(0.0, 5.0))
        out.append(Track(i, str(rng.choice(["target", "opposite"])), x, P, tlu, 3))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_lane_predictions_equal_per_track(seed):
    """Batch closed form == lane_prediction per track (τ, μ, σ), and μ = s + v (age + τ) and
    σ² from the textbook F P Fᵀ + Q evaluated here by hand."""
    rng = np.random.default_rng(200 + seed)
    for horizon, dt in ((10.0, 0.1), (3.0, 0.25), (5.0, 0.5)):
        p = TrackerParams(q=float(rng.uniform(0.05, 3.0)))
        tracks = _random_tracks(rng, int(rng.integers(1, 8)))
        t_max = max(tr.t_last_update for tr in tracks)
        t_now = t_max if rng.random() < 0.3 else t_max + float(rng.uniform(0.0, 2.0))
        tau, mu, sigma, x0 = lane_predictions(tracks, t_now, horizon, dt, p)
        for k, tr in enumerate(tracks):
            ref = lane_prediction(tr, t_now, horizon, dt, p)
            np.testing.assert_allclose(tau, ref.t, rtol=0, atol=1e-12)
            np.testing.assert_allclose(mu[k], ref.mu, rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(sigma[k], ref.sigma, rtol=1e-10, atol=1e-12)
            # hand propagation over age + τ in one go (the CV model is a semigroup)
            h = (t_now - tr.t_last_update) + tau
            np.testing.assert_allclose(mu[k], tr.x[0] + tr.x[1] * h, rtol=1e-12, atol=1e-9)
            var = tr.P[0, 0] + 2 * tr.P[0, 1] * h + tr.P[1, 1] * h**2 + p.q * h**3 / 3
            np.testing.assert_allclose(sigma[k] ** 2, var, rtol=1e-10)
            np.testing.assert_allclose(x0[k], [tr.x[0] + tr.x[1] * h[0], tr.x[1]], rtol=1e-12)
        assert tau.size == int(np.floor(horizon / dt + 1e-9)) + 1
        assert tau[-1] == pytest.approx(horizon)


def test_lane_predictions_reject_t_now_before_an_update():
    rng = np.random.default_rng(7)
    tracks = _random_tracks(rng, 4)
    lu = sorted(tr.t_last_update for tr in tracks)
    t_now = 0.5 * (lu[-2] + lu[-1])  # after all updates but the latest one
    with pytest.raises(ValueError):
        lane_predictions(tracks, t_now)
    latest = max(tracks, key=lambda tr: tr.t_last_update)
    with pytest.raises(ValueError):
        lane_prediction(latest, t_now)
    tau, mu, sigma, x0 = lane_predictions([], 1.0)
    assert mu.shape == (0, tau.size) and sigma.shape == (0, tau.size) and x0.shape == (0, 2)


# ---------------------------------------------------------------------------- Frenet projection


@pytest.mark.parametrize("path_name", ["ego_route", "target_centre"])
def test_to_frenet_near_equals_to_frenet(path_name):
    """to_frenet_near(xy, s_guess = s + U(±2 m)) recovers the (s, d) a point was built from
    with from_frenet, and equals the global to_frenet."""
    path = J.ego_route if path_name == "ego_route" else J.target_lane.centre
    rng = np.random.default_rng(300)
    n = 400
    s_true = rng.uniform(0.5, path.length - 0.5, n)
    s_true[:40] = rng.uniform(J.s_curve_start, J.s_exit, 40)  # dense on the S-curve
    d_true = rng.uniform(-2.0, 2.0, n)
    xy = path.from_frenet(s_true, d_true)
    s_glob, d_glob = path.to_frenet(xy)
    for i in range(n):
        guess = s_true[i] + rng.uniform(-2.0, 2.0)
        s, d = path.to_frenet_near(xy[i], guess)
        assert isinstance(s, float) and isinstance(d, float)
        assert s == pytest.approx(s_true[i], abs=1e-6), i
        assert d == pytest.approx(d_true[i], abs=1e-6), i
        assert s == pytest.approx(s_glob[i], abs=1e-6), i
        assert d == pytest.approx(d_glob[i], abs=1e-6), i


# ---------------------------------------------------------------------------- lane assignment


def test_assign_lanes_main_road_by_geometry():
    """Target lane (y = −w/2, east): s = x + main_road_west; opposite (y = +w/2, west):
    s = main_road_east − x; speed factor cos Δψ = 1 on the centre line."""
    lanes = (J.target_lane, J.opposite_lane)
    x = np.linspace(-190.0, 140.0, 23)
    xy_t = np.column_stack([x, np.full_like(x, -0.5 * W)])
    idx, s, c = assign_lanes(lanes, xy_t, np.zeros_like(x))
    np.testing.assert_array_equal(idx, 0)
    np.testing.assert_allclose(s, x + WEST, atol=1e-9)
    np.testing.assert_allclose(c, 1.0, atol=1e-12)
    xy_o = np.column_stack([x, np.full_like(x, 0.5 * W)])
    idx, s, c = assign_lanes(lanes, xy_o, np.full_like(x, np.pi))
    np.testing.assert_array_equal(idx, 1)
    np.testing.assert_allclose(s, EAST - x, atol=1e-9)
    np.testing.assert_allclose(c, 1.0, atol=1e-12)
    # wrong-way driver on the target lane: neither lane accepts it
    idx, s, c = assign_lanes(lanes, xy_t[:3], np.full(3, np.pi))
    np.testing.assert_array_equal(idx, -1)
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))


def test_assign_lanes_gates():
    """Heading gate 60°, lateral gate w/2 + margin (0.5 m), and the centre line's extent."""
    lanes = (J.target_lane, J.opposite_lane)
    y = -0.5 * W
    xy = np.array([[-100.0, y]] * 2)
    idx, _, c = assign_lanes(lanes, xy, np.deg2rad([59.0, 61.0]))
    np.testing.assert_array_equal(idx, [0, -1])
    assert c[0] == pytest.approx(np.cos(np.deg2rad(59.0)), rel=1e-9)
    d_ok, d_bad = 0.5 * W + 0.45, 0.5 * W + 0.55  # south of the target lane, off the minor road
    xy = np.array([[-100.0, y - d_ok], [-100.0, y - d_bad]])
    idx, s, _ = assign_lanes(lanes, xy, np.zeros(2))
    np.testing.assert_array_equal(idx, [0, -1])
    assert s[0] == pytest.approx(-100.0 + WEST, abs=1e-9)
    xy = np.array([[-WEST - 1.0, y], [EAST + 1.0, y], [-WEST + 1.0, y]])
    idx, s, _ = assign_lanes(lanes, xy, np.zeros(3))
    np.testing.assert_array_equal(idx, [-1, -1, 0])
    assert s[2] == pytest.approx(1.0, abs=1e-9)


def test_assign_lanes_minor_road_and_shared_centre():
    """On the approach (route s = 60, heading north) the ego lane; after the merge the ego route
    and the target lane centre coincide, and the earlier lane in the list wins the tie."""
    route = J.ego_route
    lanes = (J.target_lane, J.opposite_lane, J.ego_lane)
    p60 = route.point_at(np.array([60.0]))
    idx, s, c = assign_lanes(lanes, p60, np.array([0.5 * np.pi]))
    assert idx[0] == 2
    assert s[0] == pytest.approx(60.0, abs=1e-6)
    assert c[0] == pytest.approx(1.0, abs=1e-12)
    # on the shared centre line east of the merge point (x = 0, y = −w/2), heading east
    xy = np.array([[50.0, -0.5 * W], [5.0, -0.5 * W + 0.3]])
    idx, s, _ = assign_lanes(lanes, xy, np.zeros(2))
    np.testing.assert_array_equal(idx, [0, 0])
    np.testing.assert_allclose(s, xy[:, 0] + WEST, atol=1e-6)
    idx, s, _ = assign_lanes((J.ego_lane, J.target_lane), xy, np.zeros(2))
    np.testing.assert_array_equal(idx, [0, 0])
    np.testing.assert_allclose(s, xy[:, 0] + J.s_exit, atol=1e-6)  # route s past the merge
    idx, _, _ = assign_lanes((J.opposite_lane, J.ego_lane, J.target_lane), xy, np.zeros(2))
    np.testing.assert_array_equal(idx, [1, 1])
    idx, s, c = assign_lanes(lanes, np.zeros((0, 2)), np.zeros(0))
    assert idx.shape == s.shape == c.shape == (0,)
