"""The compiled al-gn kernels against independent numpy code and finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.control import al_gn, nmpc
from cavplan.control import frenet_model as fm
from cavplan.road.junction import load_builtin

P = nmpc.NmpcParams()
N = P.steps


@pytest.fixture(scope="module")
def problem():
    """A perturbed trajectory in the S-curve with random multipliers (some constraints
    violated, some active, some inactive)."""
    route = load_builtin("occluded_yield_junction").ego_route
    s0, v = 120.0, 6.5
    grid = P.dt * np.arange(N + 1)
    t = np.arange(0.0, 10.01, 0.1)
    ref = nmpc.reference(route, s0, 0.0, t, s0 + v * t, np.full_like(t, v), np.zeros_like(t),
                         grid)  # fmt: skip
    mpc = nmpc.LateralMpc(P)
    x0 = nmpc.frenet_state(route, s0, 0.2, float(route.heading_at([s0])[0]) + 0.02, v, 0.3, 0.05)
    rng = np.random.default_rng(3)
    _, U = mpc.initial_guess(x0, ref)
    U = np.ascontiguousarray(U + rng.normal(0.0, 0.4, U.shape))
    X = fm.rollout(x0, U, P.dt, ref.rows(), P.wheelbase, P.v_char)
    lam = np.where(rng.random(9 * N) < 0.3, rng.uniform(0.0, 5.0, 9 * N), 0.0)
    bound = nmpc.a_perp_bounds(x0, P)
    j0 = P.dt * (P.w_v * (x0[3] - ref.v[0]) ** 2 + P.w_a * (x0[4] - ref.a[0]) ** 2
                 + P.w_d * x0[1] ** 2 + P.w_phi * x0[2] ** 2)  # fmt: skip
    return mpc, ref, X, U, lam, bound, float(j0)


def _merit(problem, X, U, rho=100.0):
    mpc, ref, _, _, lam, bound, j0 = problem
    c = np.empty(9 * N)
    m = al_gn.merit(X, U, ref.rows(), mpc._wx, mpc._wu, j0, mpc._limits, bound, lam, rho, c)
    return m, c


def test_merit_is_the_cost_plus_the_penalty_and_the_constraints_match_numpy(problem):
    mpc, ref, X, U, lam, bound, _ = problem
    rho = 100.0
    m, c = _merit(problem, X, U, rho)
    assert np.max(c) > 0.0  # the perturbed trajectory violates something
    # worst violation in physical units, as constraint_violation measures it
    scale = np.concatenate([np.full(2 * N, P.a_perp_max), np.full(2 * N, P.delta_max),
                            np.ones(3 * N), np.full(2 * N, P.delta_rate_max)])  # fmt: skip
    assert np.max(c * scale) == pytest.approx(nmpc.constraint_violation(X, U, P, bound))
    pen = np.sum(np.maximum(0.0, lam + rho * c) ** 2 - lam**2) / (2 * rho)
    assert m == pytest.approx(nmpc.ocp_cost(X, U, ref, P) + pen, rel=1e-12)


def test_gauss_newton_gradient_is_the_merit_gradient(problem):
    """q and r of the Gauss–Newton model are the exact gradient of the merit with respect to
    the node states and the inputs (only the Hessian is approximated)."""
    mpc, ref, X, U, lam, _, _ = problem
    rho = 100.0
    _, c = _merit(problem, X, U, rho)
    Q, q = np.empty((N + 1, 6, 6)), np.empty((N + 1, 6))
    R, r = np.empty((N, 2, 2)), np.empty((N, 2))
    al_gn.gn_model(X, U, ref.rows(), mpc._wx, mpc._wu, mpc._limits, lam, rho, c, Q, q, R, r)
    eps = 1e-6
    rng = np.random.default_rng(0)
    for k in rng.choice(np.arange(1, N + 1), 12, replace=False):
        for i in range(6):
            Xp, Xm = X.copy(), X.copy()
            Xp[k, i] += eps
            Xm[k, i] -= eps
            fd = (_merit(problem, Xp, U, rho)[0] - _merit(problem, Xm, U, rho)[0]) / (2 * eps)
            assert q[k, i] == pytest.approx(fd, rel=1e-4, abs=1e-5), (k, i)
        for i in range(2):
            Up, Um = U.copy(), U.copy()
            Up[k - 1, i] += eps
            Um[k - 1, i] -= eps
            fd = (_merit(problem, X, Up, rho)[0] - _merit(problem, X, Um, rho)[0]) / (2 * eps)
            assert r[k - 1, i] == pytest.approx(fd, rel=1e-4, abs=1e-5), (k, i)
    assert np.all(q[0] == 0.0) and np.all(Q[0] == 0.0)  # the first node is fixed
    # the model's Hessian is positive semidefinite at every node and definite on the inputs
    assert np.all(np.linalg.eigvalsh(Q[1:]) >= -1e-9)
    assert np.all(np.linalg.eigvalsh(R) > 0.0)


def test_solver_descends_and_reports_its_iterations(problem):
    """From the perturbed start the solver lowers the cost, ends feasible and returns a
    dynamically consistent rollout; the multipliers are non-negative."""
    mpc, ref, X, U, _, bound, j0 = problem
    zeros = np.zeros(9 * N)
    Xs, Us, code, it, lam = al_gn.solve(X[0], U, P.dt, ref.rows(), mpc._wx, mpc._wu, j0,
                                        mpc._limits, bound, zeros, P.rho, 1e-8, P.feas_tol,
                                        60)  # fmt: skip
    assert al_gn.STATUS[code] == "converged"
    assert 1 <= it <= 60
    assert nmpc.ocp_cost(Xs, Us, ref, P) < 0.5 * nmpc.ocp_cost(X, U, ref, P)
    assert nmpc.constraint_violation(Xs, Us, P, bound) <= P.feas_tol
    np.testing.assert_allclose(
        Xs, fm.rollout(X[0], Us, P.dt, ref.rows(), P.wheelbase, P.v_char), atol=1e-12
    )
    assert np.all(lam >= 0.0)
