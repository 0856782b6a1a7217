"""The ``al-gn`` solver of the lateral NMPC (:mod:`cavplan.control.nmpc`) as compiled kernels.

Augmented Lagrangian around Gauss–Newton steps in single-shooting form: each step rolls the
Frenet model out (:func:`cavplan.control.frenet_model.rollout_sens`, exact RK4-map
derivatives), builds the quadratic model of the augmented Lagrangian in (δx, δu), solves it by
the Riccati recursion (:func:`cavplan.control.frenet_model.lqr_step`) and backtracks (Armijo) on
the augmented Lagrangian; when the merit stops falling (or after ``INNER_MAX`` steps)
the multipliers are updated, and ρ is raised ×4 (up to ``RHO_MAX``) if the largest violation did
not shrink to a quarter.

Constraints, scaled, c ≤ 0, laid out kind-major (index kind·N + k), k = 0 … N−1 for node k+1:

    0: (a⊥ − b_k)/a⊥,max   1: (−a⊥ − b_k)/a⊥,max   2: (δ − δ_max)/δ_max   3: (−δ − δ_max)/δ_max
    4: a − a_max           5: a_min − a            6: −v
    7: (u_δ − δ̇_max)/δ̇_max  8: (−u_δ − δ̇_max)/δ̇_max   (on the input u_k)

Cost: J = j_0 + Σ_k wx_k · e_k² + Σ_k wu_k · u_k², e_k = (v − v∥, a − a∥, d, Δψ) at node k+1
(:func:`cavplan.control.nmpc._weights`); j_0 is the fixed first node's term.
Everything is pure: inputs in, (X, U, status, iterations, multipliers) out.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from cavplan.control.frenet_model import NU, NX, lqr_step, propagate, rollout, rollout_sens

# Gauss–Newton steps between two multiplier updates: the inner problem is solved (merit change
# below tol) before λ moves; with 3, cold starts far from feasible pushed ρ to its limit and
# stopped 3–9 % above the optimum (measured on the cold starts of tests/test_nmpc.py)
INNER_MAX = 20
RHO_MAX = 1e5
N_KINDS = 9
CONVERGED, MAX_ITER, SINGULAR = 0, 1, 2
STATUS = ("converged", "max_iter", "singular")


@nb.njit(cache=True)
def merit(X, U, ref, wx, wu, j0, lim, a_bound, lam, rho, c):
    """Augmented Lagrangian value at (X, U); writes the constraints into c (9N,).

    ``lim`` = (wheelbase l, v_char, a⊥,max, δ_max, a_min, a_max, δ̇_max); ``ref`` (5, N+1) rows
    v∥, a∥, s̄, κ̄, κ̄'."""
    n = U.shape[0]
    l, vc, amax_p, dmax, a_min, a_max, rate = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5], lim[6]
    cost = j0
    pen = 0.0
    for k in range(n):
        x = X[k + 1]
        ev = x[3] - ref[0, k + 1]
        ea = x[4] - ref[1, k + 1]
        cost += wx[k, 0] * ev * ev + wx[k, 1] * ea * ea + wx[k, 2] * x[1] * x[1]
        cost += wx[k, 3] * x[2] * x[2] + wu[k, 0] * U[k, 0] ** 2 + wu[k, 1] * U[k, 1] ** 2
        v, dl = x[3], x[5]
        ap = dl * v * v / (l * (1.0 + (v / vc) ** 2))
        c[k] = (ap - a_bound[k]) / amax_p
        c[n + k] = (-ap - a_bound[k]) / amax_p
        c[2 * n + k] = (dl - dmax) / dmax
        c[3 * n + k] = (-dl - dmax) / dmax
        c[4 * n + k] = x[4] - a_max
        c[5 * n + k] = a_min - x[4]
        c[6 * n + k] = -v
        c[7 * n + k] = (U[k, 0] - rate) / rate
        c[8 * n + k] = (-U[k, 0] - rate) / rate
    for i in range(N_KINDS * n):
        sh = lam[i] + rho * c[i]
        if sh > 0.0:
            pen += sh * sh
        pen -= lam[i] * lam[i]
    return cost + pen / (2.0 * rho)


@nb.njit(cache=True)
def gn_model(X, U, ref, wx, wu, lim, lam, rho, c, Q, q, R, r):
    """The Gauss–Newton model of the augmented Lagrangian at (X, U) with constraints c:
    Q (N+1, 6, 6), q (N+1, 6), R (N, 2, 2), r (N, 2), written into the given arrays (node 0 is
    fixed: Q_0 = 0, q_0 = 0)."""
    n = U.shape[0]
    l, vc, amax_p, dmax, rate = lim[0], lim[1], lim[2], lim[3], lim[6]
    Q[:, :, :] = 0.0
    q[:, :] = 0.0
    R[:, :, :] = 0.0
    for k in range(n):
        x = X[k + 1]
        Qk, qk = Q[k + 1], q[k + 1]
        # tracking residuals (v, a, d, Δψ) = state components (3, 4, 1, 2)
        Qk[3, 3], qk[3] = 2.0 * wx[k, 0], 2.0 * wx[k, 0] * (x[3] - ref[0, k + 1])
        Qk[4, 4], qk[4] = 2.0 * wx[k, 1], 2.0 * wx[k, 1] * (x[4] - ref[1, k + 1])
        Qk[1, 1], qk[1] = 2.0 * wx[k, 2], 2.0 * wx[k, 2] * x[1]
        Qk[2, 2], qk[2] = 2.0 * wx[k, 3], 2.0 * wx[k, 3] * x[2]
        R[k, 0, 0], R[k, 1, 1] = 2.0 * wu[k, 0], 2.0 * wu[k, 1]
        r[k, 0], r[k, 1] = 2.0 * wu[k, 0] * U[k, 0], 2.0 * wu[k, 1] * U[k, 1]
        v, dl = x[3], x[5]
        qv = 1.0 + (v / vc) ** 2
        gv = 2.0 * dl * v / (l * qv * qv) / amax_p  # ∂(a⊥/a⊥,max)/∂v
        gd = v * v / (l * qv) / amax_p  # ∂(a⊥/a⊥,max)/∂δ
        for kind in range(7):
            m = lam[kind * n + k] + rho * c[kind * n + k]
            if m <= 0.0:
                continue
            if kind <= 1:  # ±a⊥: gradient (gv, gd) in (v, δ)
                sg = 1.0 if kind == 0 else -1.0
                qk[3] += m * sg * gv
                qk[5] += m * sg * gd
                Qk[3, 3] += rho * gv * gv
                Qk[3, 5] += rho * gv * gd
                Qk[5, 3] += rho * gv * gd
                Qk[5, 5] += rho * gd * gd
            elif kind <= 3:  # ±δ
                g = 1.0 / dmax
                qk[5] += m * (g if kind == 2 else -g)
                Qk[5, 5] += rho * g * g
            elif kind <= 5:  # a ≤ a_max, a ≥ a_min
                qk[4] += m if kind == 4 else -m
                Qk[4, 4] += rho
            else:  # v ≥ 0
                qk[3] -= m
                Qk[3, 3] += rho
        for kind in (7, 8):
            m = lam[kind * n + k] + rho * c[kind * n + k]
            if m > 0.0:
                r[k, 0] += m / rate if kind == 7 else -m / rate
                R[k, 0, 0] += rho / (rate * rate)


@nb.njit(cache=True)
def solve(x0, U0, h, ref, wx, wu, j0, lim, a_bound, lam0, rho0, tol, feas_tol, max_iter):
    """Run the solver from the input guess U0 (N, 2) and multipliers lam0 (9N,); returns
    X (N+1, 6), U (N, 2), status code (``STATUS``), iterations, multipliers."""
    n = U0.shape[0]
    l, vc = lim[0], lim[1]
    U = U0.copy()
    lam = lam0.copy()
    rho = rho0
    X, A, B = rollout_sens(x0, U, h, ref, l, vc)
    c = np.empty(N_KINDS * n)
    c_new = np.empty(N_KINDS * n)
    Q = np.empty((n + 1, NX, NX))
    q = np.empty((n + 1, NX))
    R = np.empty((n, NU, NU))
    r = np.empty((n, NU))
    U_new = np.empty_like(U)
    status, it, inner, last_viol = MAX_ITER, 0, 0, np.inf
    for it in range(1, max_iter + 1):  # noqa: B007
        m0 = merit(X, U, ref, wx, wu, j0, lim, a_bound, lam, rho, c)
        gn_model(X, U, ref, wx, wu, lim, lam, rho, c, Q, q, R, r)
        du = lqr_step(A, B, Q, R, q, r)
        if not np.all(np.isfinite(du)):
            return X, U, SINGULAR, it, lam
        dX = propagate(A, B, du)
        slope = np.sum(q * dX) + np.sum(r * du)  # directional derivative along du
        step, accepted, m_new = 1.0, False, m0
        for _ in range(8):  # backtracking (Armijo) on the augmented Lagrangian
            for k in range(n):
                U_new[k, 0] = U[k, 0] + step * du[k, 0]
                U_new[k, 1] = U[k, 1] + step * du[k, 1]
            X_new = rollout(x0, U_new, h, ref, l, vc)
            m_new = merit(X_new, U_new, ref, wx, wu, j0, lim, a_bound, lam, rho, c_new)
            if np.isfinite(m_new) and m_new <= m0 + 1e-4 * step * slope:
                accepted = True
                break
            step *= 0.5
        inner += 1
        change = m0 - m_new if accepted else 0.0
        if accepted:
            U[:, :] = U_new
            c[:] = c_new
            X, A, B = rollout_sens(x0, U, h, ref, l, vc)
        small = change <= tol * (1.0 + abs(m0))
        if not (small or inner >= INNER_MAX):
            continue
        viol = np.max(c)  # outer update of the multipliers (and of ρ)
        if viol <= feas_tol and small:
            status = CONVERGED
            break
        for i in range(N_KINDS * n):
            lam[i] = max(0.0, lam[i] + rho * c[i])
        if viol > 0.25 * last_viol:
            rho = min(rho * 4.0, RHO_MAX)
        last_viol = viol
        inner = 0
    return X, U, status, it, lam
