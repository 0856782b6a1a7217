"""Tests of the set-based safety layer, the speed limits and the emergency brake.

Modules: ``cavplan.safety`` (safe distance, stop set, passageway, reachable interval),
``cavplan.context.speed_limits`` and ``longitudinal.candidates.emergency_brake``. Every test
compares against an independent truth computed here: brute-force simulation of the brakings on a
fine time grid (velocity profiles integrated with the trapezoid rule), brute-force loops over the
grid, the route's raw curvature samples, or numerical integration of the returned signals.
"""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.context.speed_limits import (
    constant_curve_profile,
    curvature_speed_limit,
    dynamic_limit_exceeded,
    speed_limit_profile,
)
from cavplan.longitudinal.candidates import emergency_brake, time_grid
from cavplan.road import load_builtin
from cavplan.safety.iss import in_stop_set, passageway
from cavplan.safety.reachability import reachable_interval
from cavplan.safety.safe_distance import safe_distance, stopping_distance

RNG_SEED = 20240612
N_FINE = 200_001  # points of the brute-force time grids


@pytest.fixture(scope="module")
def junction():
    return load_builtin("occluded_yield_junction")


# --------------------------------------------------------------------------- brute force helpers


def cumtrapz0(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral of y over t starting at 0 (same length as t)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


def braking_speed(t: np.ndarray, v0: float, delay: float, decel: float) -> np.ndarray:
    """Speed of a vehicle keeping v0 for `delay` seconds, then braking with |decel| to 0.

    Built step by step on the grid (the velocity is integrated, not its closed-form position).
    """
    v = np.empty_like(t)
    v[0] = v0
    dt = np.diff(t)
    for_brake = t[1:] > delay
    # integrate v' = −decel·[t > delay]·[v > 0] with exact handling of the switch instant
    brake_time = np.clip(t[1:] - np.maximum(t[:-1], delay), 0.0, dt) * for_brake
    v[1:] = v0 - decel * np.cumsum(brake_time)
    return np.maximum(v, 0.0)


def simulated_safe_gap(v_f: float, v_l: float, delta: float, a_f: float, a_l: float) -> float:
    """Smallest initial gap keeping gap(t) ≥ 0 for all t: −min_t (gap(t) − gap(0)), ≥ 0."""
    t_end = max(delta + v_f / a_f, v_l / a_l) + 0.5
    t = np.linspace(0.0, t_end, N_FINE)
    x_f = cumtrapz0(braking_speed(t, v_f, delta, a_f), t)
    x_l = cumtrapz0(braking_speed(t, v_l, 0.0, a_l), t)
    gap_change = x_l - x_f  # gap(t) − gap(0)
    return max(0.0, -float(gap_change.min()))


def simulated_stop_distance(v0: float, delta: float, a_brake: float) -> float:
    t_end = delta + v0 / a_brake + 0.5
    t = np.linspace(0.0, t_end, N_FINE)
    return float(cumtrapz0(braking_speed(t, v0, delta, a_brake), t)[-1])


def random_safe_distance_cases(n: int, seed: int) -> list[tuple[float, float, float, float, float]]:
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        v_f, v_l = rng.uniform(0.0, 25.0, 2)
        delta = rng.uniform(0.0, 1.5)
        a_f, a_l = rng.uniform(1.0, 10.0, 2)
        kind = i % 6
        if kind == 1:
            v_l = 0.0
        elif kind == 2:
            v_f = 0.0
        elif kind == 3:
            a_f = a_l  # equal braking
        elif kind == 4:  # follower brakes harder than the leader
            a_f, a_l = max(a_f, a_l) + 0.5, min(a_f, a_l)
        elif kind == 5:  # follower brakes weaker than the leader
            a_f, a_l = min(a_f, a_l), max(a_f, a_l) + 0.5
        cases.append((float(v_f), float(v_l), float(delta), float(a_f), float(a_l)))
    return cases


def leader_outlives_follower(v_f, v_l, delta, a_f, a_l) -> bool:
    """D_cross region of docs/design.md §3 *and* the speeds really equalise at a positive speed.

    With v_l' = v_l − |a_l|δ the speeds meet at τ = (v_f − v_l')/(|a_f| − |a_l|) after δ at speed
    v_l' − |a_l|τ, which is positive iff v_l'/|a_l| > v_f/|a_f|.
    """
    v_lp = v_l - a_l * delta
    return a_f > a_l and 0.0 < v_lp < v_f and v_lp * a_f <= a_l * v_f


CASES = random_safe_distance_cases(180, RNG_SEED)
GOOD_CASES = [c for c in CASES if not leader_outlives_follower(*c)]
BAD_CASES = [c for c in CASES if leader_outlives_follower(*c)]


# --------------------------------------------------------------------------- safe distance


def test_case_mix_covers_all_regimes():
    """The random cases include a_f > a_l, a_f < a_l, a_f = a_l, v_l = 0 and v_f = 0."""
    arr = np.array(GOOD_CASES)
    assert np.any(arr[:, 3] > arr[:, 4]) and np.any(arr[:, 3] < arr[:, 4])
    assert np.any(arr[:, 3] == arr[:, 4])
    assert np.any(arr[:, 1] == 0.0) and np.any(arr[:, 0] == 0.0)
    # the cross-over branch (speeds equalise while both still move) is exercised
    crossing = [c for c in GOOD_CASES if c[3] > c[4] and 0 < c[1] - c[4] * c[2] < c[0]]
    assert len(crossing) >= 5
    assert len(GOOD_CASES) >= 150


@pytest.mark.parametrize("case", GOOD_CASES)
def test_safe_distance_equals_brute_force_minimal_gap(case):
    """safe_distance equals the minimal initial gap found by simulating both brakings.

    Truth: follower keeps v_f for δ then brakes |a_f|, leader brakes |a_l| at t = 0, both stop at 0;
    velocities integrated with the trapezoid rule on 200,001 points; gap = −min_t(gap(t) − gap(0)).
    """
    v_f, v_l, delta, a_f, a_l = case
    truth = simulated_safe_gap(*case)
    got = float(safe_distance(np.array(v_f), np.array(v_l), delta, a_f, a_l))
    assert got == pytest.approx(truth, abs=1e-3)


@pytest.mark.parametrize("case", CASES)
def test_safe_distance_never_below_brute_force(case):
    """Safety direction on every random case: Δ_safe is never smaller than the simulated gap."""
    assert float(safe_distance(case[0], case[1], *case[2:])) >= simulated_safe_gap(*case) - 1e-3


def test_safe_distance_when_leader_stops_before_speeds_equalise():
    """Exact inputs in the D_cross region whose speeds never equalise at positive speed.

    Truth: brute-force simulation (see simulated_safe_gap). (10, 5, 0.3, 8, 4) → 6.125 m by hand:
    follower stops after 3 + 100/16 = 9.25 m, leader after 25/8 = 3.125 m, difference 6.125 m.
    """
    fixed = [(10.0, 5.0, 0.3, 8.0, 4.0), (30.0, 5.0, 0.0, 8.0, 4.0), (20.0, 10.0, 1.0, 6.0, 4.0)]
    assert simulated_safe_gap(10.0, 5.0, 0.3, 8.0, 4.0) == pytest.approx(6.125, abs=1e-6)
    for case in fixed + BAD_CASES:
        assert float(safe_distance(case[0], case[1], *case[2:])) == pytest.approx(
            simulated_safe_gap(*case), abs=1e-3
        ), case


def test_safe_distance_broadcasts_like_scalar_calls():
    """Vectorised call equals the element-wise calls (broadcast over v_f × v_l)."""
    v_f = np.linspace(0, 15, 7)[:, None]
    v_l = np.linspace(0, 15, 5)[None, :]
    grid = safe_distance(v_f, v_l, 0.3, 4.0, 6.0)
    assert grid.shape == (7, 5)
    for i in range(7):
        for k in range(5):
            assert grid[i, k] == pytest.approx(
                simulated_safe_gap(float(v_f[i, 0]), float(v_l[0, k]), 0.3, 4.0, 6.0), abs=1e-3
            )


# --------------------------------------------------------------------------- stop set


@pytest.mark.parametrize("seed", range(3))
def test_stopping_distance_matches_simulation(seed):
    """stopping_distance equals the simulated distance of keep-speed-for-δ-then-brake."""
    rng = np.random.default_rng(RNG_SEED + seed)
    for _ in range(12):
        v0 = float(rng.uniform(0, 20))
        delta = float(rng.uniform(0, 1.2))
        a = float(rng.uniform(1, 9))
        truth = simulated_stop_distance(v0, delta, a)
        assert float(stopping_distance(np.array(v0), delta, a)) == pytest.approx(truth, abs=1e-4)
    # a standing vehicle needs no distance; a negative speed is treated as standing
    assert float(stopping_distance(np.array(0.0), 0.3, 4.0)) == 0.0
    assert float(stopping_distance(np.array(-1.0), 0.3, 4.0)) == 0.0


def test_in_stop_set_agrees_with_simulated_braking_to_the_line():
    """in_stop_set ⇔ the simulated fail-safe braking (δ, |a_min|) stands still before s_stop.

    States within 1 mm of the boundary are skipped (the simulation's resolution).
    """
    rng = np.random.default_rng(RNG_SEED)
    s_stop, delta, a_brake = 149.27, 0.3, 4.0
    s = rng.uniform(100.0, 160.0, 300)
    v = rng.uniform(0.0, 12.0, 300)
    got = in_stop_set(s, v, s_stop, delta, a_brake)
    checked = 0
    t = np.linspace(0.0, delta + 12.0 / a_brake + 0.5, 20_001)
    for si, vi, gi in zip(s, v, got, strict=True):
        s_end = si + cumtrapz0(braking_speed(t, float(vi), delta, a_brake), t)[-1]
        if abs(s_end - s_stop) < 1e-3:
            continue
        assert gi == (s_end <= s_stop), (si, vi, s_end)
        checked += 1
    assert checked > 290
    assert got.any() and (~got).any()


# --------------------------------------------------------------------------- passageway

S_STOP, S_PGA, DELTA, A_BRAKE = 149.27, 167.72, 0.3, 4.0
T_GRID = time_grid(10.0, 0.1)


def brute_force_pnr_pga(s_row, v_row):
    """(leaves, reaches, i_pnr, i_pga) by looping over the states and simulating each braking;
    a trajectory leaves the ISS only if some state cannot stop before s_stop AND neither can its
    final state (one that stops before the line is itself a fail-safe continuation)."""
    t = np.linspace(0.0, DELTA + 20.0 / A_BRAKE + 0.5, 20_001)
    can_stop = []
    for si, vi in zip(s_row, v_row, strict=True):
        s_end = si + cumtrapz0(braking_speed(t, float(max(vi, 0.0)), DELTA, A_BRAKE), t)[-1]
        can_stop.append(s_end <= S_STOP)
    can_stop = np.array(can_stop)
    # a trajectory whose final state can still stop before the line is its own fail-safe
    leaves = not can_stop.all() and not can_stop[-1]
    i_pnr = 0
    if leaves:
        first_out = int(np.flatnonzero(~can_stop)[0])
        i_pnr = max(first_out - 1, 0)  # last state in the stop set before leaving it
    reached = [i for i, si in enumerate(s_row) if si >= S_PGA - 1e-6]
    reaches = bool(reached)
    i_pga = reached[0] if reaches else len(s_row) - 1
    return leaves, reaches, i_pnr, i_pga


def test_passageway_constant_speed_through_the_yield_line():
    """Constant 8 m/s from s = 100: PNR = last state from which braking stops before s_stop.

    Hand check: stopping distance 8·0.3 + 64/8 = 10.4 m, so the last state in the stop set has
    s ≤ 138.87, i.e. t ≤ 4.85 s → grid index 48; s reaches 167.72 at t = 8.465 → index 85.
    """
    s = 100.0 + 8.0 * T_GRID
    v = np.full_like(s, 8.0)
    p = passageway(s[None], v[None], S_STOP, S_PGA, DELTA, A_BRAKE)
    leaves, reaches, i_pnr, i_pga = brute_force_pnr_pga(s, v)
    assert (leaves, reaches, i_pnr, i_pga) == (True, True, 48, 85)
    assert bool(p.leaves_stop_set[0]) is leaves and bool(p.reaches_pga[0]) is reaches
    assert int(p.i_pnr[0]) == i_pnr and int(p.i_pga[0]) == i_pga
    window = p.window(T_GRID.size)[0]
    assert np.array_equal(np.flatnonzero(window), np.arange(48, 86))


def test_passageway_of_a_stopping_trajectory_is_empty():
    """Braking from 8 m/s at 120 m with 2 m/s² stops at 136 m: never leaves the stop set."""
    v = np.maximum(8.0 - 2.0 * T_GRID, 0.0)
    s = 120.0 + cumtrapz0(v, T_GRID)
    assert s[-1] == pytest.approx(136.0, abs=1e-9)
    p = passageway(s[None], v[None], S_STOP, S_PGA, DELTA, A_BRAKE)
    assert brute_force_pnr_pga(s, v)[0] is False
    assert not p.leaves_stop_set[0] and not p.reaches_pga[0]
    assert not p.window(T_GRID.size).any()


def test_passageway_already_past_the_pnr():
    """At 145 m with 8 m/s (needs 10.4 m, only 4.27 left): outside at index 0 → i_pnr = 0."""
    s = 145.0 + 8.0 * T_GRID
    v = np.full_like(s, 8.0)
    p = passageway(s[None], v[None], S_STOP, S_PGA, DELTA, A_BRAKE)
    # s_PGA = 167.72 is passed at t = 2.84 s: first grid index 29 (145 + 8·2.9 = 168.2)
    assert brute_force_pnr_pga(s, v) == (True, True, 0, 29)
    assert int(p.i_pnr[0]) == 0 and bool(p.leaves_stop_set[0])
    assert int(p.i_pga[0]) == 29


def test_passageway_that_never_reaches_the_pga():
    """2 m/s from 140 m: leaves the stop set, ends at 160 m < s_PGA.

    So reaches_pga is False and i_pga = G − 1.
    """
    s = 140.0 + 2.0 * T_GRID
    v = np.full_like(s, 2.0)
    p = passageway(s[None], v[None], S_STOP, S_PGA, DELTA, A_BRAKE)
    leaves, reaches, i_pnr, i_pga = brute_force_pnr_pga(s, v)
    assert leaves and not reaches and i_pga == T_GRID.size - 1
    assert bool(p.leaves_stop_set[0]) and not bool(p.reaches_pga[0])
    assert int(p.i_pnr[0]) == i_pnr and int(p.i_pga[0]) == T_GRID.size - 1


def test_passageway_random_monotone_trajectories_match_brute_force():
    """Batch of random accelerating/decelerating trajectories: each row equals the brute force."""
    rng = np.random.default_rng(RNG_SEED)
    rows_s, rows_v = [], []
    for _ in range(40):
        v0 = rng.uniform(0, 10)
        acc = rng.uniform(-1.5, 1.5)
        v = np.clip(v0 + acc * T_GRID, 0.0, 12.0)
        s = rng.uniform(90, 165) + cumtrapz0(v, T_GRID)
        rows_s.append(s)
        rows_v.append(v)
    s, v = np.array(rows_s), np.array(rows_v)
    p = passageway(s, v, S_STOP, S_PGA, DELTA, A_BRAKE)
    for k in range(s.shape[0]):
        leaves, reaches, i_pnr, i_pga = brute_force_pnr_pga(s[k], v[k])
        assert bool(p.leaves_stop_set[k]) is leaves
        assert bool(p.reaches_pga[k]) is reaches
        assert int(p.i_pga[k]) == i_pga
        if leaves:
            assert int(p.i_pnr[k]) == i_pnr


def test_passageway_without_yield_line():
    """No yield line (s_stop None): nothing ever leaves the stop set."""
    s = 100.0 + 8.0 * T_GRID
    p = passageway(s[None], np.full((1, s.size), 8.0), None, None, DELTA, A_BRAKE)
    assert not p.leaves_stop_set.any() and not p.window(T_GRID.size).any()


# --------------------------------------------------------------------------- reachability


def extreme_drivers(s0, v0, t_fine, v_cap, a_acc, a_brake):
    """Positions of the hardest braker and the hardest accelerator (capped at v_cap), simulated."""
    v_lo = braking_speed(t_fine, v0, 0.0, a_brake)
    dt = np.diff(t_fine)
    v_hi = np.empty_like(t_fine)
    v_hi[0] = v0
    for i, h in enumerate(dt):  # explicit stepping: accelerate while below the cap
        v_hi[i + 1] = v_hi[i] + a_acc * h if v_hi[i] < v_cap else v_hi[i]
        if v_hi[i] < v_cap < v_hi[i + 1]:
            v_hi[i + 1] = v_cap
    return s0 + cumtrapz0(v_lo, t_fine), s0 + cumtrapz0(v_hi, t_fine)


@pytest.mark.parametrize(
    ("s0", "v0", "v_cap", "a_acc", "a_brake"),
    [
        (10.0, 5.0, 9.17, 2.5, 6.0),
        (0.0, 0.0, 9.17, 2.5, 6.0),
        (-30.0, 9.17, 9.17, 2.5, 6.0),
        (50.0, 12.0, 9.17, 2.5, 6.0),  # above the cap: holds its speed
        (5.0, 2.0, 15.0, 1.0, 3.0),
    ],
)
def test_reachable_interval_matches_extreme_drivers(s0, v0, v_cap, a_acc, a_brake):
    """[lo, hi] = positions of max braking / max acceleration capped at v_cap (simulated), and
    contains the positions of random admissible drivers."""
    t_fine = np.linspace(0.0, 10.0, 100_001)
    lo_true, hi_true = extreme_drivers(s0, v0, t_fine, v_cap, a_acc, a_brake)
    t = time_grid(10.0, 0.1)
    lo, hi = reachable_interval(s0, v0, t, v_cap, a_acc, a_brake)
    pick = np.round(t / 1e-4).astype(int)
    np.testing.assert_allclose(lo, lo_true[pick], atol=1e-3)
    np.testing.assert_allclose(hi, hi_true[pick], atol=1e-3)
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):  # random drivers: piecewise-constant admissible accelerations
        acc = rng.uniform(-a_brake, a_acc, 100)
        v = np.empty(101)
        v[0] = v0
        for i in range(100):
            v[i + 1] = min(max(v[i] + 0.1 * acc[i], 0.0), max(v_cap, v0))
        s = s0 + cumtrapz0(v, t)
        assert np.all(s >= lo - 1e-6) and np.all(s <= hi + 1e-6)


# --------------------------------------------------------------------------- speed limits


def test_curve_speed_through_r_12_5():
    """v_max through R = 12.5 m with a⊥,max = 1.45 m/s²: sqrt(18.125) ≈ 4.2573 (paper: ~4 m/s)."""
    v = float(curvature_speed_limit(np.array([1 / 12.5]), 1.45)[0])
    assert v == pytest.approx(4.26, abs=0.01)
    assert float(curvature_speed_limit(np.array([-1 / 12.5]), 1.45)[0]) == v
    assert np.isinf(curvature_speed_limit(np.array([0.0]), 1.45)[0])
    both = speed_limit_profile(np.array([8.333, 8.333, 3.0]), np.array([0.0, 0.08, 0.08]), 1.45)
    np.testing.assert_allclose(both, [8.333, v, 3.0])


def test_constant_curve_profile_on_builtin_route(junction):
    """Piecewise constant: v_sl outside the S-curve, the min-radius speed everywhere inside.

    Truth from the raw route samples: the curved span is [first, last] sample with |κ| > 0,
    min radius = 1/max|κ| (= 12.5 m), and the S-curve's two arcs are less than 10 m apart.
    """
    r = junction.ego_route
    v_sl = 8.333
    prof, curves = constant_curve_profile(r.s, v_sl, r.kappa, 1.45, merge_gap=10.0)
    curved = np.flatnonzero(np.abs(r.kappa) > 1e-9)
    s_first, s_last = r.s[curved[0]], r.s[curved[-1]]
    r_min = 1.0 / np.max(np.abs(r.kappa))
    assert r_min == pytest.approx(12.5, abs=1e-6)
    v_curve = np.sqrt(1.45 * r_min)
    assert len(curves) == 1 and curves[0].min_radius == pytest.approx(12.5)

    s_dense = np.linspace(0.0, r.length, 20_001)
    v = prof(s_dense)
    inside = (s_dense >= s_first) & (s_dense < s_last)
    np.testing.assert_allclose(v[inside], v_curve, rtol=1e-12)
    np.testing.assert_allclose(v[s_dense < s_first], v_sl)
    np.testing.assert_allclose(v[s_dense > s_last], v_sl)
    # piecewise constant with exactly two jumps (into and out of the S-curve)
    assert np.count_nonzero(np.diff(v)) == 2
    # never above eq. 2 at the route samples inside the curved span (the S_RA heuristic is a
    # lower bound on the pointwise limit); the last sample, the arc's end point, is excluded
    pointwise = speed_limit_profile(np.full(r.s.size, v_sl), r.kappa, 1.45)
    sel = r.s < s_last
    assert np.all(prof(r.s[sel]) <= pointwise[sel] + 1e-12)


def test_dynamic_limit_exceeded_hand_case():
    """Lead at 50 m doing 5 m/s, s⁺ = 10 m: the zone behind it starts at 40 m.

    Hand table: (s=30, v=9) outside the zone → False; (s=41, v=5.04) inside but within tol → False;
    (s=41, v=6) → True; (s=40, v=6) on the boundary → True.
    """
    s = np.array([[30.0, 41.0, 41.0, 40.0]])
    v = np.array([[9.0, 5.04, 6.0, 6.0]])
    g = s.shape[1]
    out = dynamic_limit_exceeded(
        s, v, np.full(g, 50.0), np.full(g, 5.0), np.full(g, 10.0), tol=0.05
    )
    assert out.tolist() == [[False, False, True, True]]


# --------------------------------------------------------------------------- emergency brake


@pytest.mark.parametrize(
    ("v0", "a0"),
    [
        (8.0, 1.5),
        (8.0, 0.0),
        (8.0, -2.0),
        (12.0, 2.0),
        (0.3, 1.0),
        (0.0, 1.5),
        (5.0, -6.0),
        (0.05, -4.0),
        (20.0, -4.0),
    ],
)
def test_emergency_brake_profile(v0, a0):
    """a ∈ [a_min, max(a0, 0)] and ≤ 0 once a positive a0 is ramped down; v ≥ 0, non-increasing
    from then on; it stops; s and v agree with trapezoid integration of v and a."""
    a_min, jerk = -4.0, 10.0
    t = time_grid(12.0, 0.001)
    s, v, a, j = emergency_brake(np.array([100.0, v0, a0]), t, a_min, jerk)
    a0_eff = max(a0, a_min)
    assert np.all(a >= a_min - 1e-12) and np.all(a <= max(a0_eff, 0.0) + 1e-12)
    ramp_down = max(a0_eff, 0.0) / jerk
    after = t >= ramp_down - 1e-12
    assert np.all(a[after] <= 1e-12)
    assert np.all(v >= 0.0)
    assert np.all(np.diff(v[after]) <= 1e-12)
    assert v[-1] == 0.0 and np.all(a[v == 0.0] == 0.0)
    # numerical integration of the returned signals
    np.testing.assert_allclose(s, 100.0 + cumtrapz0(v, t), atol=2e-5)
    moving = v > 0.0
    v_int = v0 + cumtrapz0(a, t)
    np.testing.assert_allclose(v[moving], v_int[moving], atol=2e-5)
    # the jerk is the derivative of a, except at the switch instants
    j_num = np.diff(a) / np.diff(t)
    j_mid = j[1:]
    agree = np.abs(j_num - j_mid) < 1e-6
    assert agree.mean() > 0.99


def test_emergency_brake_stop_distance_hand_case():
    """From (0, 10, 0) with a_min = −4, jerk 10: ramp 0.4 s, then constant braking.

    Hand: v(0.4) = 10 − 0.8 = 9.2, s(0.4) = 4 − 10·0.064/6 = 3.8933; then 9.2²/8 = 10.58 more.
    """
    t = time_grid(10.0, 0.1)
    s, v, a, _ = emergency_brake(np.array([0.0, 10.0, 0.0]), t, -4.0, 10.0)
    assert s[-1] == pytest.approx(4.0 - 10.0 * 0.064 / 6.0 + 9.2**2 / 8.0, abs=1e-9)
    assert v[4] == pytest.approx(9.2, abs=1e-12) and a[4] == pytest.approx(-4.0, abs=1e-12)
