"""Lateral NMPC: model, derivatives, solver and fallbacks against independent truths."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cavplan.control import frenet_model as fm
from cavplan.control import nmpc
from cavplan.control.tracking import NmpcTracker
from cavplan.road.junction import load_builtin
from cavplan.road.path import ReferencePath, wrap_angle

P = nmpc.NmpcParams()


@pytest.fixture(scope="module")
def route():
    return load_builtin("occluded_yield_junction").ego_route


@pytest.fixture(scope="module")
def mpc():
    return nmpc.LateralMpc(P)


def _ref(route, s0, v, n=P.steps, a=0.0):
    grid = P.dt * np.arange(n + 1)
    t = np.arange(0.0, 10.01, 0.1)
    return nmpc.reference(route, s0, 0.0, t, s0 + v * t + 0.5 * a * t**2, v + a * t,
                          np.full_like(t, a), grid)  # fmt: skip


def test_rhs_matches_casadi_model_and_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    xs, us = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    args = (0.03, -0.004, 120.0, P.wheelbase, P.v_char)
    f_sym = ca.Function("f", [xs, us], [nmpc.frenet_rhs(xs, us, *args)])
    f, jx, ju = np.empty(6), np.empty((6, 6)), np.empty((6, 2))
    for _ in range(20):
        lo, hi = [100, -0.5, -0.2, 0.5, -2, -0.3], [140, 0.5, 0.2, 12, 2, 0.3]
        x = rng.uniform(lo, hi)
        u = rng.uniform(-0.5, 0.5, 2)
        fm.rhs_jac(x, u, *args, f, jx, ju)
        np.testing.assert_allclose(f, np.asarray(f_sym(x, u)).ravel(), rtol=1e-12, atol=1e-12)
        eps = 1e-6
        for i in range(6):
            dx = np.zeros(6)
            dx[i] = eps
            fp, fmn = np.empty(6), np.empty(6)
            fm.rhs_jac(x + dx, u, *args, fp, np.empty((6, 6)), np.empty((6, 2)))
            fm.rhs_jac(x - dx, u, *args, fmn, np.empty((6, 6)), np.empty((6, 2)))
            np.testing.assert_allclose(jx[:, i], (fp - fmn) / (2 * eps), atol=1e-6)


def test_rk4_sensitivities_equal_casadi_automatic_differentiation():
    xs, us = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    args = (0.05, 0.01, 130.0, P.wheelbase, P.v_char)
    xn = nmpc.rk4_symbolic(xs, us, P.dt, args)
    F = ca.Function("F", [xs, us], [xn, ca.jacobian(xn, xs), ca.jacobian(xn, us)])
    x = np.array([131.0, 0.2, -0.05, 7.0, 0.4, 0.12])
    u = np.array([0.3, -0.8])
    out = [np.asarray(v) for v in F(x, u)]
    x_next, a_mat, b_mat = np.empty(6), np.empty((6, 6)), np.empty((6, 2))
    fm.rk4_sens(x, u, P.dt, *args, x_next, a_mat, b_mat)
    np.testing.assert_allclose(x_next, out[0].ravel(), rtol=1e-12)
    np.testing.assert_allclose(a_mat, out[1], atol=1e-12)
    np.testing.assert_allclose(b_mat, out[2], atol=1e-12)


def test_small_angle_model_matches_the_linear_single_track_model():
    """On a straight path at constant speed, small d, Δψ, δ: the linear model
    ḋ = v Δψ, Δψ̇ = v δ / (l q) with δ = δ0 + u t has the closed form
    d(t) = v Δψ0 t + v² (δ0 t²/2 + u t³/6) / (l q)."""
    v, d0, dpsi0, delta0, u = 6.0, 0.0, 1e-3, 2e-4, 1e-4
    n = 40
    U = np.column_stack([np.full(n, u), np.zeros(n)])
    ref = np.zeros((5, n + 1))
    X = fm.rollout(np.array([0.0, d0, dpsi0, v, 0.0, delta0]), U, P.dt, ref, P.wheelbase,
                   P.v_char)  # fmt: skip
    t = P.dt * np.arange(n + 1)
    lq = P.wheelbase * (1 + (v / P.v_char) ** 2)
    d_lin = d0 + v * dpsi0 * t + v**2 * (delta0 * t**2 / 2 + u * t**3 / 6) / lq
    np.testing.assert_allclose(X[:, 1], d_lin, atol=1e-8)
    np.testing.assert_allclose(X[:, 0], v * t, atol=1e-4)  # cos Δψ ≈ 1 − O(Δψ²)


def test_riccati_step_equals_the_condensed_newton_system():
    rng = np.random.default_rng(3)
    n = 12
    x0 = np.array([120.0, 0.1, 0.02, 7.0, 0.0, 0.05])
    U = rng.normal(0, 0.1, (n, 2))
    ref = np.vstack([np.full(n + 1, 7.0), np.zeros(n + 1), 120 + 7 * P.dt * np.arange(n + 1),
                     np.full(n + 1, 0.04), np.zeros(n + 1)])  # fmt: skip
    X, A, B = fm.rollout_sens(x0, U, P.dt, ref, P.wheelbase, P.v_char)
    Q = np.zeros((n + 1, 6, 6))
    for k in range(1, n + 1):
        m = rng.normal(size=(6, 6))
        Q[k] = m @ m.T
    R = np.stack([np.diag(rng.uniform(0.5, 2, 2)) for _ in range(n)])
    q, r = rng.normal(size=(n + 1, 6)), rng.normal(size=(n, 2))
    du = fm.lqr_step(A, B, Q, R, q, r)
    G = fm.condense(A, B)  # (n, 6, 2n): x_{k+1} sensitivities
    H = np.zeros((2 * n, 2 * n))
    g = r.ravel().copy()
    for k in range(n):
        H += G[k].T @ Q[k + 1] @ G[k]
        g += G[k].T @ q[k + 1]
        H[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] += R[k]
    np.testing.assert_allclose(du.ravel(), -np.linalg.solve(H, g), rtol=1e-8, atol=1e-10)
    # and the condensed sensitivities are the finite-difference derivatives of the rollout
    k, j = 7, 5
    e = np.zeros_like(U)
    e.flat[j] = 1e-6
    Xp = fm.rollout(x0, U + e, P.dt, ref, P.wheelbase, P.v_char)
    Xm = fm.rollout(x0, U - e, P.dt, ref, P.wheelbase, P.v_char)
    np.testing.assert_allclose(G[k - 1][:, j], (Xp[k] - Xm[k]) / 2e-6, atol=1e-6)


@pytest.mark.parametrize("s0,v", [(100.0, 9.0), (110.0, 5.0), (125.0, 4.2), (145.0, 4.2)])
def test_solution_satisfies_the_constraints_and_matches_ipopt(route, s0, v):
    """Cold starts solved to a tight tolerance: feasible, dynamically consistent, and within
    1 % of IPOPT's optimum."""
    mpc = nmpc.LateralMpc(P, tol=1e-9, max_iter=200)
    x0 = nmpc.frenet_state(route, s0, 0.25, float(route.heading_at([s0])[0]) + 0.03, v, 0.0, 0.0)
    ref = _ref(route, s0, v)
    sol = mpc.solve(x0, ref)
    assert sol.ok, sol.status
    a_perp = np.abs(fm.lateral_acceleration(sol.X[1:, 3], sol.X[1:, 5], P.wheelbase, P.v_char))
    assert np.all(a_perp <= nmpc.a_perp_bounds(x0, P, ref) * (1 + P.feas_tol))
    assert np.all(np.abs(sol.X[:, 5]) <= P.delta_max + 1e-6)
    assert np.all(np.abs(sol.U[:, 0]) <= P.delta_rate_max * (1 + P.feas_tol))
    # the dynamics hold exactly (single shooting)
    X = fm.rollout(x0, np.ascontiguousarray(sol.U), P.dt, ref.rows(), P.wheelbase, P.v_char)
    np.testing.assert_allclose(X, sol.X, atol=1e-9)
    ref_sol = nmpc.LateralMpc(P, solver="ipopt", tol=1e-9, max_iter=500).solve(x0, ref)
    assert ref_sol.ok
    assert sol.cost <= ref_sol.cost * 1.01 + 1e-4


def test_binding_lateral_acceleration_is_held_as_a_constraint(route, mpc):
    """In the curve at a speed above √(a⊥,max/κ), the plan at that speed (within eq. 2): the
    tracking cost alone would exceed a⊥,max; the solution keeps it at the bound (and slows
    down or widens the path instead)."""
    s0 = 123.0
    v_max = np.sqrt(P.a_perp_max / abs(float(route.kappa_at([s0])[0])))
    v = 1.15 * v_max
    delta = np.arctan(P.wheelbase * (1 + (v / P.v_char) ** 2) * float(route.kappa_at([s0])[0]))
    x0 = nmpc.frenet_state(route, s0, 0.0, float(route.heading_at([s0])[0]), v, 0.0, delta)
    ref = _ref(route, s0, v_max)
    unconstrained = nmpc.LateralMpc(P.model_copy(update={"a_perp_max": 100.0}))
    free = unconstrained.solve(x0, ref)
    assert free.max_a_perp > 1.1 * P.a_perp_max  # the bound would be violated without it
    sol = mpc.solve(x0, ref)
    bound = nmpc.a_perp_bounds(x0, P, ref)
    a_perp = np.abs(fm.lateral_acceleration(sol.X[1:, 3], sol.X[1:, 5], P.wheelbase, P.v_char))
    assert np.all(a_perp <= bound * (1 + P.feas_tol))
    assert np.max(a_perp[20:]) <= P.a_perp_max * (1 + P.feas_tol)


def test_a_plan_faster_than_eq2_gets_the_bound_its_speed_needs_on_the_path(route, mpc):
    """A plan at 1.5 × √(a⊥,max/κ) on the built-in right turn (radius 12.5 m, κ = −0.08 1/m),
    as the planner makes one while it sheds an initial excess over v_max, from a start with the
    wheels straight: the bound at every node is (v∥ − v_tol)² · 0.08 + a⊥,max (by hand); a plan
    within v_max + v_tol keeps a⊥,max. The path is then held (|d| < 0.35 m) where a⊥,max alone
    widens it by over a metre."""
    s0, kappa = 133.0, 1.0 / 12.5
    v_max = np.sqrt(P.a_perp_max / kappa)
    v = 1.5 * v_max
    x0 = nmpc.frenet_state(route, s0, 0.0, float(route.heading_at([s0])[0]), v, 0.0, 0.0)
    ref = _ref(route, s0, v)
    assert ref.s_bar[-1] < 157.0  # the horizon stays on the arc
    expected = (v - P.v_tolerance) ** 2 * kappa + P.a_perp_max
    np.testing.assert_allclose(nmpc.a_perp_bounds(x0, P, ref), expected, rtol=1e-9)
    within = _ref(route, s0, v_max + 0.5 * P.v_tolerance)
    np.testing.assert_array_equal(nmpc.a_perp_bounds(x0, P, within), P.a_perp_max)
    sol = mpc.solve(x0, ref)
    comfort_only = nmpc.LateralMpc(P.model_copy(update={"v_tolerance": 1e3})).solve(x0, ref)
    assert sol.ok and comfort_only.ok
    assert np.max(np.abs(sol.X[:, 1])) < 0.35
    assert np.max(np.abs(comfort_only.X[:, 1])) > 1.0
    assert sol.max_a_perp <= expected * (1 + P.feas_tol)


@pytest.mark.parametrize("d0,dpsi0", [(0.3, 0.0873), (-0.3, -0.0873), (0.3, -0.0873)])
def test_converges_from_offset_starts(route, mpc, d0, dpsi0):
    s0 = 80.0
    x0 = nmpc.frenet_state(route, s0, d0, float(route.heading_at([s0])[0]) + dpsi0, 8.0, 0, 0)
    sol = mpc.solve(x0, _ref(route, s0, 8.0))
    assert sol.ok, sol.status
    assert abs(sol.X[-1, 1]) < 0.05 and abs(sol.X[-1, 2]) < 0.02  # back on the path in 3 s
    assert np.max(np.abs(sol.X[:, 1])) < abs(d0) + 0.4


def test_solver_failure_falls_back_to_shifted_then_fail_safe(route, monkeypatch):
    tracker = NmpcTracker(route, P, rate=20.0)
    t_plan = np.arange(0.0, 10.01, 0.1)
    plan = (t_plan, 90 + 8 * t_plan, np.full_like(t_plan, 8.0), np.zeros_like(t_plan))
    xy = route.point_at([90.0])[0]
    x = np.array([xy[0], xy[1], float(route.heading_at([90.0])[0]), 8.0, 0.0, 0.0])
    tracker.command(0.0, x, 90.0, 0.0, 0.0, *plan, 0.0)
    assert tracker.solution.source == "solver"

    def boom(*a, **k):
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(tracker.mpc, "_solve_al", boom)
    sources = []
    for k in range(1, 60):
        t = 0.05 * k
        delta, a = tracker.command(t, x, 90.0 + 8 * t, 0.0, 0.0, *plan, 0.0)
        assert np.isfinite(delta) and np.isfinite(a)
        sources.append(tracker.solution.source)
    assert sources[0] == "shifted" and sources[-1] == "fail_safe"
    # shifted while the old solution still covers the fallback horizon (3 s − 1 s = 2 s)
    assert sources.count("shifted") == round(2.0 / 0.05)
    fs = tracker.solution
    assert fs.X[-1, 3] == 0.0 and np.all(np.diff(fs.X[:, 3]) <= 1e-12)  # brakes to a stop
    assert tracker.log[-1].status.startswith("error")


def test_non_finite_state_is_reported_not_raised(route, mpc):
    x0 = np.array([100.0, np.nan, 0.0, 8.0, 0.0, 0.0])
    sol = mpc.solve(x0, _ref(route, 100.0, 8.0))
    assert not sol.ok and sol.status == "non-finite state"


def test_to_world_inverts_the_frenet_state(route):
    s0 = 135.0
    yaw = float(route.heading_at([s0])[0]) + 0.04
    x0 = nmpc.frenet_state(route, s0, 0.2, yaw, 5.0, 0.1, 0.05)
    sol = nmpc.MpcSolution(1.5, np.zeros(1), x0[None, :], np.zeros((0, 2)), "solver", "", True,
                           0, 0.0, 0.0, 0.0)  # fmt: skip
    traj = nmpc.to_world(route, sol)
    s, d = route.to_frenet(traj[:, 1:3])
    assert traj[0, 0] == 1.5 and abs(s[0] - s0) < 1e-6 and abs(d[0] - 0.2) < 1e-6
    assert abs(traj[0, 3] - yaw) < 1e-9


def test_straight_reference_path_has_no_curvature_terms():
    path = ReferencePath.from_polyline(np.array([[0.0, 0.0], [200.0, 0.0]]))
    grid = P.dt * np.arange(P.steps + 1)
    t2, s2, v2 = np.array([0.0, 10.0]), np.array([0.0, 50.0]), np.array([5.0, 5.0])
    ref = nmpc.reference(path, 10.0, 0.0, t2, s2, v2, np.zeros(2), grid)
    assert np.all(ref.kappa == 0.0) and np.all(ref.dkappa == 0.0)
    np.testing.assert_allclose(ref.s_bar, 10.0 + 5.0 * P.dt * np.arange(P.steps + 1))


def test_a_braking_plan_is_executed_through_the_actuator_lag(route):
    """A fixed stop plan on the straight minor road, run in closed loop with the lagging
    vehicle model (τ_a = 0.25 s; no re-planning): from 4 m/s the plan ramps to −2.5 m/s² at
    −4 m/s³ and holds it to standstill. By hand: the ramp ends at 0.625 s and 3.21875 m/s after
    2.3372 m; the stop at t = 0.625 + 3.21875/2.5 = 1.9125 s after 2.3372 + 2.0721 = 4.4093 m.
    The executed speed stays within 0.1 m/s of the plan's up to 0.5 s before the planned stop
    (then the NMPC rounds off the plan's step to a = 0 at the stop), and the
    vehicle stops less than 0.2 m past the planned point. (With the former read-ahead
    a*(t + τ_a) and w_j = 0.5 it lagged by up to 0.5 m/s² and 0.35 m/s and overshot by
    0.55 m.)"""
    from cavplan.vehicle.model import VehicleModel, param_vector, step_fast

    j, a_hold, v0, s0 = 4.0, -2.5, 4.0, 40.0
    t_r = -a_hold / j
    v_r = v0 - 0.5 * j * t_r**2
    t_stop = t_r + v_r / -a_hold
    d_stop = v0 * t_r - j * t_r**3 / 6 + v_r**2 / (2 * -a_hold)
    assert t_stop == pytest.approx(1.9125, abs=1e-4) and d_stop == pytest.approx(4.4093, abs=1e-4)
    tp = np.arange(0.0, 10.0 + 1e-9, 0.01)
    ramp = tp < t_r
    a_p = np.where(ramp, -j * tp, np.where(tp < t_stop, a_hold, 0.0))
    v_p = np.where(ramp, v0 - 0.5 * j * tp**2, np.maximum(v_r + a_hold * (tp - t_r), 0.0))
    s_p = s0 + np.where(
        ramp, v0 * tp - j * tp**3 / 6,
        v0 * t_r - j * t_r**3 / 6 + v_r * np.minimum(tp - t_r, t_stop - t_r)
        + 0.5 * a_hold * np.minimum(tp - t_r, t_stop - t_r) ** 2,
    )  # fmt: skip
    assert s_p[-1] - s0 == pytest.approx(d_stop, abs=1e-9)
    model = VehicleModel()
    params = param_vector(model)
    tracker = NmpcTracker(route, P, rate=20.0)
    xy = route.point_at([s0])[0]
    x = np.array([xy[0], xy[1], float(route.heading_at([s0])[0]), v0, 0.0, 0.0])
    s = s0
    err = []
    for k in range(400):
        t = 0.01 * k
        s, d = route.to_frenet_near(x[:2], s)
        dpsi = float(wrap_angle(x[2] - np.interp(s, route.s, route.heading)))
        delta, a_cmd = tracker.command(t, x, s, d, dpsi, tp, s_p, v_p, a_p, 0.0)
        if t <= t_stop - 0.5:
            err.append(x[3] - np.interp(t, tp, v_p))
        x = step_fast(x, np.array([delta, a_cmd]), 0.01, params)
    s_end, _ = route.to_frenet_near(x[:2], s)
    assert x[3] <= 0.01  # (nearly) at rest
    assert np.max(np.abs(err)) <= 0.1, np.max(np.abs(err))
    assert s_end - s_p[-1] <= 0.2, s_end - s_p[-1]
