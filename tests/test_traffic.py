"""IDM main-road traffic of the simulation (issue 3) against independent references."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cavplan.road import load_builtin
from cavplan.sim.traffic import IDMParams, idm_acceleration, poses, spawn, step

J = load_builtin("occluded_yield_junction")
P = IDMParams()
LANE = J.target_lane
DT = 0.05


def _equilibrium_gap(v: float, v0: float, p: IDMParams = P) -> float:
    """s_e(v) = (s0 + v T) / sqrt(1 − (v/v0)^δ) [m] (IDM steady state with dv = 0)."""
    return (p.s0 + v * p.T) / np.sqrt(1.0 - (v / v0) ** p.delta)


def test_free_road_reaches_v0_like_the_ode():
    """Free road: v → v0, and the first time v ≥ 0.95 v0 matches the time of the ODE
    dv/dt = a_max (1 − (v/v0)^4) integrated by solve_ivp (RK45, tight tolerances) within 2 %."""
    v0 = J.v_sl
    t = spawn(LANE, [0.0], [0.0], J.v_sl, desired_speed=[v0])
    t_hit, time = None, 0.0
    for _ in range(int(30.0 / DT)):  # 30 s: the vehicle stays on the 350 m lane
        t = step(t, DT)
        time += DT
        if t_hit is None and t.v[0] >= 0.95 * v0:
            t_hit = time
    assert t.v[0] == pytest.approx(v0, rel=1e-4)

    def rhs(_t, v):
        return P.a_max * (1.0 - (v / v0) ** 4)

    def hit(_t, v):
        return v[0] - 0.95 * v0

    hit.terminal = True
    sol = solve_ivp(rhs, (0.0, 60.0), [0.0], events=hit, rtol=1e-10, atol=1e-12)
    t_ref = float(sol.t_events[0][0])
    assert t_hit == pytest.approx(t_ref, rel=0.02)


def test_idm_formula_pointwise():
    """idm_acceleration equals the hand-evaluated IDM formula, inf gap = free road, clipping."""
    v, v0, gap, dv = 6.0, 8.0, 20.0, 1.0
    s_star = P.s0 + v * P.T + v * dv / (2 * np.sqrt(P.a_max * P.b_comf))
    ref = P.a_max * (1 - (v / v0) ** 4 - (s_star / gap) ** 2)
    assert idm_acceleration(v, v0, gap, dv, P) == pytest.approx(ref)
    assert idm_acceleration(v, v0, np.inf, dv, P) == pytest.approx(P.a_max * (1 - (v / v0) ** 4))
    assert idm_acceleration(8.0, 8.0, 0.5, 8.0, P) == -P.a_phys
    assert idm_acceleration(8.0, 8.0, -1.0, 0.0, P) == -P.a_phys
    assert idm_acceleration(0.0, 8.0, np.inf, 0.0, P) == P.a_max


@pytest.mark.parametrize("v", [3.0, 6.0, 7.5])
def test_equilibrium_following_is_stationary(v):
    """Followers at the analytic IDM equilibrium gap s_e(v) behind a leader cruising at its own
    v0 = v keep speed and gaps (|Δv| < 1e-9 m/s, |Δgap| < 1e-6 m) for 20 s."""
    v0 = J.v_sl
    gap = _equilibrium_gap(v, v0)
    s = 150.0 - np.arange(4) * (gap + P.length)
    t = spawn(LANE, s, v, J.v_sl, desired_speed=[v, v0, v0, v0])
    for _ in range(int(20.0 / DT)):
        t = step(t, DT)
    np.testing.assert_allclose(t.v, v, atol=1e-9)
    np.testing.assert_allclose(np.diff(t.s) - P.length, gap, atol=1e-6)


@pytest.mark.parametrize("seed", range(50))
def test_platoon_behind_hard_braking_leader_never_collides(seed):
    """6 vehicles with random speeds, gaps (0.7–1.5 × s_e) and drivers; the leader brakes at
    −6 m/s² to standstill (imposed from outside). Every bumper-to-bumper gap stays > 0 and the
    platoon comes to rest."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(4.0, J.v_sl, 6)
    t = spawn(LANE, np.zeros(6), v, J.v_sl, rng=rng)
    v0 = t.v0
    order = np.argsort(t.ids)
    gaps = [_equilibrium_gap(min(vi, 0.99 * v0i), v0i) * rng.uniform(0.7, 1.5)
            for vi, v0i in zip(v[1:], v0[order][1:], strict=True)]  # fmt: skip
    s = 200.0 - np.concatenate([[0.0], np.cumsum(np.asarray(gaps) + P.length)])
    t = spawn(LANE, s, v, J.v_sl, desired_speed=v0[order])
    leader = int(t.ids[-1])
    assert leader == 0
    min_gap, b = np.inf, 6.0
    for _ in range(int(25.0 / DT)):
        i = int(np.flatnonzero(t.ids == leader)[0])
        s_l, v_l = t.s[i], t.v[i]
        # leader kinematics imposed exactly: constant −b until standstill
        dt_move = min(DT, v_l / b)
        s_next, v_next = s_l + v_l * dt_move - 0.5 * b * dt_move**2, max(v_l - b * DT, 0.0)
        t = step(t, DT)
        assert t.n == 6 and int(t.ids[-1]) == leader
        s_arr, v_arr = t.s.copy(), t.v.copy()
        s_arr[-1], v_arr[-1] = s_next, v_next
        t = replace(t, s=s_arr, v=v_arr)
        min_gap = min(min_gap, float(np.min(np.diff(t.s) - P.length)))
        assert min_gap > 0.0
    assert np.all(t.v < 1e-6)


def test_turning_vehicle_leaves_and_gap_opens():
    """A vehicle with exit_s slows to ≈ turn_speed at exit_s and is removed on the step it
    reaches exit_s; the close follower, slowed down behind it, then accelerates (a > 0, v rises
    towards v0) — the gap opens."""
    exit_s = 190.0
    t = spawn(LANE, [120.0, 100.0], J.v_sl, J.v_sl, exit_s=[exit_s, np.nan], ids=[7, 8])
    v_turner, v_follow_at_exit, a_after = None, None, None
    for _ in range(int(25.0 / DT)):
        prev = t
        t = step(t, DT)
        if 7 in prev.ids and 7 not in t.ids:
            i = int(np.flatnonzero(prev.ids == 7)[0])
            assert prev.s[i] < exit_s <= prev.s[i] + prev.v[i] * DT + 1e-9
            v_turner = prev.v[i]
            v_follow_at_exit = float(t.v[0])
        elif v_follow_at_exit is not None and a_after is None:
            a_after = (t.v[0] - prev.v[0]) / DT
    assert v_turner == pytest.approx(P.turn_speed, abs=0.3)
    assert v_follow_at_exit < 0.9 * J.v_sl  # it had to slow down behind the turner
    assert a_after > 0.5
    assert t.ids.tolist() == [8]
    assert t.v[0] == pytest.approx(J.v_sl, rel=1e-3)


def test_vehicles_removed_at_lane_end():
    """Vehicles are removed once s ≥ lane length (350 m for the target lane); the others stay."""
    assert LANE.centre.length == pytest.approx(350.0)
    t = spawn(LANE, [349.0, 300.0], J.v_sl, J.v_sl, ids=[1, 2])
    t = step(t, 0.5)
    assert t.ids.tolist() == [2]
    for _ in range(100):
        t = step(t, 0.5)
    assert t.n == 0
    x, y, yaw, v = poses(t, LANE)
    assert x.shape == y.shape == yaw.shape == v.shape == (0,)


@pytest.mark.parametrize("lane", [J.target_lane, J.opposite_lane], ids=["target", "opposite"])
def test_poses_lie_on_the_lane_centre(lane):
    """Poses are on the lane centre (Frenet |d| < 1e-6 m, yaw = centre heading) and match the
    analytic straight lanes: target y = −w/2, x = −200 + s, yaw 0; opposite y = +w/2,
    x = 150 − s, yaw π."""
    s = np.random.default_rng(3).uniform(0.0, lane.centre.length, 30)
    t = spawn(lane, s, 5.0, J.v_sl, rng=np.random.default_rng(4))
    x, y, yaw, v = poses(t, lane)
    _, d = lane.centre.to_frenet(np.column_stack([x, y]))
    assert np.max(np.abs(d)) < 1e-6
    w = J.params.lane_width
    if lane is J.target_lane:
        np.testing.assert_allclose(x, -200.0 + t.s, atol=1e-9)
        np.testing.assert_allclose(y, -0.5 * w, atol=1e-9)
        np.testing.assert_allclose(np.cos(yaw), 1.0, atol=1e-12)
    else:
        np.testing.assert_allclose(x, 150.0 - t.s, atol=1e-9)
        np.testing.assert_allclose(y, 0.5 * w, atol=1e-9)
        np.testing.assert_allclose(np.cos(yaw), -1.0, atol=1e-12)
    np.testing.assert_allclose(v, 5.0)


def test_spawn_is_deterministic_and_factors_clipped():
    """Same Generator seed → identical desired speeds; all v0/v_sl within [0.9, 1.1]; the
    snapshot is immutable (arrays read-only) and step returns a new object."""
    a = spawn(LANE, np.linspace(0, 300, 200), 5.0, J.v_sl, rng=np.random.default_rng(11))
    b = spawn(LANE, np.linspace(0, 300, 200), 5.0, J.v_sl, rng=np.random.default_rng(11))
    np.testing.assert_array_equal(a.v0, b.v0)
    f = a.v0 / J.v_sl
    assert f.min() >= 0.9 and f.max() <= 1.1 and f.std() > 0.02
    with pytest.raises(ValueError):
        a.s[0] = 1.0
    c = step(a, DT)
    assert c is not a and np.all(a.v == 5.0)


def test_obstacle_is_followed():
    """A stationary obstacle (e.g. the stopped ego) ahead: the vehicle stops behind it with a
    gap between 0 and s0 + 0.5 m (IDM standstill gap s0)."""
    t = spawn(LANE, [100.0], J.v_sl, J.v_sl)
    for _ in range(int(60.0 / DT)):
        t = step(t, DT, obstacle_s=[160.0], obstacle_v=[0.0])
    gap = 160.0 - t.s[0] - P.length
    assert t.v[0] < 1e-3
    assert 0.0 < gap < P.s0 + 0.5
