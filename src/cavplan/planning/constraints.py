"""Constraint check of candidates (paper eq. 11): a_min ≤ a ≤ a_max, 0 ≤ v ≤ v_max(s, t), and
(beyond the paper) the comfort bound |j| ≤ j_max for the options with I ≥ 1.

Each check returns a (K,) boolean of violations, so rejections can be counted by reason. The
static limit gets a grace ramp: if the ego is already above v_max(s₀) by e₀ (tracking error), the
bound is relaxed by e₀·(1 − m(t/t_grace)), m(τ) = 10τ³ − 15τ⁴ + 6τ⁵ for τ ≤ 1 (the minimum-jerk
shape, so a minimum-jerk return to v_max within t_grace fits under it), so the planner brakes back
instead of failing over to the emergency stop.
"""

from __future__ import annotations

import numpy as np

from cavplan.context.speed_limits import PiecewiseConstant
from cavplan.risk.model import ObjectPredictions
from cavplan.safety.safe_distance import safe_distance

T_GRACE = 3.0  # [s], the default of LimitParams.t_grace


def acceleration_violation(a: np.ndarray, a_min: float, a_max: float, tol: float) -> np.ndarray:
    """Outside [a_min, a_max] anywhere — or not finite (a NaN never passes)."""
    return np.any(~((a >= a_min - tol) & (a <= a_max + tol)), axis=1)


def jerk_violation(j: np.ndarray, j_max: float, tol: float = 1e-6) -> np.ndarray:
    """|jerk| above the comfort bound anywhere on the grid — or not finite."""
    return np.any(~(np.abs(j) <= j_max + tol), axis=1)


def negative_speed(v: np.ndarray, tol: float) -> np.ndarray:
    return np.any(v < -tol, axis=1)


def speed_grace(t: np.ndarray, v0_excess: float, t_grace: float = T_GRACE) -> np.ndarray:
    """Relaxation [m/s] of v_max at times t [s] for an initial excess v0_excess [m/s]."""
    tau = np.clip(np.asarray(t, dtype=float) / t_grace, 0.0, 1.0)
    return v0_excess * (1.0 - tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau))


def static_speed_violation(
    s: np.ndarray,
    v: np.ndarray,
    t: np.ndarray,
    v_max: PiecewiseConstant,
    v0_excess: float,
    tol: float,
    t_grace: float = T_GRACE,
) -> np.ndarray:
    grace = speed_grace(t, v0_excess, t_grace)
    return np.any(v > v_max(s) + tol + grace[None, :], axis=1)


def dynamic_speed_violation(
    s: np.ndarray,
    v: np.ndarray,
    leaders: ObjectPredictions,
    ego_length: float,
    gap: tuple[float, ...],
    tol: float,
) -> np.ndarray:
    """Eq. 4 for every lead vehicle: where s ≥ s_pred(t) − s⁺(t), with
    s⁺ = Δ_safe(v(t), v_pred(t); δ, |a_ego|, |a_lead|) + half the lengths + the standstill
    gap d₀, v ≤ v_pred(t); and the bumpers never touch. ``gap``: (δ [s], |a_ego|, |a_lead|
    [m/s²]) and optionally d₀ [m] (default 0)."""
    out = np.zeros(s.shape[0], dtype=bool)
    d0 = float(gap[3]) if len(gap) > 3 else 0.0
    for i in range(leaders.count):  # few leaders; vectorised over candidates
        half = 0.5 * (leaders.length[i] + ego_length)
        s_plus = safe_distance(v, leaders.v[i][None, :], *gap[:3]) + half + d0
        zone = s >= leaders.mu[i][None, :] - s_plus
        out |= np.any(zone & (v > leaders.v[i][None, :] + tol), axis=1)
        out |= np.any(s > (leaders.mu[i] - half)[None, :], axis=1)
    return out
