"""Longitudinal trajectory candidates from target sequences (paper Sec. IV-C, Algorithm 1).

A candidate is planned segment-wise along its target sequence ⟨(x_f,i, t_f,i)⟩ with the analytic
OCP solution (eq. 9) and evaluated on a common time grid. After its last target a candidate
continues with zero jerk (constant acceleration a_f, which is 0 for every option the planner
samples, so it holds its final velocity). Everything is vectorised over candidates: a batch with
N_t targets is one set of numpy operations, whatever the number of candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cavplan.longitudinal.kernel import check_grid, evaluate_and_check, evaluate_grid
from cavplan.longitudinal.ocp import (
    QUADRATURE_RATIO,
    _log_basis,
    _r_coefficients,
    segment_cost,
    segment_state,
    solve_segments,
)


@dataclass(frozen=True)
class TargetBatch:
    """Target sequences of K options with the same number of targets N_t.

    states: (K, N_t, 3) target states (s [m], v [m/s], a [m/s²]);
    times:  (K, N_t) absolute final times t_f,i [s] measured from now, strictly increasing.
    """

    states: np.ndarray
    times: np.ndarray

    @property
    def size(self) -> int:
        return int(self.states.shape[0])


@dataclass(frozen=True)
class Trajectories:
    """K trajectories on the grid t (G,): s, v, a, j are (K, G); cost_jerk (K,) is Σ_i ∫ w u²."""

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    cost_jerk: np.ndarray
    cost_time: np.ndarray  # Σ_i Δt_f,i² (K,)

    @property
    def size(self) -> int:
        return int(self.s.shape[0])


def _solve(x0: np.ndarray, batch: TargetBatch, w_t: float) -> tuple[np.ndarray, ...]:
    """Segment starts (K, N_t + 1, 3), start times (K, N_t + 1), durations (K, N_t) and costate
    constants (K, N_t + 1, 3) — the last segment (after the final target) has u = 0."""
    k, n_t = batch.times.shape
    starts = np.empty((k, n_t + 1, 3))
    starts[:, 0, :] = np.asarray(x0, dtype=float)
    starts[:, 1:, :] = batch.states
    t_start = np.zeros((k, n_t + 1))
    t_start[:, 1:] = batch.times
    dt_seg = np.diff(t_start, axis=1)
    coeff = np.zeros((k, n_t + 1, 3))
    coeff[:, :n_t, :] = solve_segments(starts[:, :n_t, :], batch.states, dt_seg, w_t)
    return starts, t_start, dt_seg, coeff


def evaluate_batch(
    x0: np.ndarray,
    batch: TargetBatch,
    t: np.ndarray,
    w_t: float,
    backend: str = "numba",
    check: tuple | None = None,
):
    """Solve and evaluate all segments of a batch on the grid t (eq. 9, concatenated per eq. 10).

    x0: (3,) current longitudinal state; t: (G,) grid [s] starting at 0. backend "numba" (the
    compiled kernel) or "numpy" (the vectorised reference); both give the same numbers.
    check: the arguments of `kernel.check_grid` after (s, v, a, t); then the constraint check
    runs fused with the evaluation (w_t = 1) or right after it, and (trajectories, check result)
    is returned.
    """
    k, n_t = batch.times.shape
    starts, t_start, dt_seg, coeff = _solve(x0, batch, w_t)
    cost_jerk = segment_cost(coeff[:, :n_t, :], dt_seg, w_t).sum(axis=1)
    cost_time = (dt_seg * dt_seg).sum(axis=1)

    T_seg = np.concatenate([dt_seg, np.full((k, 1), np.inf)], axis=1)
    quadrature = w_t != 1.0 and np.any(w_t > QUADRATURE_RATIO * T_seg)
    if quadrature or backend == "numpy":
        # segment index of every grid time: number of targets already reached
        seg = (t[None, None, :] > batch.times[:, :, None]).sum(axis=1)  # (K, G) in 0..N_t
    if quadrature:
        # rare regime (w_t ≫ T): generic evaluation with the quadrature branch
        tau = t[None, :] - np.take_along_axis(t_start, seg, axis=1)
        x_seg = np.take_along_axis(starts, seg[..., None], axis=1)
        c_seg = np.take_along_axis(coeff, seg[..., None], axis=1)
        s, v, a, j = segment_state(x_seg, c_seg, tau, w_t, T=np.take_along_axis(T_seg, seg, axis=1))
    elif backend == "numpy":
        s, v, a, j = _gather_closed_form(starts, coeff, t_start, seg, t, w_t)
    else:
        r = np.stack(_r_coefficients(coeff, w_t), axis=-1)
        s, v, a, j = (np.empty((k, t.size)) for _ in range(4))
        tc = np.ascontiguousarray(t, dtype=float)
        if check is not None and w_t == 1.0:
            checked = evaluate_and_check(starts, t_start, r, tc, s, v, a, j, *check)
            traj = Trajectories(t=t, s=s, v=v, a=a, j=j, cost_jerk=cost_jerk, cost_time=cost_time)
            return traj, checked
        evaluate_grid(starts, t_start, r, tc, w_t, s, v, a, j)
    traj = Trajectories(t=t, s=s, v=v, a=a, j=j, cost_jerk=cost_jerk, cost_time=cost_time)
    if check is not None:
        return traj, check_grid(traj.s, traj.v, traj.a, t, *check)
    return traj


def evaluate_sva(x0: np.ndarray, batch: TargetBatch, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """s, v, a (K, G) of a batch with w_t = 1 and nothing else: the solve of eq. 9 and the
    compiled evaluation (its jerk output goes to a scratch array). The floor of `cavplan bench`.
    """
    k, n_t = batch.times.shape
    starts, t_start, _, coeff = _solve(x0, batch, 1.0)
    r = np.zeros((k, n_t + 1, 4))
    r[..., :3] = coeff  # w_t = 1: r0, r1, r2 = c0, c1, c2 and R = 0
    s, v, a, j = (np.empty((k, t.size)) for _ in range(4))
    evaluate_grid(starts, t_start, r, np.ascontiguousarray(t, dtype=float), 1.0, s, v, a, j)
    return s, v, a


def _gather_closed_form(
    starts: np.ndarray,
    coeff: np.ndarray,
    t_start: np.ndarray,
    seg: np.ndarray,
    t: np.ndarray,
    w_t: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form s, v, a, u on the grid: per-segment coefficients gathered by flat index,
    then Horner's scheme (docs/design.md §1 formulas)."""
    k, n1 = t_start.shape
    flat = (np.arange(k)[:, None] * n1 + seg).ravel()

    def pick(x: np.ndarray) -> np.ndarray:
        return x.reshape(-1)[flat].reshape(seg.shape)

    r0, r1, r2, big_r = _r_coefficients(coeff, w_t)
    tau = t[None, :] - pick(t_start)
    s0, v0, a0 = pick(starts[..., 0]), pick(starts[..., 1]), pick(starts[..., 2])
    r0, r1, r2 = pick(r0), pick(r1), pick(r2)
    j = r0 + tau * (r1 + tau * r2)
    a = a0 + tau * (r0 + tau * (r1 / 2 + tau * r2 / 3))
    v = v0 + tau * (a0 + tau * (r0 / 2 + tau * (r1 / 6 + tau * r2 / 12)))
    s = s0 + tau * (v0 + tau * (a0 / 2 + tau * (r0 / 6 + tau * (r1 / 24 + tau * r2 / 60))))
    if w_t != 1.0:
        big_r = pick(big_r)
        f1, f2, f3 = _log_basis(tau, w_t)
        a = a + big_r * f1
        v = v + big_r * f2
        s = s + big_r * f3
        j = j + big_r / (tau + w_t)
    return s, v, a, j


def concatenate(parts: list[Trajectories]) -> Trajectories:
    """Stack trajectory sets on the same grid."""
    if len(parts) == 1:
        return parts[0]
    return Trajectories(
        t=parts[0].t,
        s=np.concatenate([p.s for p in parts]),
        v=np.concatenate([p.v for p in parts]),
        a=np.concatenate([p.a for p in parts]),
        j=np.concatenate([p.j for p in parts]),
        cost_jerk=np.concatenate([p.cost_jerk for p in parts]),
        cost_time=np.concatenate([p.cost_time for p in parts]),
    )


def time_grid(horizon: float, dt: float) -> np.ndarray:
    """Evaluation grid 0, dt, …, horizon [s] (inclusive)."""
    n = int(round(horizon / dt))
    return np.arange(n + 1) * dt


def emergency_brake(
    x0: np.ndarray, t: np.ndarray, a_min: float, jerk: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The fail-safe of last resort: ramp a to a_min with |jerk|, brake to standstill, hold.

    Exact piecewise integration (a is piecewise linear in t). Returns s, v, a, j on t (G,).
    """
    s0, v0, a0 = (float(x) for x in x0)
    v0 = max(v0, 0.0)
    a0 = min(a0, 0.0) if v0 <= 0.0 else max(a0, a_min)
    t_ramp = max(a0 - a_min, 0.0) / jerk
    # velocity at end of ramp and the stop time
    v_ramp = v0 + a0 * t_ramp - 0.5 * jerk * t_ramp**2
    if v_ramp <= 0.0:
        # stops during the ramp: solve v0 + a0 τ − ½ j τ² = 0 (positive root)
        disc = a0 * a0 + 2.0 * jerk * v0
        t_stop = (a0 + np.sqrt(disc)) / jerk
        t_ramp = t_stop
    else:
        t_stop = t_ramp + v_ramp / -a_min
    tc = np.minimum(t, t_stop)
    in_ramp = tc <= t_ramp
    tr = np.minimum(tc, t_ramp)
    a_r = a0 - jerk * tr
    v_r = v0 + a0 * tr - 0.5 * jerk * tr**2
    s_r = s0 + v0 * tr + 0.5 * a0 * tr**2 - jerk * tr**3 / 6.0
    tb = np.maximum(tc - t_ramp, 0.0)
    s = np.where(in_ramp, s_r, s_r + v_r * tb + 0.5 * a_min * tb**2)
    v = np.where(in_ramp, v_r, v_r + a_min * tb)
    a = np.where(in_ramp, a_r, a_min)
    j = np.where(in_ramp, -jerk, 0.0)
    stopped = t >= t_stop
    v = np.where(stopped, 0.0, np.maximum(v, 0.0))
    a = np.where(stopped, 0.0, a)
    j = np.where(stopped, 0.0, j)
    return s, v, a, j
