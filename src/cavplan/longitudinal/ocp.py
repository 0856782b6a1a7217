"""Analytic solution of the time-weighted-jerk OCP (paper eq. 9, docs/design.md §1).

Minimise ∫₀ᵀ w(t) u(t)² dt, w(t) = (w_t + t)/(2 + 2t), for the triple integrator s' = v, v' = a,
a' = u with both end states fixed. The optimal jerk is u(t) = q(t)(1 + t)/(t + w_t) with
q(t) = c₀ + c₁t + c₂t²; the three costate constants solve M(T, w_t)·c = b.

All functions are vectorised over a leading batch shape ``...``: states are ``(..., 3)`` arrays of
(s [m], v [m/s], a [m/s²]), durations ``T`` are ``(...)`` [s]. Nothing here loops over candidates.

For w_t/T > ``QUADRATURE_RATIO`` the log terms of the closed form cancel badly; there the same
quantities are computed by Gauss–Legendre quadrature of the (analytic) integrands.
"""

from __future__ import annotations

import numpy as np

QUADRATURE_RATIO = 10.0
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


def _r_coefficients(c: np.ndarray, w_t: float) -> tuple[np.ndarray, ...]:
    """u = r0 + r1 t + r2 t² + R/(t + w_t): polynomial division of q(t)(1 + t)/(t + w_t)."""
    eps = 1.0 - w_t
    c0, c1, c2 = c[..., 0], c[..., 1], c[..., 2]
    r2 = c2
    r1 = c1 + eps * c2
    r0 = c0 + eps * c1 - w_t * eps * c2
    big_r = eps * (c0 - c1 * w_t + c2 * w_t * w_t)
    return r0, r1, r2, big_r


def _log_basis(t: np.ndarray, w_t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Antiderivatives of 1/(t + w_t) of order 1..3 that vanish at t = 0 (series for small t)."""
    x = t / w_t
    log_term = np.log1p(x)
    small = np.abs(x) < 1e-3
    # (t + w)L − t = w[(1 + x)L − x],  (t + w)²L/2 − ¾t² − wt/2 = w²[(1 + x)²L/2 − ¾x² − x/2]
    f2 = w_t * ((1.0 + x) * log_term - x)
    f3 = w_t * w_t * (0.5 * (1.0 + x) ** 2 * log_term - 0.75 * x * x - 0.5 * x)
    if np.any(small):
        xs = np.where(small, x, 0.0)
        f2 = np.where(small, w_t * (xs**2 / 2 - xs**3 / 6 + xs**4 / 12), f2)
        f3 = np.where(small, w_t * w_t * (xs**3 / 6 - xs**4 / 24 + xs**5 / 60), f3)
    return log_term, f2, f3


def _closed_form_state(
    x0: np.ndarray, c: np.ndarray, t: np.ndarray, w_t: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(s, v, a, u) at local time t of the segment (docs/design.md §1 formulas)."""
    s0, v0, a0 = x0[..., 0], x0[..., 1], x0[..., 2]
    r0, r1, r2, big_r = _r_coefficients(c, w_t)
    t2 = t * t
    t3 = t2 * t
    a = a0 + r0 * t + r1 * t2 / 2 + r2 * t3 / 3
    v = v0 + a0 * t + r0 * t2 / 2 + r1 * t3 / 6 + r2 * t2 * t2 / 12
    s = s0 + v0 * t + a0 * t2 / 2 + r0 * t3 / 6 + r1 * t2 * t2 / 24 + r2 * t2 * t3 / 60
    u = r0 + r1 * t + r2 * t2
    if w_t != 1.0:
        f1, f2, f3 = _log_basis(t, w_t)
        a = a + big_r * f1
        v = v + big_r * f2
        s = s + big_r * f3
        u = u + big_r / (t + w_t)
    return s, v, a, u


def _jerk(c: np.ndarray, tau: np.ndarray, w_t: float) -> np.ndarray:
    """u(τ) = q(τ)(1 + τ)/(τ + w_t), evaluated directly (no cancellation)."""
    q = c[..., 0:1] + c[..., 1:2] * tau + c[..., 2:3] * tau * tau
    return q * (1.0 + tau) / (tau + w_t)


def _quadrature_nodes(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes τ (..., n) on [0, t] and weights (..., n)."""
    t = np.asarray(t, dtype=float)[..., None]
    return 0.5 * t * (_GL_X + 1.0), 0.5 * t * _GL_W


def _quadrature_state(
    x0: np.ndarray, c: np.ndarray, t: np.ndarray, w_t: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(s, v, a, u) at t by quadrature: a = ∫u, v = ∫(t−τ)u, s = ∫(t−τ)²/2 u."""
    t = np.asarray(t, dtype=float)
    c_b = np.broadcast_to(c, t.shape + (3,))
    tau, wq = _quadrature_nodes(t)
    u_tau = _jerk(c_b, tau, w_t) * wq
    lag = t[..., None] - tau
    s0, v0, a0 = x0[..., 0], x0[..., 1], x0[..., 2]
    a = a0 + u_tau.sum(-1)
    v = v0 + a0 * t + (lag * u_tau).sum(-1)
    s = s0 + v0 * t + a0 * t * t / 2 + (0.5 * lag * lag * u_tau).sum(-1)
    u = _jerk(c_b, t[..., None], w_t)[..., 0]
    return s, v, a, u


def segment_state(
    x0: np.ndarray, c: np.ndarray, t: np.ndarray, w_t: float, T: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State (s, v, a) and jerk u of segments at local times t (eq. 9 solution).

    x0: (..., 3) start states; c: (..., 3) costate constants; t: (...) local times [s], all
    broadcast together. T (the segment durations) selects the quadrature branch where
    w_t/T > QUADRATURE_RATIO; by default t itself is used for that decision.
    """
    t = np.asarray(t, dtype=float)
    scale = t if T is None else np.broadcast_to(np.asarray(T, dtype=float), t.shape)
    if w_t == 1.0 or np.all(w_t <= QUADRATURE_RATIO * scale):
        return _closed_form_state(x0, c, t, w_t)
    use_q = w_t > QUADRATURE_RATIO * scale
    shape = np.broadcast_shapes(x0.shape[:-1], c.shape[:-1], t.shape)
    x0b = np.broadcast_to(x0, shape + (3,))
    cb = np.broadcast_to(c, shape + (3,))
    tb = np.broadcast_to(t, shape)
    out = [
        np.array(o, dtype=float) for o in np.broadcast_arrays(*_closed_form_state(x0, c, t, w_t))
    ]
    q = np.broadcast_to(use_q, shape)
    if np.any(q):
        vals = _quadrature_state(x0b[q], cb[q], tb[q], w_t)
        for o, val in zip(out, vals, strict=True):
            o[q] = val
    return tuple(out)


def _response_matrix(T: np.ndarray, w_t: float) -> np.ndarray:
    """M(T, w_t): rows (a, v, s) at T of the basis responses c = e_j from rest; (..., 3, 3)."""
    T = np.asarray(T, dtype=float)
    eye = np.eye(3)
    zero = np.zeros(3)
    cols = []
    for j in range(3):
        s, v, a, _ = segment_state(zero, eye[j], T, w_t)
        cols.append(np.stack([a, v, s], axis=-1))
    return np.stack(cols, axis=-1)


def boundary_residual(x0: np.ndarray, xf: np.ndarray, T: np.ndarray) -> np.ndarray:
    """b = [a_T − a₀, v_T − v₀ − a₀T, s_T − s₀ − v₀T − a₀T²/2] (..., 3)."""
    s0, v0, a0 = x0[..., 0], x0[..., 1], x0[..., 2]
    return np.stack(
        [
            xf[..., 2] - a0,
            xf[..., 1] - v0 - a0 * T,
            xf[..., 0] - s0 - v0 * T - 0.5 * a0 * T * T,
        ],
        axis=-1,
    )


def solve_segments(x0: np.ndarray, xf: np.ndarray, T: np.ndarray, w_t: float) -> np.ndarray:
    """Costate constants c (..., 3) of the optimal segment from x0 to xf in time T > 0 (eq. 9)."""
    x0 = np.asarray(x0, dtype=float)
    xf = np.asarray(xf, dtype=float)
    T = np.asarray(T, dtype=float)
    if w_t <= 0:
        raise ValueError("w_t must be positive")
    if w_t == 1.0:
        return _solve_quintic(x0, xf, T)
    m = _response_matrix(T, w_t)
    b = boundary_residual(x0, xf, T)
    return np.linalg.solve(m, b[..., None])[..., 0]


def _solve_quintic(x0: np.ndarray, xf: np.ndarray, T: np.ndarray) -> np.ndarray:
    """w_t = 1: u = c₀ + c₁t + c₂t² (minimum-jerk quintic), M inverted in closed form."""
    b = boundary_residual(x0, xf, T)
    ba, bv, bs = b[..., 0], b[..., 1], b[..., 2]
    t2 = T * T
    # M = [[T, T²/2, T³/3], [T²/2, T³/6, T⁴/12], [T³/6, T⁴/24, T⁵/60]]; inverse times b:
    c0 = 3.0 * (ba * t2 - 8.0 * bv * T + 20.0 * bs) / (t2 * T)
    c1 = 24.0 * (-ba * t2 + 7.0 * bv * T - 15.0 * bs) / (t2 * t2)
    c2 = 30.0 * (ba * t2 - 6.0 * bv * T + 12.0 * bs) / (t2 * t2 * T)
    return np.stack([c0, c1, c2], axis=-1)


def _power_integrals(T: np.ndarray, w_t: float, n_max: int) -> np.ndarray:
    """I_n(T) = ∫₀ᵀ τⁿ/(τ + w_t) dτ for n = 0..n_max, closed form; (..., n_max + 1)."""
    T = np.asarray(T, dtype=float)
    base = np.log1p(T / w_t)
    out = []
    for n in range(n_max + 1):
        val = (-w_t) ** n * base
        for k in range(1, n + 1):
            val = val + (-w_t) ** (n - k) * T**k / k
        out.append(val)
    return np.stack(out, axis=-1)


def segment_cost(c: np.ndarray, T: np.ndarray, w_t: float) -> np.ndarray:
    """J = ∫₀ᵀ (w_t + t)/(2 + 2t) u² dt of segments (..., ) — closed form or quadrature."""
    c = np.asarray(c, dtype=float)
    T = np.asarray(T, dtype=float)
    c0, c1, c2 = c[..., 0], c[..., 1], c[..., 2]
    if w_t == 1.0:
        # J = ½∫q², q = c0 + c1 t + c2 t²
        return 0.5 * (
            c0 * c0 * T
            + c0 * c1 * T**2
            + (c1 * c1 + 2 * c0 * c2) * T**3 / 3
            + c1 * c2 * T**4 / 2
            + c2 * c2 * T**5 / 5
        )
    # coefficients of q(t)²(1 + t), degree 5
    q2 = [c0 * c0, 2 * c0 * c1, c1 * c1 + 2 * c0 * c2, 2 * c1 * c2, c2 * c2]
    e = [q2[0]] + [q2[k] + q2[k - 1] for k in range(1, 5)] + [q2[4]]
    ints = _power_integrals(T, w_t, 5)
    closed = 0.5 * sum(e[k] * ints[..., k] for k in range(6))
    use_q = w_t > QUADRATURE_RATIO * T
    if not np.any(use_q):
        return closed
    shape = np.broadcast_shapes(c.shape[:-1], T.shape)
    T = np.broadcast_to(T, shape)
    tau, wq = _quadrature_nodes(T)
    u = _jerk(np.broadcast_to(c, shape + (3,)), tau, w_t)
    weight = (w_t + tau) / (2.0 + 2.0 * tau)
    quad = (weight * u * u * wq).sum(-1)
    return np.where(np.broadcast_to(use_q, shape), quad, closed)
