"""Frenet single-track model of the lateral NMPC (docs/design.md §6) as compiled kernels.

State x = (s [m], d [m], Δψ [rad], v [m/s], a [m/s²], δ [rad]), input u = (u_δ [rad/s],
u_a [m/s³]); along the horizon the route curvature is linearised, κ(s) = κ̄ + κ̄' (s − s̄):

    ṡ = v cos Δψ / (1 − d κ),   ḋ = v sin Δψ,   Δψ̇ = v δ / (l q) − κ ṡ,
    v̇ = a,   ȧ = u_a,   δ̇ = u_δ,         q = 1 + (v / v_char)².

Everything here is pure and allocation-light: the right-hand side with its analytic Jacobian,
one RK4 step with the exact derivative of the RK4 map (the variational equations pushed through
the four stages), a rollout over the horizon, the Riccati (LQR) Newton step that the
augmented-Lagrangian solver of :mod:`cavplan.control.nmpc` uses, and the condensed
sensitivities G = ∂(x_1 … x_N)/∂(u_0 … u_{N−1}) (the tests' independent check of that step).
The same model in CasADi symbols (for the reference NLP) is
:func:`cavplan.control.nmpc.frenet_rhs`; tests check one against the other.
"""

from __future__ import annotations

import numba as nb
import numpy as np

NX, NU = 6, 2


@nb.njit(cache=True)
def rhs_jac(x, u, kb, dkb, sb, l, v_char, f, jx, ju):  # noqa: E741
    """f = ẋ, jx = ∂f/∂x (6, 6), ju = ∂f/∂u (6, 2), written into the given arrays."""
    s, d, dpsi, v, delta = x[0], x[1], x[2], x[3], x[5]
    kappa = kb + dkb * (s - sb)
    den = 1.0 - d * kappa
    c, sn = np.cos(dpsi), np.sin(dpsi)
    q = 1.0 + (v / v_char) ** 2
    s_dot = v * c / den
    f[0] = s_dot
    f[1] = v * sn
    f[2] = v * delta / (l * q) - kappa * s_dot
    f[3] = x[4]
    f[4] = u[1]
    f[5] = u[0]
    jx[:, :] = 0.0
    ju[:, :] = 0.0
    ds_s = v * c * d * dkb / den**2
    ds_d = v * c * kappa / den**2
    ds_psi = -v * sn / den
    ds_v = c / den
    jx[0, 0], jx[0, 1], jx[0, 2], jx[0, 3] = ds_s, ds_d, ds_psi, ds_v
    jx[1, 2], jx[1, 3] = v * c, sn
    jx[2, 0] = -dkb * s_dot - kappa * ds_s
    jx[2, 1] = -kappa * ds_d
    jx[2, 2] = -kappa * ds_psi
    jx[2, 3] = delta * (1.0 - (v / v_char) ** 2) / (l * q * q) - kappa * ds_v
    jx[2, 5] = v / (l * q)
    jx[3, 4] = 1.0
    ju[4, 1] = 1.0
    ju[5, 0] = 1.0


@nb.njit(cache=True)
def _matmul_into(out, m1, m2, scale, add):
    """out = add·out + scale·(m1 @ m2) for small matrices (explicit loops: no BLAS call)."""
    r, k = m1.shape
    c = m2.shape[1]
    for i in range(r):
        for j in range(c):
            acc = 0.0
            for q in range(k):
                acc += m1[i, q] * m2[q, j]
            out[i, j] = scale * acc if add == 0.0 else add * out[i, j] + scale * acc


@nb.njit(cache=True)
def rk4_sens(x, u, h, kb, dkb, sb, l, v_char, x_next, a_mat, b_mat):  # noqa: E741
    """One RK4 step of h [s]: x_next, and the exact derivatives A = ∂x_next/∂x (6, 6) and
    B = ∂x_next/∂u (6, 2) of the RK4 map (stage derivatives dk_i = J_i (I + c_i h dk_{i−1}))."""
    _rk4_sens_work(x, u, h, kb, dkb, sb, l, v_char, x_next, a_mat, b_mat, np.empty(NX),
                   np.empty((NX, NX)), np.empty((NX, NU)), np.empty(NX), np.empty((NX, NX)),
                   np.empty((NX, NU)), np.empty((NX, NX)), np.empty((NX, NU)))  # fmt: skip


@nb.njit(cache=True)
def _jac_mul(jx, m, out):
    """out = jx @ m for the Jacobian's sparsity (rows 4, 5 zero; row 3 = e_4ᵀ; row 1 in
    columns 2, 3; rows 0, 2 in columns 0–3 and 5)."""
    for j in range(m.shape[1]):
        m0, m1, m2, m3, m5 = m[0, j], m[1, j], m[2, j], m[3, j], m[5, j]
        out[0, j] = jx[0, 0] * m0 + jx[0, 1] * m1 + jx[0, 2] * m2 + jx[0, 3] * m3
        out[1, j] = jx[1, 2] * m2 + jx[1, 3] * m3
        out[2, j] = jx[2, 0] * m0 + jx[2, 1] * m1 + jx[2, 2] * m2 + jx[2, 3] * m3 + jx[2, 5] * m5
        out[3, j] = m[4, j]
        out[4, j] = 0.0
        out[5, j] = 0.0


@nb.njit(cache=True)
def _rk4_sens_work(x, u, h, kb, dkb, sb, l, v_char, x_next, a_mat, b_mat, f, jx, ju, xs,  # noqa: E741
                   dxs_dx, dxs_du, dk_dx, dk_du):  # fmt: skip
    """:func:`rk4_sens` with caller-provided work arrays (no allocation)."""
    dxs_dx[:, :] = 0.0
    for i in range(NX):
        dxs_dx[i, i] = 1.0
    dxs_du[:, :] = 0.0
    x_next[:] = x
    a_mat[:, :] = 0.0
    for i in range(NX):
        a_mat[i, i] = 1.0
    b_mat[:, :] = 0.0
    xs[:] = x
    for i in range(4):
        wi = h / 6.0 if (i == 0 or i == 3) else h / 3.0
        c = 0.5 * h if i < 2 else h
        rhs_jac(xs, u, kb, dkb, sb, l, v_char, f, jx, ju)
        _jac_mul(jx, dxs_dx, dk_dx)
        _jac_mul(jx, dxs_du, dk_du)
        for r in range(NX):
            x_next[r] += wi * f[r]
            for q in range(NX):
                a_mat[r, q] += wi * dk_dx[r, q]
            for q in range(NU):
                dk_du[r, q] += ju[r, q]
                b_mat[r, q] += wi * dk_du[r, q]
        if i < 3:
            for r in range(NX):
                xs[r] = x[r] + c * f[r]
                for q in range(NX):
                    dxs_dx[r, q] = c * dk_dx[r, q] + (1.0 if r == q else 0.0)
                for q in range(NU):
                    dxs_du[r, q] = c * dk_du[r, q]


@nb.njit(cache=True)
def rhs(x, u, kb, dkb, sb, l, v_char, f):  # noqa: E741
    """f = ẋ (the first part of :func:`rhs_jac`), written into f."""
    kappa = kb + dkb * (x[0] - sb)
    v = x[3]
    s_dot = v * np.cos(x[2]) / (1.0 - x[1] * kappa)
    f[0] = s_dot
    f[1] = v * np.sin(x[2])
    f[2] = v * x[5] / (l * (1.0 + (v / v_char) ** 2)) - kappa * s_dot
    f[3] = x[4]
    f[4] = u[1]
    f[5] = u[0]


@nb.njit(cache=True)
def _rk4_into(x, u, h, kb, dkb, sb, l, v_char, out, xs, f):  # noqa: E741
    """out = one RK4 step of h [s] from x (work arrays xs, f; out must not alias x)."""
    out[:] = x
    xs[:] = x
    for i in range(4):
        rhs(xs, u, kb, dkb, sb, l, v_char, f)
        wi = h / 6.0 if (i == 0 or i == 3) else h / 3.0
        c = 0.5 * h if i < 2 else h
        for r in range(NX):
            out[r] += wi * f[r]
            xs[r] = x[r] + c * f[r]


@nb.njit(cache=True)
def rk4(x, u, h, kb, dkb, sb, l, v_char):  # noqa: E741
    """One RK4 step of h [s] (no derivatives)."""
    out = np.empty(NX)
    _rk4_into(x, u, h, kb, dkb, sb, l, v_char, out, np.empty(NX), np.empty(NX))
    return out


@nb.njit(cache=True)
def rollout(x0, U, h, ref, l, v_char):  # noqa: E741
    """States X (N+1, 6) from x0 (6,) under the inputs U (N, 2); ``ref`` (5, N+1) rows v∥, a∥,
    s̄, κ̄, κ̄' (the per-node data; step k uses node k's linearisation)."""
    n = U.shape[0]
    X = np.empty((n + 1, NX))
    X[0] = x0
    xs, f = np.empty(NX), np.empty(NX)
    for k in range(n):
        _rk4_into(X[k], U[k], h, ref[3, k], ref[4, k], ref[2, k], l, v_char, X[k + 1], xs, f)
    return X


@nb.njit(cache=True)
def rollout_sens(x0, U, h, ref, l, v_char):  # noqa: E741
    """:func:`rollout` plus the stage derivatives A (N, 6, 6) and B (N, 6, 2)."""
    n = U.shape[0]
    X = np.empty((n + 1, NX))
    A = np.empty((n, NX, NX))
    B = np.empty((n, NX, NU))
    X[0] = x0
    xn = np.empty(NX)
    f, xs = np.empty(NX), np.empty(NX)
    jx, dxs_dx, dk_dx = np.empty((NX, NX)), np.empty((NX, NX)), np.empty((NX, NX))
    ju, dxs_du, dk_du = np.empty((NX, NU)), np.empty((NX, NU)), np.empty((NX, NU))
    for k in range(n):
        _rk4_sens_work(X[k], U[k], h, ref[3, k], ref[4, k], ref[2, k], l, v_char, xn, A[k],
                       B[k], f, jx, ju, xs, dxs_dx, dxs_du, dk_dx, dk_du)  # fmt: skip
        X[k + 1] = xn
    return X, A, B


@nb.njit(cache=True)
def condense(A, B):
    """G (N, 6, 2N): G[k−1] = ∂x_k/∂(u_0 … u_{N−1}) for k = 1 … N (block lower triangular:
    x_k depends on u_j for j < k only)."""
    n = A.shape[0]
    G = np.zeros((n, NX, NU * n))
    for k in range(n):
        if k > 0:
            cols = NU * k
            for r in range(NX):
                for j in range(cols):
                    acc = 0.0
                    for q in range(NX):
                        acc += A[k, r, q] * G[k - 1, q, j]
                    G[k, r, j] = acc
        G[k, :, NU * k : NU * (k + 1)] = B[k]
    return G


def lateral_acceleration(v: np.ndarray, delta: np.ndarray, l: float, v_char: float):  # noqa: E741
    """a⊥ = δ v² / (l (1 + (v/v_char)²)) [m/s²] (paper eq. 13)."""
    return delta * v**2 / (l * (1.0 + (v / v_char) ** 2))


def lateral_acceleration_grad(v: np.ndarray, delta: np.ndarray, l: float, v_char: float):  # noqa: E741
    """(∂a⊥/∂v, ∂a⊥/∂δ) of :func:`lateral_acceleration`."""
    q = 1.0 + (v / v_char) ** 2
    return 2.0 * delta * v / (l * q * q), v**2 / (l * q)


@nb.njit(cache=True)
def lqr_step(A, B, Q, R, q, r):
    """Newton step of a linear-quadratic problem along a dynamically consistent rollout.

    Minimises Σ_k ½ δx_kᵀ Q_k δx_k + q_kᵀ δx_k + ½ δu_kᵀ R_k δu_k + r_kᵀ δu_k
    (k = 0 … N for the states, 0 … N−1 for the inputs) subject to δx_{k+1} = A_k δx_k + B_k δu_k,
    δx_0 = 0, by the Riccati recursion; returns δu (N, 2). ``Q`` (N+1, 6, 6), ``R`` (N, 2, 2)
    positive definite, ``q`` (N+1, 6), ``r`` (N, 2). Equal to solving the
    condensed system H δu = −g (tests check that)."""
    n = A.shape[0]
    K = np.empty((n, NU, NX))
    kff = np.empty((n, NU))
    P = Q[n].copy()
    p = q[n].copy()
    PA = np.empty((NX, NX))
    PB = np.empty((NX, NU))
    qxx = np.empty((NX, NX))
    quu = np.empty((NU, NU))
    qux = np.empty((NU, NX))
    qx = np.empty(NX)
    qu = np.empty(NU)
    for k in range(n - 1, -1, -1):
        a, b = A[k], B[k]
        _matmul_into(PA, P, a, 1.0, 0.0)
        _matmul_into(PB, P, b, 1.0, 0.0)
        for i in range(NX):
            acc = q[k, i]
            for j in range(NX):
                acc += a[j, i] * p[j]
                s_ = Q[k, i, j]
                for m in range(NX):
                    s_ += a[m, i] * PA[m, j]
                qxx[i, j] = s_
            qx[i] = acc
        for i in range(NU):
            acc = r[k, i]
            for j in range(NX):
                acc += b[j, i] * p[j]
            qu[i] = acc
            for j in range(NU):
                s_ = R[k, i, j]
                for m in range(NX):
                    s_ += b[m, i] * PB[m, j]
                quu[i, j] = s_
            for j in range(NX):
                s_ = 0.0
                for m in range(NX):
                    s_ += b[m, i] * PA[m, j]
                qux[i, j] = s_
        det = quu[0, 0] * quu[1, 1] - quu[0, 1] * quu[1, 0]
        i00, i11 = quu[1, 1] / det, quu[0, 0] / det
        i01, i10 = -quu[0, 1] / det, -quu[1, 0] / det
        for j in range(NX):
            K[k, 0, j] = -(i00 * qux[0, j] + i01 * qux[1, j])
            K[k, 1, j] = -(i10 * qux[0, j] + i11 * qux[1, j])
        kff[k, 0] = -(i00 * qu[0] + i01 * qu[1])
        kff[k, 1] = -(i10 * qu[0] + i11 * qu[1])
        for i in range(NX):
            acc = qx[i]
            for m in range(NU):
                acc += qux[m, i] * kff[k, m]
            p[i] = acc
            for j in range(NX):
                s_ = qxx[i, j]
                for m in range(NU):
                    s_ += qux[m, i] * K[k, m, j]
                P[i, j] = s_
        for i in range(NX):  # keep P symmetric
            for j in range(i + 1, NX):
                avg = 0.5 * (P[i, j] + P[j, i])
                P[i, j] = avg
                P[j, i] = avg
    du = np.empty((n, NU))
    dx = np.zeros(NX)
    nxt = np.empty(NX)
    for k in range(n):
        for i in range(NU):
            acc = kff[k, i]
            for j in range(NX):
                acc += K[k, i, j] * dx[j]
            du[k, i] = acc
        for i in range(NX):
            acc = 0.0
            for j in range(NX):
                acc += A[k, i, j] * dx[j]
            for j in range(NU):
                acc += B[k, i, j] * du[k, j]
            nxt[i] = acc
        dx[:] = nxt
    return du


@nb.njit(cache=True)
def propagate(A, B, du):
    """δx (N+1, 6) of the linearised dynamics for the input increments du (N, 2), δx_0 = 0."""
    n = A.shape[0]
    dx = np.zeros((n + 1, NX))
    for k in range(n):
        for i in range(NX):
            acc = 0.0
            for j in range(NX):
                acc += A[k, i, j] * dx[k, j]
            for j in range(NU):
                acc += B[k, i, j] * du[k, j]
            dx[k + 1, i] = acc
    return dx
