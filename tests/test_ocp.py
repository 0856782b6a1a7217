"""Tests of the analytic time-weighted-jerk OCP solution (``cavplan.longitudinal.ocp``).

Problem: minimise J = ∫₀ᵀ w(t) u(t)² dt, w(t) = (w_t + t)/(2 + 2t), for s' = v, v' = a, a' = u with
x(0) = x0 and x(T) = xf fixed. The module returns costate constants c with optimal jerk
u(t) = (c0 + c1 t + c2 t²)(1 + t)/(t + w_t).

Every test checks the module against an independent truth: numerical ODE integration, a directly
discretised QP, numerical quadrature, a hand-built quintic, first/second-order optimality of
admissible perturbations, or element-wise (looped) evaluation. The module's own internal formulas
(closed-form response matrix, log basis, power integrals) are never reused as the reference.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from cavplan.longitudinal.ocp import segment_cost, segment_state, solve_segments

W_TS = [0.2, 1.0, 5.0, 20.0]
TS = [1.0, 4.0, 10.0]
RTOL_ODE = 1e-11


# --------------------------------------------------------------------------- independent helpers


def weight(t, w_t):
    """w(t) = (w_t + t)/(2 + 2t), straight from the problem statement."""
    return (w_t + t) / (2.0 + 2.0 * t)


def jerk(c, t, w_t):
    """u(t) = q(t)(1 + t)/(t + w_t), q = c0 + c1 t + c2 t², evaluated directly from c."""
    c = np.asarray(c, dtype=float)
    q = c[0] + c[1] * t + c[2] * t * t
    return q * (1.0 + t) / (t + w_t)


def integrate(x0, u_fun, T, t_eval=None):
    """Integrate s' = v, v' = a, a' = u(t) from x0 on [0, T]; returns the OdeResult."""

    def rhs(t, y):
        return [y[1], y[2], u_fun(t)]

    return solve_ivp(
        rhs,
        (0.0, T),
        np.asarray(x0, dtype=float),
        method="DOP853",
        rtol=RTOL_ODE,
        atol=RTOL_ODE,
        t_eval=t_eval,
    )


def state_scale(x0, xf):
    return max(1.0, float(np.max(np.abs(x0))), float(np.max(np.abs(xf))))


def cases(T):
    """Start/end states scaled to the horizon T: slow-down, stop, and pull-away from rest."""
    return [
        (np.array([0.0, 10.0, 0.5]), np.array([10.0 * T, 8.0, 0.0])),
        (np.array([0.0, 6.0, -0.5]), np.array([3.0 * T, 0.0, 0.0])),
        (np.array([5.0, 0.0, 0.0]), np.array([5.0 + 2.0 * T * T, 4.0 * T, 0.3])),
    ]


def quad_cost(u_fun, T, w_t):
    """∫₀ᵀ w(t) u(t)² dt by adaptive quadrature."""
    val, _ = quad(
        lambda t: weight(t, w_t) * u_fun(t) ** 2, 0.0, T, epsabs=0.0, epsrel=1e-13, limit=200
    )
    return val


grid = pytest.mark.parametrize(
    ("w_t", "T"), [(w, t) for w in W_TS for t in TS], ids=lambda v: f"{v:g}"
)


# --------------------------------------------------------------------------- 1. ODE integration


@grid
def test_end_state_and_trajectory_match_ode_integration(w_t, T):
    """Truth: scipy solve_ivp (DOP853, rtol=atol=1e-11) of the triple integrator driven by
    u(t) = q(t)(1+t)/(t+w_t) built from c. The integrated end state must equal xf (1e-6 relative)
    and the trajectory must equal segment_state at 20 interior times (with and without T given)."""
    t_int = np.linspace(0.0, T, 22)[1:-1]
    for x0, xf in cases(T):
        c = solve_segments(x0, xf, T, w_t)
        sol = integrate(x0, lambda t, c=c: jerk(c, t, w_t), T, t_eval=np.r_[t_int, T])
        assert sol.success
        scale = state_scale(x0, xf)
        np.testing.assert_allclose(sol.y[:, -1], xf, rtol=0, atol=1e-6 * scale)

        for T_arg in (T, None):
            s, v, a, u = segment_state(x0, c, t_int, w_t, T=T_arg)
            got = np.stack([s, v, a])
            np.testing.assert_allclose(got, sol.y[:, :-1], rtol=0, atol=1e-6 * scale)
            u_ref = jerk(c, t_int, w_t)
            np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(u_ref)))


# --------------------------------------------------------------------------- 2. discretised QP


def discrete_qp(x0, xf, T, w_t, n):
    """Minimise Σ w(t_mid) u_k² Δt over piecewise-constant jerk u_k subject to x(T) = xf.

    Exact discretisation: jerk u_k on [t_k, t_k+1] adds u_k Δt to a(T),
    u_k ((T−t_k)² − (T−t_k+1)²)/2 to v(T) and u_k ((T−t_k)³ − (T−t_k+1)³)/6 to s(T).
    Solved via the KKT system [[2 diag(wΔt), Gᵀ], [G, 0]] [u; λ] = [0; d].
    """
    s0, v0, a0 = x0
    edges = np.linspace(0.0, T, n + 1)
    dt = T / n
    mid = 0.5 * (edges[:-1] + edges[1:])
    ra, rb = T - edges[:-1], T - edges[1:]
    g = np.vstack([np.full(n, dt), (ra**2 - rb**2) / 2.0, (ra**3 - rb**3) / 6.0])
    free = np.array([a0, v0 + a0 * T, s0 + v0 * T + a0 * T * T / 2.0])
    d = np.array([xf[2], xf[1], xf[0]]) - free
    wk = weight(mid, w_t) * dt
    kkt = np.zeros((n + 3, n + 3))
    kkt[np.arange(n), np.arange(n)] = 2.0 * wk
    kkt[:n, n:] = g.T
    kkt[n:, :n] = g
    rhs = np.concatenate([np.zeros(n), d])
    u = np.linalg.solve(kkt, rhs)[:n]
    np.testing.assert_allclose(g @ u, d, rtol=1e-9, atol=1e-9 * max(1.0, np.max(np.abs(d))))
    return mid, u, float(np.sum(wk * u * u))


@grid
def test_matches_direct_discretised_qp(w_t, T):
    """Truth: a direct QP over N=400 piecewise-constant jerk values with the exact terminal map,
    solved by its KKT system. The QP jerk must approximate the analytic u at the interval
    midpoints (max error < 2e-3·max|u|; observed ≤ 2.4e-4) and its cost must approach
    segment_cost (1e-3 relative; observed ≤ 6e-5)."""
    for x0, xf in cases(T):
        mid, u_qp, j_qp = discrete_qp(x0, xf, T, w_t, 400)
        c = solve_segments(x0, xf, T, w_t)
        u_an = jerk(c, mid, w_t)
        assert np.max(np.abs(u_qp - u_an)) < 2e-3 * np.max(np.abs(u_an))
        j_an = float(segment_cost(c, T, w_t))
        assert j_qp == pytest.approx(j_an, rel=1e-3)


# --------------------------------------------------------------------------- 3. quintic


def test_unit_weight_is_minimum_jerk_quintic():
    """Truth: for w_t = 1 the weight is 1/2 and the jerk is q(t) itself, so the optimum is the
    minimum-jerk quintic. Hand-computed values for x0=(0,10,0.5), xf=(40,8,0), T=4:
    c = [1.875, -4.125, 1.171875], J* = ½∫q² = 4.78125. Independently, the quintic s(t) fitted to
    the six boundary conditions gives c = [6p3, 24p4, 60p5], and np.polyfit of degree 5 on
    samples of segment_state's s(t) reproduces s to 1e-9."""
    x0 = np.array([0.0, 10.0, 0.5])
    xf = np.array([40.0, 8.0, 0.0])
    T = 4.0
    c = solve_segments(x0, xf, T, 1.0)
    np.testing.assert_allclose(c, [1.875, -4.125, 1.171875], rtol=0, atol=1e-12)
    assert float(segment_cost(c, T, 1.0)) == pytest.approx(4.78125, rel=0, abs=1e-12)

    # quintic from its six boundary conditions (independent linear solve)
    rows = []
    for t in (0.0, T):
        rows.append([t**k for k in range(6)])
        rows.append([k * t ** (k - 1) if k >= 1 else 0.0 for k in range(6)])
        rows.append([k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(6)])
    p = np.linalg.solve(np.array(rows), [x0[0], x0[1], x0[2], xf[0], xf[1], xf[2]])
    np.testing.assert_allclose(c, [6 * p[3], 24 * p[4], 60 * p[5]], rtol=0, atol=1e-11)
    q = np.polynomial.Polynomial(c)
    j_exact = 0.5 * (q * q).integ()(T)
    assert j_exact == pytest.approx(4.78125, rel=0, abs=1e-12)

    t = np.linspace(0.0, T, 41)
    s, v, a, u = segment_state(x0, c, t, 1.0)
    fit = np.polyfit(t, s, 5)
    assert np.max(np.abs(np.polyval(fit, t) - s)) < 1e-9
    np.testing.assert_allclose(fit[::-1], p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u, q(t), rtol=0, atol=1e-12)


@pytest.mark.parametrize("T", TS)
def test_continuity_in_w_t_around_one(T):
    """Truth: the optimum depends continuously on w_t, so w_t = 1 ± 1e-7 (general branch) must
    agree with the dedicated quintic branch at w_t = 1 (c, cost and state)."""
    x0, xf = cases(T)[0]
    c1 = solve_segments(x0, xf, T, 1.0)
    j1 = float(segment_cost(c1, T, 1.0))
    t = np.linspace(0.0, T, 7)
    st1 = np.stack(segment_state(x0, c1, t, 1.0, T=T))
    for w_t in (1.0 - 1e-7, 1.0 + 1e-7):
        c = solve_segments(x0, xf, T, w_t)
        np.testing.assert_allclose(c, c1, rtol=0, atol=1e-5 * np.max(np.abs(c1)))
        assert float(segment_cost(c, T, w_t)) == pytest.approx(j1, rel=1e-5)
        st = np.stack(segment_state(x0, c, t, w_t, T=T))
        np.testing.assert_allclose(st, st1, rtol=0, atol=1e-5 * np.max(np.abs(st1)))


# --------------------------------------------------------------------------- 4. cost quadrature


@grid
def test_cost_matches_quadrature(w_t, T):
    """Truth: scipy.integrate.quad of w(t)·u(t)² with u built directly from c (1e-9 relative)."""
    for x0, xf in cases(T):
        c = solve_segments(x0, xf, T, w_t)
        ref = quad_cost(lambda t, c=c: jerk(c, t, w_t), T, w_t)
        assert float(segment_cost(c, T, w_t)) == pytest.approx(ref, rel=1e-9)


# --------------------------------------------------------------------------- 5. optimality


def _terminal_map(h, T):
    """L(h) = (∫h, ∫(T−τ)h, ∫(T−τ)²/2 h): effect of a jerk change h on (a, v, s)(T)."""
    kernels = (lambda t: 1.0, lambda t: T - t, lambda t: 0.5 * (T - t) ** 2)
    return np.array(
        [
            quad(lambda t, k=k: k(t) * h(t), 0.0, T, epsabs=1e-11 * max(1.0, T**3), epsrel=0.0)[0]
            for k in kernels
        ]
    )


def _admissible_direction(rng, T):
    """Random smooth f (few Fourier modes) minus its projection on span{1, T−τ, (T−τ)²/2}, which
    is the orthogonal complement of the null space of the terminal map L."""
    k = np.arange(1, 5)
    amp_s, amp_c = rng.normal(size=4), rng.normal(size=4)

    def f(t):
        arg = np.pi * k * t / T
        return float(amp_s @ np.sin(arg) + amp_c @ np.cos(arg))

    # Gram matrix of the basis g = (1, T−τ, (T−τ)²/2), exact
    gram = np.array(
        [[T, T**2 / 2, T**3 / 6], [T**2 / 2, T**3 / 3, T**4 / 8], [T**3 / 6, T**4 / 8, T**5 / 20]]
    )
    alpha = np.linalg.solve(gram, _terminal_map(f, T))

    def delta(t):
        return f(t) - (alpha[0] + alpha[1] * (T - t) + alpha[2] * 0.5 * (T - t) ** 2)

    return delta


@pytest.mark.parametrize(("w_t", "T"), [(0.2, 4.0), (1.0, 1.0), (5.0, 10.0), (20.0, 1.0)])
def test_admissible_perturbations_increase_cost(w_t, T):
    """Truth: optimality. For random smooth jerk perturbations δ projected onto the null space of
    the terminal map (checked by ODE integration that u + εδ still reaches xf), the first variation
    ∫w·u·δ vanishes and J(u + εδ) > J(u) for ε of either sign and several magnitudes."""
    rng = np.random.default_rng(12345)
    x0, xf = cases(T)[0]
    c = solve_segments(x0, xf, T, w_t)

    def u(t):
        return jerk(c, t, w_t)

    j0 = quad_cost(u, T, w_t)
    u_norm = np.sqrt(j0)
    for _ in range(4):
        delta = _admissible_direction(rng, T)
        assert np.max(np.abs(_terminal_map(delta, T))) < 1e-8 * max(1.0, T**3)
        d_norm = np.sqrt(quad_cost(delta, T, w_t))
        first = quad(
            lambda t, d=delta: weight(t, w_t) * u(t) * d(t),
            0.0,
            T,
            epsabs=1e-10 * u_norm * d_norm,
            epsrel=0.0,
            limit=200,
        )[0]
        assert abs(first) < 1e-7 * u_norm * d_norm
        base = u_norm / d_norm
        for eps in (0.3 * base, -0.3 * base, 0.01 * base, -0.01 * base):

            def pert(t, d=delta, e=eps):
                return u(t) + e * d(t)

            sol = integrate(x0, pert, T)
            np.testing.assert_allclose(sol.y[:, -1], xf, rtol=0, atol=1e-6 * state_scale(x0, xf))
            j = quad_cost(pert, T, w_t)
            # exact increase is ε²·∫wδ² (first variation is zero)
            assert j > j0
            assert j - j0 == pytest.approx(eps**2 * d_norm**2, rel=1e-4)


# --------------------------------------------------------------------------- 6. large w_t / T


@pytest.mark.parametrize(("w_t", "T"), [(300.0, 1.0), (250.0, 1.0), (50.0, 2.0)])
def test_large_weight_ratio_quadrature_branch(w_t, T):
    """Truth: ODE integration again, in the regime w_t/T > 10 where the module switches to
    quadrature. segment_state at T must meet xf to 1e-8 (relative), the solve_ivp trajectory must
    match segment_state, and the cost must match scipy quad."""
    t_int = np.linspace(0.0, T, 22)[1:-1]
    for x0, xf in cases(T):
        c = solve_segments(x0, xf, T, w_t)
        scale = state_scale(x0, xf)
        s, v, a, _ = segment_state(x0, c, T, w_t, T=T)
        np.testing.assert_allclose([s, v, a], xf, rtol=0, atol=1e-8 * scale)

        sol = integrate(x0, lambda t, c=c: jerk(c, t, w_t), T, t_eval=np.r_[t_int, T])
        np.testing.assert_allclose(sol.y[:, -1], xf, rtol=0, atol=1e-8 * scale)
        for T_arg in (T, None):
            got = np.stack(segment_state(x0, c, t_int, w_t, T=T_arg)[:3])
            np.testing.assert_allclose(got, sol.y[:, :-1], rtol=0, atol=1e-8 * scale)

        ref = quad_cost(lambda t, c=c: jerk(c, t, w_t), T, w_t)
        assert float(segment_cost(c, T, w_t)) == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize("w_t", [0.2, 5.0, 20.0, 100.0])
@pytest.mark.parametrize("ratio", [9.999, 10.0, 10.001])
def test_branch_switch_threshold(w_t, ratio):
    """Truth: ODE integration and scipy quad at T = w_t/ratio, right at the switch between the
    closed form (w_t/T ≤ 10, where its log terms cancel most) and quadrature. End state and cost
    must stay accurate on both sides (state 1e-7 relative, cost 1e-7 relative; observed errors
    are ~1e-9 on the closed-form side and ~1e-14 on the quadrature side)."""
    T = w_t / ratio
    for x0, xf in cases(T):
        c = solve_segments(x0, xf, T, w_t)
        scale = state_scale(x0, xf)
        sol = integrate(x0, lambda t, c=c: jerk(c, t, w_t), T)
        np.testing.assert_allclose(sol.y[:, -1], xf, rtol=0, atol=1e-7 * scale)
        s, v, a, _ = segment_state(x0, c, T, w_t, T=T)
        np.testing.assert_allclose([s, v, a], sol.y[:, -1], rtol=0, atol=1e-7 * scale)
        ref = quad_cost(lambda t, c=c: jerk(c, t, w_t), T, w_t)
        assert float(segment_cost(c, T, w_t)) == pytest.approx(ref, rel=1e-7)


# --------------------------------------------------------------------------- 7. vectorisation


def _random_batch(rng, k):
    x0 = np.column_stack([rng.uniform(-5, 5, k), rng.uniform(0, 20, k), rng.uniform(-2, 2, k)])
    T = rng.uniform(0.2, 10.0, k)
    xf = np.column_stack(
        [
            x0[:, 0] + x0[:, 1] * T + rng.uniform(-1, 1, k) * T,
            rng.uniform(0, 20, k),
            rng.uniform(-2, 2, k),
        ]
    )
    return x0, xf, T


@pytest.mark.parametrize("w_t", W_TS)
def test_batch_equals_one_by_one(w_t):
    """Truth: looping over candidates one at a time. A batch of 200 random (x0, xf, T) —
    T ∈ [0.2, 10], so for w_t = 5, 20 both the closed-form and the quadrature branches occur in
    the same batch — must give the same c, cost and states as solving each element alone."""
    rng = np.random.default_rng(7)
    k = 200
    x0, xf, T = _random_batch(rng, k)
    frac = rng.uniform(0, 1, k)
    c = solve_segments(x0, xf, T, w_t)
    assert c.shape == (k, 3)
    cost = segment_cost(c, T, w_t)
    assert cost.shape == (k,)
    st = np.stack(segment_state(x0, c, frac * T, w_t, T=T))
    st_end = np.stack(segment_state(x0, c, T, w_t, T=T))
    assert st.shape == (4, k)
    for i in range(k):
        ci = solve_segments(x0[i], xf[i], T[i], w_t)
        assert ci.shape == (3,)
        np.testing.assert_allclose(c[i], ci, rtol=1e-9, atol=1e-9 * np.max(np.abs(ci)))
        assert float(cost[i]) == pytest.approx(float(segment_cost(ci, T[i], w_t)), rel=1e-9)
        sti = np.array(segment_state(x0[i], ci, frac[i] * T[i], w_t, T=T[i]))
        np.testing.assert_allclose(st[:, i], sti, rtol=1e-9, atol=1e-8)
        np.testing.assert_allclose(st_end[:3, i], xf[i], rtol=0, atol=1e-6 * 20 * max(1, T[i]))


@pytest.mark.parametrize("w_t", [0.2, 1.0, 20.0])
def test_broadcasting_shapes(w_t):
    """Truth: explicit tiling. (K,3) states with (K,) T give (K,3) c; a single (3,) x0 or a
    scalar T broadcast against a batch equal the tiled inputs; a (2,K/2,3) batch equals the flat
    one; segment_cost of (K,3) c with (K,) T gives (K,)."""
    rng = np.random.default_rng(3)
    k = 12
    x0, xf, T = _random_batch(rng, k)
    T = T / 5.0  # mix of branches for w_t = 20
    c = solve_segments(x0, xf, T, w_t)
    assert c.shape == (k, 3)

    c_single_x0 = solve_segments(x0[0], xf, T, w_t)
    c_tiled_x0 = solve_segments(np.tile(x0[0], (k, 1)), xf, T, w_t)
    assert c_single_x0.shape == (k, 3)
    np.testing.assert_allclose(c_single_x0, c_tiled_x0, rtol=1e-12, atol=0)

    c_scalar_T = solve_segments(x0, xf, 1.5, w_t)
    c_tiled_T = solve_segments(x0, xf, np.full(k, 1.5), w_t)
    assert c_scalar_T.shape == (k, 3)
    np.testing.assert_allclose(c_scalar_T, c_tiled_T, rtol=1e-12, atol=1e-12)

    c_nd = solve_segments(
        x0.reshape(2, k // 2, 3), xf.reshape(2, k // 2, 3), T.reshape(2, k // 2), w_t
    )
    np.testing.assert_allclose(c_nd.reshape(k, 3), c, rtol=1e-12, atol=1e-12)

    cost = segment_cost(c, T, w_t)
    assert cost.shape == (k,)
    cost_nd = segment_cost(c_nd, T.reshape(2, k // 2), w_t)
    assert cost_nd.shape == (2, k // 2)
    np.testing.assert_allclose(cost_nd.reshape(k), cost, rtol=1e-12)


def test_segment_cost_batch_c_with_scalar_T_quadrature_branch():
    """Truth: explicit tiling. segment_cost with a (K,3) batch of c and a scalar T must equal the
    call with T tiled to (K,); this works in the closed-form branch and must also work when
    w_t/T > 10 selects the quadrature branch."""
    rng = np.random.default_rng(5)
    k = 6
    x0, xf, _ = _random_batch(rng, k)
    w_t, T = 20.0, 1.0
    c = solve_segments(x0, xf, T, w_t)
    np.testing.assert_allclose(
        segment_cost(c, T, w_t), segment_cost(c, np.full(k, T), w_t), rtol=1e-12
    )


def test_segment_cost_batch_c_with_scalar_T_closed_form_branch():
    """Truth: explicit tiling (closed-form branch, w_t/T ≤ 10): scalar T equals T tiled to (K,)."""
    rng = np.random.default_rng(5)
    k = 6
    x0, xf, _ = _random_batch(rng, k)
    for w_t in (1.0, 5.0):
        c = solve_segments(x0, xf, 1.0, w_t)
        np.testing.assert_allclose(
            segment_cost(c, 1.0, w_t), segment_cost(c, np.full(k, 1.0), w_t), rtol=1e-12
        )


@pytest.mark.parametrize("w_t", W_TS)
def test_segment_state_on_time_grid(w_t):
    """Truth: per-row evaluation. With x0 and c given as (K,1,3), T as (K,1) and a (K,G) grid of
    times t = T·linspace(0,1,G), segment_state returns (K,G) arrays equal to calling it row by row;
    the last column equals xf. K rows mix the closed-form and quadrature branches for w_t ≥ 5."""
    rng = np.random.default_rng(11)
    k, g = 30, 17
    x0, xf, T = _random_batch(rng, k)
    T = np.where(np.arange(k) % 3 == 0, T / 20.0, T)
    c = solve_segments(x0, xf, T, w_t)
    t = T[:, None] * np.linspace(0.0, 1.0, g)[None, :]
    for T_arg in (T[:, None], None):
        out = segment_state(x0[:, None, :], c[:, None, :], t, w_t, T=T_arg)
        assert len(out) == 4
        for o in out:
            assert o.shape == (k, g)
        out = np.stack(out)
        for i in range(k):
            row = np.stack(segment_state(x0[i], c[i], t[i], w_t, T=None if T_arg is None else T[i]))
            np.testing.assert_allclose(out[:, i, :], row, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out[:3, :, -1].T, xf, rtol=0, atol=1e-6 * 200)
        np.testing.assert_allclose(out[:3, :, 0].T, x0, rtol=0, atol=1e-9)
