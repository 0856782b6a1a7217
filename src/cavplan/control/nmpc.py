"""Lateral trajectory tracking by nonlinear MPC (paper Sec. IV-E, docs/design.md §6).

The longitudinal planner fixes s∥(t), v∥(t), a∥(t); this controller stabilises that plan along
the reference path with the nonlinear single-track model in Frenet coordinates of
:mod:`cavplan.control.frenet_model` (state x = (s, d, Δψ, v, a, δ), input u = (u_δ = δ̇, u_a = ȧ)).

Cost (paper eq. 12) on a grid of N steps of Δt (default 60 × 50 ms = 3 s):

    J = Σ_{k<N} Δt [w_v (v_k − v∥)² + w_a (a_k − a∥)² + w_δ̇ u_δ,k² + w_d d_k² + w_φ Δψ_k²
                    + w_j u_a,k²]
        + w_T [w_v (v_N − v∥)² + w_d d_N² + w_φ Δψ_N²],

where the small jerk weight w_j only regularises the otherwise free u_a (the paper's cost has
no term for it; at 0.5 s⁶/m² it outweighed w_a so that a stop plan's deceleration was reached
late: ``test_nmpc``. Below 0.2 the augmented Lagrangian stalls infeasible on some cold starts
in the curve where a⊥,max binds). The reference heading is the path's, so φ − φ_ref = Δψ,
and d_ref = 0.

Constraints at every node after the first (the first is the measured state): the lateral
acceleration a⊥² ≤ b_k² (eq. 13), stated to the solvers in the equivalent form −b_k ≤ a⊥ ≤ b_k
(the square's gradient vanishes at a⊥ = 0, which a linearising solver cannot use); |δ| ≤ δ_max;
a ∈ [a_min, a_max]; v ≥ 0; and |u_δ| ≤ δ̇_max on the inputs. They are true inequality
constraints of the NLP — no penalty. The bound b_k is a⊥,max except where the tracked plan
itself is faster than eq. 2 allows (the planner's grace for an initial excess over v_max, e.g. a
start in a curve): there it is what holding the path at the plan's speed takes plus a⊥,max, so
the lane is kept while the plan sheds the excess (:func:`a_perp_bounds`).

The curvature along the horizon is the route's, linearised around where the longitudinal plan
puts the vehicle: κ(s) ≈ κ̄_k + κ̄'_k (s − s̄_k) with s̄_k = s_0 + s∥(τ + t_k) − s∥(τ). This keeps
the NLP smooth and small (no table look-up inside it) while s − s̄ stays small.

Solvers (``NmpcParams.solver``), all on the same OCP:

- ``"al-gn"`` (default, chosen by measurement — ``cavplan bench lateral --all-solvers``): an
  augmented Lagrangian (as the paper's GRAMPC) in single-shooting form, one compiled kernel
  (:mod:`cavplan.control.al_gn`). Each Gauss–Newton step rolls the model out (compiled RK4),
  takes the exact derivatives of the RK4 map and solves the quadratic model of the augmented
  Lagrangian by a Riccati recursion (:func:`cavplan.control.frenet_model.lqr_step`), followed by
  an Armijo line search; when the merit stops falling (or after ``al_gn.INNER_MAX`` steps) the
  multipliers are updated and ρ is raised if the violation did not shrink. Warm-started from
  the previous solution shifted by the elapsed time and its multipliers.
- ``"sqpmethod"``, ``"fatrop"``, ``"ipopt"``: CasADi's ``nlpsol`` on the multiple-shooting NLP
  (variables x_0, u_0, x_1, …, x_N; per stage the RK4 gap, then the path constraints, the
  order fatrop's structure detection expects), built ONCE and re-solved with the time-varying
  data as parameters. ``sqpmethod`` uses ``qrqp`` with the Gauss–Newton Hessian (the cost's,
  supplied as ``hess_lag``). IPOPT at a tight tolerance is the reference of the benchmark.

A failed solve (solver error, non-finite numbers, constraint violation beyond ``feas_tol``) is
reported in :attr:`MpcSolution.status`; :class:`cavplan.control.tracking.NmpcTracker` then falls
back to the shifted previous solution while it still covers ``fallback_horizon`` [s] and then to
the fail-safe (:func:`fail_safe_solution`). No exception leaves :meth:`LateralMpc.solve` for a
solver failure.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.config import LimitParams
from cavplan.control import al_gn
from cavplan.control import frenet_model as fm
from cavplan.road.path import ReferencePath, wrap_angle

NX, NU = fm.NX, fm.NU
_PREF = 5  # per-node reference rows: v, a, s_bar, kappa_bar, dkappa_bar


class NmpcParams(BaseModel):
    """Settings of the lateral NMPC (SI units). Vehicle defaults: a mid-size car."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    steps: int = Field(60, ge=5, le=400, description="horizon grid points N")
    dt: float = Field(0.05, gt=0, le=0.5, description="grid step Δt [s]")
    wheelbase: float = Field(2.8, gt=0, description="l [m]")
    v_char: float = Field(20.0, gt=0, description="characteristic velocity [m/s]")
    delta_max: float = Field(0.55, gt=0, description="steering angle limit [rad]")
    delta_rate_max: float = Field(0.7, gt=0, description="steering rate limit [rad/s]")
    a_min: float = Field(-6.0, lt=0, description="hardest deceleration [m/s²]")
    a_max: float = Field(3.0, gt=0, description="strongest acceleration [m/s²]")
    a_perp_max: float = Field(1.45, gt=0, description="lateral acceleration bound [m/s²]")
    v_tolerance: float = Field(
        LimitParams.model_fields["v_tolerance"].default,
        ge=0,
        description="the planner's tolerance on v_max [m/s]: where a plan is faster than eq. 2 "
        "by more, the a⊥ bound grows by what its speed needs on the path (a_perp_bounds)",
    )
    w_v: float = Field(10.0, ge=0, description="speed tracking weight [s²/m²]")
    w_a: float = Field(1.0, ge=0, description="acceleration tracking weight [s⁴/m²]")
    w_ddelta: float = Field(1.0, gt=0, description="steering rate weight [s²/rad²]")
    w_d: float = Field(10.0, ge=0, description="lateral offset weight [1/m²]")
    w_phi: float = Field(20.0, ge=0, description="heading error weight [1/rad²]")
    w_jerk: float = Field(0.2, gt=0, description="jerk regularisation [s⁶/m²]")
    w_terminal: float = Field(1.0, ge=0, description="terminal weight factor w_T [s]")
    solver: Literal["al-gn", "sqpmethod", "fatrop", "ipopt"] = Field(
        "al-gn", description="solver (module docstring)"
    )
    rho: float = Field(100.0, gt=0, description="augmented-Lagrangian penalty ρ (al-gn)")
    max_iter: int = Field(8, ge=1, description="iteration limit per solve (warm start)")
    max_iter_cold: int = Field(40, ge=1, description="iteration limit of a cold start")
    tol: float = Field(
        1e-4, gt=0, description="al-gn: converged when the relative merit change is below"
    )
    feas_tol: float = Field(
        0.02, gt=0, description="accepted constraint violation of a solution [m/s², rad, m/s]"
    )
    fallback_horizon: float = Field(
        1.0, gt=0, description="a shifted previous solution is used while it covers this [s]"
    )
    a_fail_safe: float = Field(-3.0, lt=0, description="braking of the fail-safe [m/s²]")


@dataclass(frozen=True)
class Reference:
    """Per-node data of one solve: v∥, a∥ (N+1,), the linearisation points s̄ (N+1,) [m] with
    the route curvature κ̄ [1/m] and its slope κ̄' [1/m²] there."""

    v: np.ndarray
    a: np.ndarray
    s_bar: np.ndarray
    kappa: np.ndarray
    dkappa: np.ndarray

    def rows(self) -> np.ndarray:
        """(5, N+1) rows v, a, s̄, κ̄, κ̄' (the layout of the compiled rollout)."""
        return np.ascontiguousarray(np.vstack([self.v, self.a, self.s_bar, self.kappa,
                                               self.dkappa]))  # fmt: skip


@dataclass(frozen=True)
class MpcSolution:
    """One solve: the Frenet states X (N+1, 6) and inputs U (N, 2) on the grid t (N+1,) [s]
    after ``t0`` [s]; ``source`` is "solver", "shifted" or "fail_safe"; ``ok`` says whether it
    is a valid solution (converged or at the iteration limit, feasible, finite)."""

    t0: float
    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    source: str
    status: str
    ok: bool
    iterations: int
    solve_ms: float
    cost: float
    max_a_perp: float


def frenet_rhs(x, u, kappa_bar, dkappa_bar, s_bar, l: float, v_char: float):  # noqa: E741
    """Right-hand side of the Frenet single-track model in CasADi symbols (the same model as
    :func:`cavplan.control.frenet_model.rhs_jac`)."""
    s, d, dpsi, v, a, delta = (x[i] for i in range(NX))
    kappa = kappa_bar + dkappa_bar * (s - s_bar)
    s_dot = v * ca.cos(dpsi) / (1.0 - d * kappa)
    yaw = v * delta / (l * (1.0 + (v / v_char) ** 2))
    return ca.vertcat(s_dot, v * ca.sin(dpsi), yaw - kappa * s_dot, a, u[1], u[0])


def rk4_symbolic(x, u, h: float, args):
    """One RK4 step of :func:`frenet_rhs` (CasADi symbols); args = (κ̄, κ̄', s̄, l, v_char)."""
    k1 = frenet_rhs(x, u, *args)
    k2 = frenet_rhs(x + 0.5 * h * k1, u, *args)
    k3 = frenet_rhs(x + 0.5 * h * k2, u, *args)
    k4 = frenet_rhs(x + h * k3, u, *args)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _weights(p: NmpcParams) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal weights of the residuals (v − v∥, a − a∥, d, Δψ) at nodes 1 … N (N, 4) and of
    the inputs (u_δ, u_a) at steps 0 … N−1 (N, 2), so that J = const + Σ w e² (node 0 is
    fixed)."""
    n, h = p.steps, p.dt
    wx = np.tile([h * p.w_v, h * p.w_a, h * p.w_d, h * p.w_phi], (n, 1))
    wx[-1] = [p.w_terminal * p.w_v, 0.0, p.w_terminal * p.w_d, p.w_terminal * p.w_phi]
    wu = np.tile([h * p.w_ddelta, h * p.w_jerk], (n, 1))
    return wx, wu


def ocp_cost(X: np.ndarray, U: np.ndarray, ref: Reference, p: NmpcParams, weights=None) -> float:
    """J (module docstring) of the states X (N+1, 6) and inputs U (N, 2), in numpy;
    ``weights``: :func:`_weights` of p, if already at hand."""
    wx, wu = weights if weights is not None else _weights(p)
    h = p.dt
    x0 = X[0]
    j0 = h * (p.w_v * (x0[3] - ref.v[0]) ** 2 + p.w_a * (x0[4] - ref.a[0]) ** 2
              + p.w_d * x0[1] ** 2 + p.w_phi * x0[2] ** 2)  # fmt: skip
    e = _residuals(X, ref)
    return float(j0 + np.sum(wx * e**2) + np.sum(wu * U**2))


def _residuals(X: np.ndarray, ref: Reference) -> np.ndarray:
    """(N, 4): v − v∥, a − a∥, d, Δψ at nodes 1 … N."""
    return np.column_stack([X[1:, 3] - ref.v[1:], X[1:, 4] - ref.a[1:], X[1:, 1], X[1:, 2]])


def a_perp_bounds(x0: np.ndarray, p: NmpcParams, ref: Reference | None = None) -> np.ndarray:
    """Bounds b_k ≥ a⊥,max [m/s²] of |a⊥| at the nodes 1 … N: a⊥,max, except

    * where the measured state already exceeds it (model mismatch, actuator lag): then the
      first nodes get what the steering rate can take back, half of δ̇_max v_0² / (l q_0) per
      second, so that the OCP stays feasible and the bound is reached as fast as the steering
      allows;
    * where the plan of ``ref`` is faster than eq. 2 allows on the path by more than the
      planner's tolerance, v∥_k > sqrt(a⊥,max / |κ̄_k|) + v_tol (only while it sheds an
      initial excess over v_max, e.g. from a start in a curve): there
      b_k = (v∥_k − v_tol)² |κ̄_k| + a⊥,max, what holding the path at that speed takes
      (a⊥ = v² κ on the path) plus a⊥,max to correct an offset with, so that the lane is not
      traded for a⊥,max (|δ| ≤ δ_max still holds)."""
    v0, d0 = max(float(x0[3]), 0.0), float(x0[5])
    a0 = abs(float(fm.lateral_acceleration(v0, d0, p.wheelbase, p.v_char)))
    _, gd = fm.lateral_acceleration_grad(v0, d0, p.wheelbase, p.v_char)
    t = p.dt * np.arange(1, p.steps + 1)
    bound = np.maximum(p.a_perp_max, a0 - 0.5 * p.delta_rate_max * float(gd) * t)
    if ref is None:
        return bound
    v_excess = np.maximum(np.asarray(ref.v[1:], dtype=float) - p.v_tolerance, 0.0)
    demand = v_excess**2 * np.abs(np.asarray(ref.kappa[1:], dtype=float))
    return np.where(demand > p.a_perp_max, np.maximum(bound, demand + p.a_perp_max), bound)


def constraint_violation(
    X: np.ndarray, U: np.ndarray, p: NmpcParams, a_bound: np.ndarray | None = None
) -> float:
    """Largest violation of the OCP's inequality constraints at nodes 1 … N and on U (≥ 0);
    ``a_bound``: the |a⊥| bounds of the nodes (default a⊥,max)."""
    xs = X[1:]
    a_perp = fm.lateral_acceleration(xs[:, 3], xs[:, 5], p.wheelbase, p.v_char)
    bound = p.a_perp_max if a_bound is None else a_bound
    parts = [
        np.abs(a_perp) - bound,
        np.abs(xs[:, 5]) - p.delta_max,
        xs[:, 4] - p.a_max,
        p.a_min - xs[:, 4],
        -xs[:, 3],
        np.abs(U[:, 0]) - p.delta_rate_max,
    ]
    return float(max(0.0, max(float(np.max(q)) for q in parts)))


class LateralMpc:
    """The OCP of the module docstring; :meth:`solve` re-solves it with the chosen solver."""

    def __init__(self, params: NmpcParams | None = None, solver: str | None = None,
                 tol: float | None = None, max_iter: int | None = None) -> None:  # fmt: skip
        self.params = p = params or NmpcParams()
        self.solver_name = solver or p.solver
        default_tol = p.tol if self.solver_name == "al-gn" else 1e-6
        self.tol = default_tol if tol is None else tol
        self.max_iter = p.max_iter if max_iter is None else max_iter
        self.t = p.dt * np.arange(p.steps + 1)
        self._wx, self._wu = _weights(p)
        self._limits = np.array([p.wheelbase, p.v_char, p.a_perp_max, p.delta_max, p.a_min,
                                 p.a_max, p.delta_rate_max])  # fmt: skip
        self._n_con = 7 * p.steps + 2 * p.steps
        self.multipliers = np.zeros(self._n_con)  # of the last augmented-Lagrangian solve
        if self.solver_name != "al-gn":
            self._build_nlp()

    # ------------------------------------------------------------------ augmented Lagrangian
    def _solve_al(
        self, x0: np.ndarray, ref: Reference, U: np.ndarray, lam: np.ndarray, max_iter: int
    ):
        """The compiled augmented-Lagrangian Gauss–Newton solver (:mod:`cavplan.control.al_gn`);
        returns X, U, status, iterations and the multipliers."""
        p = self.params
        h = p.dt
        j0 = h * (p.w_v * (x0[3] - ref.v[0]) ** 2 + p.w_a * (x0[4] - ref.a[0]) ** 2
                  + p.w_d * x0[1] ** 2 + p.w_phi * x0[2] ** 2)  # fmt: skip
        X, U, code, it, lam = al_gn.solve(
            x0, np.ascontiguousarray(U, dtype=float), h, ref.rows(), self._wx, self._wu,
            float(j0), self._limits, np.ascontiguousarray(self._a_bound, dtype=float),
            np.ascontiguousarray(lam, dtype=float), float(p.rho), float(self.tol),
            float(p.feas_tol), int(max_iter),
        )  # fmt: skip
        return X, U, al_gn.STATUS[code], it, lam

    # ------------------------------------------------------------------ CasADi nlpsol
    def _build_nlp(self) -> None:
        p = self.params
        n, h = p.steps, p.dt
        x0 = ca.SX.sym("x0", NX)
        ref = ca.SX.sym("ref", _PREF, n + 1)
        xs = [ca.SX.sym(f"x{k}", NX) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}", NU) for k in range(n)]
        w, g, lbg, ubg = [], [], [], []
        self._ap_rows: list[int] = []  # rows of g that hold a_perp (bounds set per solve)
        cost = 0.0
        wt = p.w_terminal
        for k in range(n + 1):  # per stage: the RK4 gap first, then x_k's path constraints
            x = xs[k]
            w.append(x)
            ev, ea = x[3] - ref[0, k], x[4] - ref[1, k]
            if k < n:
                u = us[k]
                w.append(u)
                cost += h * (
                    p.w_v * ev**2 + p.w_a * ea**2 + p.w_ddelta * u[0] ** 2 + p.w_d * x[1] ** 2
                    + p.w_phi * x[2] ** 2 + p.w_jerk * u[1] ** 2
                )  # fmt: skip
                args = (ref[3, k], ref[4, k], ref[2, k], p.wheelbase, p.v_char)
                g.append(xs[k + 1] - rk4_symbolic(x, u, h, args))
                lbg += [0.0] * NX
                ubg += [0.0] * NX
            else:
                cost += wt * (p.w_v * ev**2 + p.w_d * x[1] ** 2 + p.w_phi * x[2] ** 2)
            if k == 0:  # the measured initial state
                g.append(x - x0)
                lbg += [0.0] * NX
                ubg += [0.0] * NX
            else:
                a_perp = fm.lateral_acceleration(x[3], x[5], p.wheelbase, p.v_char)
                self._ap_rows.append(len(lbg))
                g.append(a_perp)
                lbg.append(-p.a_perp_max)
                ubg.append(p.a_perp_max)
        x_lb = [-np.inf, -np.inf, -np.inf, 0.0, p.a_min, -p.delta_max]
        x_ub = [np.inf, np.inf, np.inf, np.inf, p.a_max, p.delta_max]
        u_lb, u_ub = [-p.delta_rate_max, -np.inf], [p.delta_rate_max, np.inf]
        self._lbx = np.concatenate([x_lb + u_lb] * n + [x_lb])
        self._ubx = np.concatenate([x_ub + u_ub] * n + [x_ub])
        # node 0 is fixed by the equality: its bounds must not make the NLP infeasible
        self._lbx[:NX] = -np.inf
        self._ubx[:NX] = np.inf
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        w_all, p_all = ca.vertcat(*w), ca.vertcat(x0, ca.vec(ref))
        nlp = {"x": w_all, "p": p_all, "f": cost, "g": ca.vertcat(*g)}
        opts = self._nlp_options(w_all, p_all, cost)
        name = self.solver_name
        self._solver = ca.nlpsol("lateral_mpc", name, nlp, opts)
        self._nw = (n + 1) * NX + n * NU

    def _nlp_options(self, w_all, p_all, cost) -> dict:
        tol, it = self.tol, self.max_iter
        if self.solver_name == "sqpmethod":
            lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", self._lbg.size)
            # Gauss–Newton: the cost's Hessian only (constant, positive semi-definite)
            hess = ca.Function(
                "nlp_hess_l", [w_all, p_all, lam_f, lam_g],
                [lam_f * ca.triu(ca.hessian(cost, w_all)[0])],
                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"],
            )  # fmt: skip
            return {
                "qpsol": "qrqp", "hess_lag": hess, "max_iter": it, "tol_pr": tol, "tol_du": tol,
                "qpsol_options": {"print_iter": False, "print_header": False,
                                  "error_on_fail": False},
                "print_header": False, "print_iteration": False, "print_status": False,
                "print_time": False, "error_on_fail": False,
            }  # fmt: skip
        if self.solver_name == "fatrop":
            return {
                "structure_detection": "auto", "expand": True, "print_time": False,
                "equality": list(map(bool, self._lbg == self._ubg)),
                "fatrop": {"print_level": 0, "max_iter": it, "tol": tol},
            }  # fmt: skip
        return {"print_time": False,
                "ipopt": {"print_level": 0, "max_iter": it, "tol": tol, "sb": "yes"}}  # fmt: skip

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Decision vector of the nlpsol NLP from X (N+1, 6) and U (N, 2)."""
        n = self.params.steps
        body = np.hstack([X[:n], U]).ravel()
        return np.concatenate([body, X[n]])

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.params.steps
        body = w[: n * (NX + NU)].reshape(n, NX + NU)
        return np.vstack([body[:, :NX], w[n * (NX + NU) :][None, :]]), body[:, NX:].copy()

    def _solve_nlp(self, x0: np.ndarray, ref: Reference, X0: np.ndarray, U0: np.ndarray):
        pvec = np.concatenate([x0, ref.rows().ravel(order="F")])
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        lbg[self._ap_rows], ubg[self._ap_rows] = -self._a_bound, self._a_bound
        out = self._solver(x0=self.pack(X0, U0), p=pvec, lbx=self._lbx, ubx=self._ubx,
                           lbg=lbg, ubg=ubg)  # fmt: skip
        stats = self._solver.stats()
        X, U = self.unpack(np.asarray(out["x"]).ravel())
        status = "converged" if stats.get("success", False) else str(stats.get("return_status"))
        if status == "Maximum_Iterations_Exceeded":
            status = "max_iter"
        return X, U, status, int(stats.get("iter_count", -1))

    # ------------------------------------------------------------------ public
    def initial_guess(self, x0: np.ndarray, ref: Reference) -> tuple[np.ndarray, np.ndarray]:
        """Cold start: inputs that steer to the path curvature and follow a∥, rolled out."""
        p = self.params
        n = p.steps
        v = np.maximum(ref.v, 0.0)
        delta = np.clip(np.arctan(p.wheelbase * (1 + (v / p.v_char) ** 2) * ref.kappa),
                        -p.delta_max, p.delta_max)  # fmt: skip
        a = np.clip(ref.a, p.a_min, p.a_max)
        U = np.zeros((n, NU))
        delta[0], a[0] = x0[5], x0[4]
        U[:, 0] = np.clip(np.diff(delta) / p.dt, -p.delta_rate_max, p.delta_rate_max)
        U[:, 1] = np.diff(a) / p.dt
        X = fm.rollout(np.asarray(x0, float), U, p.dt, ref.rows(), p.wheelbase, p.v_char)
        return X, U

    def solve(
        self, x0: np.ndarray, ref: Reference, guess: tuple[np.ndarray, np.ndarray] | None = None,
        t0: float = 0.0, multipliers: np.ndarray | None = None,
    ) -> MpcSolution:  # fmt: skip
        """Solve from the Frenet state x0 (6,) for ``ref``; ``guess`` = (X, U) warm start
        (default: :meth:`initial_guess`); ``multipliers``: the augmented Lagrangian's start
        (default: those of the previous solve, zeros after a cold start with no guess). Never
        raises for a solver failure: ``ok`` and ``status`` say what happened."""
        if guess is None and multipliers is None:
            self.multipliers = np.zeros(self._n_con)
        p = self.params
        x0 = np.asarray(x0, dtype=float)
        if not np.all(np.isfinite(x0)):
            return self._failed(x0, t0, "non-finite state", 0.0)
        X0, U0 = guess if guess is not None else self.initial_guess(x0, ref)
        self._a_bound = a_perp_bounds(x0, p, ref)
        tic = time.perf_counter()
        try:
            if self.solver_name == "al-gn":
                lam = self.multipliers if multipliers is None else multipliers
                iters = self.max_iter if guess is not None else max(self.max_iter,
                                                                     p.max_iter_cold)  # fmt: skip
                X, U, status, it, lam = self._solve_al(
                    x0, ref, U0, np.array(lam, dtype=float), iters
                )
                self.multipliers = lam
            else:
                X0 = np.array(X0, dtype=float)
                X0[0] = x0
                X, U, status, it = self._solve_nlp(x0, ref, X0, U0)
        except RuntimeError as exc:  # the solver crashed on this data: report, do not raise
            ms = 1e3 * (time.perf_counter() - tic)
            return self._failed(x0, t0, "error: " + str(exc).splitlines()[0][:200], ms)
        ms = 1e3 * (time.perf_counter() - tic)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            return self._failed(x0, t0, "non-finite solution", ms)
        viol = constraint_violation(X, U, p, self._a_bound)
        ok = status in ("converged", "max_iter") and viol <= p.feas_tol
        if status in ("converged", "max_iter") and not ok:
            status = f"infeasible ({viol:.3g})"
        a_perp = float(np.max(np.abs(fm.lateral_acceleration(X[1:, 3], X[1:, 5], p.wheelbase,
                                                             p.v_char))))  # fmt: skip
        return MpcSolution(t0, self.t.copy(), X, U, "solver", status, ok, it, ms,
                           ocp_cost(X, U, ref, p), a_perp)  # fmt: skip

    def _failed(self, x0: np.ndarray, t0: float, status: str, ms: float) -> MpcSolution:
        n = self.params.steps
        return MpcSolution(t0, self.t.copy(), np.tile(x0, (n + 1, 1)), np.zeros((n, NU)),
                           "solver", status, False, -1, ms, np.inf, np.inf)  # fmt: skip


def shift(sol: MpcSolution, elapsed: float, params: NmpcParams) -> tuple[np.ndarray, np.ndarray]:
    """Warm start (X, U) from ``sol`` moved ``elapsed`` [s] on: interpolated on the shifted
    grid; past its end the last state is carried on at its speed and the inputs are zero."""
    tq = sol.t + elapsed
    X = np.column_stack([np.interp(tq, sol.t, sol.X[:, i]) for i in range(NX)])
    beyond = tq > sol.t[-1]
    if beyond.any():
        X[beyond, 0] = sol.X[-1, 0] + sol.X[-1, 3] * (tq[beyond] - sol.t[-1])
    tu = sol.t[:-1] + elapsed
    U = np.column_stack([np.interp(tu, sol.t[:-1], sol.U[:, i], right=0.0) for i in range(NU)])
    U[:, 0] = np.clip(U[:, 0], -params.delta_rate_max, params.delta_rate_max)
    return X, U


def fail_safe_solution(
    x0: np.ndarray, params: NmpcParams, t0: float, status: str, kappa: float = 0.0
) -> MpcSolution:
    """No solver: brake at ``a_fail_safe`` (reached with the jerk bound a_fail_safe / 0.5 s)
    to a standstill with the steering angle held — the curve of the moment is held while the
    vehicle slows down. Rolled out with the NMPC's model for a path of constant curvature
    ``kappa`` [1/m] (the route's at the start), so the prediction is approximate."""
    p = params
    n = p.steps
    t = p.dt * np.arange(n + 1)
    X = np.empty((n + 1, NX))
    X[0] = np.asarray(x0, dtype=float)
    U = np.zeros((n, NU))
    jerk = abs(p.a_fail_safe) / 0.5
    for k in range(n):
        x = X[k]
        a_target = p.a_fail_safe if x[3] > 0.0 else 0.0
        U[k, 1] = np.clip((a_target - x[4]) / p.dt, -jerk, jerk)
        nxt = fm.rk4(x, U[k], p.dt, kappa, 0.0, 0.0, p.wheelbase, p.v_char)
        if nxt[3] <= 0.0:  # stopped: held by the brakes
            nxt[3], nxt[4] = 0.0, 0.0
        X[k + 1] = nxt
    a_perp = float(np.max(np.abs(fm.lateral_acceleration(X[:, 3], X[:, 5], p.wheelbase,
                                                         p.v_char))))  # fmt: skip
    return MpcSolution(t0, t, X, U, "fail_safe", status, True, 0, 0.0, np.nan, a_perp)


def reference(
    route: ReferencePath, s0: float, tau: float, plan_t: np.ndarray, plan_s: np.ndarray,
    plan_v: np.ndarray, plan_a: np.ndarray, grid: np.ndarray,
) -> Reference:  # fmt: skip
    """Per-node reference for a solve τ [s] after the plan's start, from arc length s0 [m]:
    the plan's v∥, a∥ at τ + t_k (held past its end, a∥ = 0 there), the linearisation points
    s̄_k = s0 + s∥(τ + t_k) − s∥(τ) and the route curvature and its slope there."""
    tq = tau + grid
    v = np.interp(tq, plan_t, plan_v)
    past = tq > plan_t[-1]
    a = np.where(past, 0.0, np.interp(tq, plan_t, plan_a))
    s_rel = np.interp(tq, plan_t, plan_s) - np.interp(tau, plan_t, plan_s)
    s_rel[past] += plan_v[-1] * (tq[past] - plan_t[-1])
    s_bar = s0 + s_rel
    kappa = route.kappa_at(s_bar)
    ds = 0.5
    dkappa = (route.kappa_at(s_bar + ds) - route.kappa_at(s_bar - ds)) / (2 * ds)
    return Reference(v, a, s_bar, kappa, dkappa)


def frenet_state(route: ReferencePath, s: float, d: float, yaw: float, v: float, a: float,
                 delta: float) -> np.ndarray:  # fmt: skip
    """NMPC state (6,) from the Frenet position (s, d) [m], world yaw [rad], v, a and δ."""
    dpsi = float(wrap_angle(yaw - float(route.heading_at(np.array([s]))[0])))
    return np.array([s, d, dpsi, v, a, delta], dtype=float)


def to_world(route: ReferencePath, sol: MpcSolution) -> np.ndarray:
    """The drivable trajectory T* (N+1, 7): t [s] (absolute, t0 + t_k), x [m], y [m], ψ [rad],
    v [m/s], a [m/s²], δ [rad]."""
    X = sol.X
    xy = route.from_frenet(X[:, 0], X[:, 1])
    psi = route.heading_at(X[:, 0]) + X[:, 2]
    return np.column_stack([sol.t0 + sol.t, xy, psi, X[:, 3], X[:, 4], X[:, 5]])
