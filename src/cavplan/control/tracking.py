"""Trajectory trackers of the closed loop: the lateral NMPC (default) and the baseline.

Both turn the planner's longitudinal trajectory (s∥, v∥, a∥ over the planner's time grid, made
at ``t_plan``) and the vehicle state into the actuator commands (δ_cmd [rad], a_cmd [m/s²])
at every physics step.

:class:`NmpcTracker` re-solves the NMPC (:mod:`cavplan.control.nmpc`) at ``rate`` [Hz] from the
measured state and, between solves, plays the solution out: δ_cmd = δ*(t + t_δ), read ahead
by the steering lead time, and a_cmd = a*(t) + t_a ȧ*(t), the exact inverse of a first-order
drive/brake lag with time constant t_a (the NMPC's model has no actuator lag; a read-ahead
a*(t + t_a) instead lagged a stop plan by up to 0.5 m/s² near its end and overshot it).
A solve that fails (``ok`` False) is replaced by the previous solution
shifted to now while it still covers ``fallback_horizon``, and after that by the fail-safe
(brake with the steering held). Every solve is logged in :attr:`NmpcTracker.log`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cavplan.control import nmpc
from cavplan.control.baseline import BaselineParams, acceleration_command, steering_command
from cavplan.road.path import ReferencePath
from cavplan.vehicle.model import VehicleModel


@dataclass(frozen=True)
class SolveRecord:
    """One NMPC solve in the loop: time [s], solver time [ms], iterations, the source of the
    trajectory used ("solver", "shifted", "fail_safe"), the solver status and max |a⊥| of the
    trajectory used [m/s²]."""

    t: float
    solve_ms: float
    iterations: int
    source: str
    status: str
    max_a_perp: float


class BaselineTracker:
    """The geometric path follower + longitudinal feedback of :mod:`cavplan.control.baseline`."""

    def __init__(self, route: ReferencePath, model: VehicleModel, params: BaselineParams):
        self.route, self.model, self.params = route, model, params
        self.log: list[SolveRecord] = []

    def command(self, t, x, s, d, dpsi, plan_t, plan_s, plan_v, plan_a, t_plan):
        """(δ_cmd, a_cmd) at t [s] for the world state x (6,) with Frenet pose (s, d, Δψ)."""
        delta = steering_command(s, d, dpsi, float(x[3]), self.route, self.model, self.params)
        a = acceleration_command(t - t_plan, s, float(x[3]), plan_t, plan_s, plan_v, plan_a,
                                 self.params)  # fmt: skip
        return delta, a


class NmpcTracker:
    """The lateral NMPC in the loop (module docstring)."""

    def __init__(
        self, route: ReferencePath, params: nmpc.NmpcParams | None = None, rate: float = 20.0,
        steer_lead: float = 0.1, accel_lead: float = 0.25, record: bool = False,
    ) -> None:  # fmt: skip
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError("NMPC rate must be a positive number of Hz")
        self.route = route
        self.params = params or nmpc.NmpcParams()
        self.mpc = nmpc.LateralMpc(self.params)
        self.period = 1.0 / rate
        self.steer_lead, self.accel_lead = steer_lead, accel_lead
        self.solution: nmpc.MpcSolution | None = None
        self._last_good: nmpc.MpcSolution | None = None
        self.log: list[SolveRecord] = []
        # with record=True, every OCP as posed in the loop: (x0, ref, guess, multipliers, t)
        self.problems: list[tuple] | None = [] if record else None

    def _solve(self, t, x, s, d, plan_t, plan_s, plan_v, plan_a, t_plan) -> nmpc.MpcSolution:
        p = self.params
        x_f = nmpc.frenet_state(self.route, s, d, float(x[2]), max(float(x[3]), 0.0),
                                float(x[5]), float(x[4]))  # fmt: skip
        ref = nmpc.reference(self.route, s, t - t_plan, plan_t, plan_s, plan_v, plan_a,
                             self.mpc.t)  # fmt: skip
        prev = self._last_good
        guess = None if prev is None else nmpc.shift(prev, t - prev.t0, p)
        if guess is not None:
            guess[0][0] = x_f
        if self.problems is not None:
            lam = None if guess is None else self.mpc.multipliers.copy()
            self.problems.append((x_f, ref, guess, lam, t))
        sol = self.mpc.solve(x_f, ref, guess, t0=t)
        if sol.ok:
            self._last_good = sol
            return sol
        if prev is not None and t - prev.t0 + p.fallback_horizon <= prev.t[-1]:
            X, U = nmpc.shift(prev, t - prev.t0, p)
            return nmpc.MpcSolution(t, prev.t.copy(), X, U, "shifted", sol.status, True,
                                    sol.iterations, sol.solve_ms, np.nan,
                                    prev.max_a_perp)  # fmt: skip
        kappa = float(self.route.kappa_at(np.array([s]))[0])
        fs = nmpc.fail_safe_solution(x_f, p, t, sol.status, kappa)
        self._last_good = None
        return nmpc.MpcSolution(fs.t0, fs.t, fs.X, fs.U, fs.source, fs.status, True,
                                sol.iterations, sol.solve_ms, fs.cost, fs.max_a_perp)  # fmt: skip

    def command(self, t, x, s, d, dpsi, plan_t, plan_s, plan_v, plan_a, t_plan):
        """(δ_cmd, a_cmd) at t [s] for the world state x (6,) with Frenet pose (s, d, Δψ);
        re-solves when a period has passed since the last solve."""
        sol = self.solution
        if sol is None or t - sol.t0 >= self.period - 1e-9:
            sol = self._solve(t, x, s, d, plan_t, plan_s, plan_v, plan_a, t_plan)
            self.solution = sol
            self.log.append(SolveRecord(t, sol.solve_ms, sol.iterations, sol.source,
                                        sol.status, sol.max_a_perp))  # fmt: skip
        tau = t - sol.t0
        delta = float(np.interp(tau + self.steer_lead, sol.t, sol.X[:, 5]))
        # the inverse of the drive's first-order lag: a_cmd = a* + τ_a ȧ* (u_a is held per step)
        k = min(int(np.floor(tau / (sol.t[1] - sol.t[0]) + 1e-9)), sol.U.shape[0] - 1)
        a = float(np.interp(tau, sol.t, sol.X[:, 4])) + self.accel_lead * float(sol.U[k, 1])
        return delta, a

    def trajectory(self) -> np.ndarray | None:
        """T* of the current solution (N+1, 7: t, x, y, ψ, v, a, δ), None before the first."""
        return None if self.solution is None else nmpc.to_world(self.route, self.solution)
