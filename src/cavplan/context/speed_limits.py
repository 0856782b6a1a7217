"""Speed-limit profiles of the situation context (paper eqs. 2 and 4, docs/design.md §2).

Static: v_max(s) = min(v_sl(s), sqrt(a⊥,max/|κ(s)|)) (eq. 2). The S_RA heuristic "passengers
drive through curves at constant speed" makes it piecewise constant: v_sl, or the speed at the
minimum radius of each curve. Dynamic (eq. 4): behind a lead vehicle v_max(s, t) is v_max(t)
before s_pred(t) − s⁺(t) and v_pred(t) from there on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def curvature_speed_limit(kappa: np.ndarray, a_perp_max: float) -> np.ndarray:
    """sqrt(a⊥,max / |κ|) [m/s]; +inf on straights (eq. 2, second term)."""
    k = np.abs(np.asarray(kappa, dtype=float))
    with np.errstate(divide="ignore"):
        return np.where(k > 1e-9, np.sqrt(a_perp_max / np.maximum(k, 1e-300)), np.inf)


def speed_limit_profile(v_sl: np.ndarray, kappa: np.ndarray, a_perp_max: float) -> np.ndarray:
    """Eq. 2 pointwise: min(v_sl, sqrt(a⊥,max/|κ|))."""
    return np.minimum(np.asarray(v_sl, dtype=float), curvature_speed_limit(kappa, a_perp_max))


@dataclass(frozen=True)
class PiecewiseConstant:
    """v(s) = values[i] on [breaks[i], breaks[i+1]); values[-1] beyond the last break."""

    breaks: np.ndarray
    values: np.ndarray

    def __call__(self, s: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(self.breaks, s, side="right") - 1
        return self.values[np.clip(idx, 0, self.values.size - 1)]


@dataclass(frozen=True)
class Curve:
    """A curve of the route: [s_start, s_end) with the speed at its minimum radius [m/s]."""

    s_start: float
    s_end: float
    v_curve: float
    min_radius: float


def find_curves(
    s: np.ndarray, v_pointwise: np.ndarray, v_sl: np.ndarray, kappa: np.ndarray, merge_gap: float
) -> list[Curve]:
    """Maximal intervals where eq. 2 is below v_sl; intervals closer than merge_gap [m] join
    (an S-curve is one curve)."""
    slow = v_pointwise < np.asarray(v_sl) - 1e-9
    if not slow.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], slow.astype(int), [0]])))
    spans = [[edges[i], edges[i + 1] - 1] for i in range(0, len(edges), 2)]
    joined = [spans[0]]
    for a, b in spans[1:]:
        if s[a] - s[joined[-1][1]] < merge_gap:
            joined[-1][1] = b
        else:
            joined.append([a, b])
    curves = []
    for a, b in joined:
        v_c = float(np.min(v_pointwise[a : b + 1]))
        k_max = float(np.max(np.abs(kappa[a : b + 1])))
        curves.append(Curve(float(s[a]), float(s[b]), v_c, 1.0 / k_max))
    return curves


def constant_curve_profile(
    s: np.ndarray, v_sl: np.ndarray, kappa: np.ndarray, a_perp_max: float, merge_gap: float
) -> tuple[PiecewiseConstant, list[Curve]]:
    """The S_RA heuristic: v_max piecewise constant — v_sl, or v at the minimum radius."""
    v_sl = np.broadcast_to(np.asarray(v_sl, dtype=float), s.shape)
    v_point = speed_limit_profile(v_sl, kappa, a_perp_max)
    curves = find_curves(s, v_point, v_sl, kappa, merge_gap)
    # breakpoints: wherever v_sl changes or a curve starts/ends
    change = np.flatnonzero(np.diff(v_sl) != 0) + 1
    pts = sorted({float(s[0])} | {float(s[i]) for i in change})
    pts += [c.s_start for c in curves] + [c.s_end for c in curves]
    breaks = np.unique(np.asarray(pts))
    vals = v_sl[np.clip(np.searchsorted(s, breaks, side="right") - 1, 0, s.size - 1)].copy()
    for c in curves:
        inside = (breaks >= c.s_start) & (breaks < c.s_end)
        vals[inside] = np.minimum(vals[inside], c.v_curve)
    return PiecewiseConstant(breaks, vals), curves


def dynamic_limit_exceeded(
    s: np.ndarray,
    v: np.ndarray,
    s_pred: np.ndarray,
    v_pred: np.ndarray,
    s_plus: np.ndarray,
    tol: float,
) -> np.ndarray:
    """Eq. 4 check (K, G): True where s ≥ s_pred(t) − s⁺(t) and v > v_pred(t) + tol.

    s, v: (K, G) candidates; s_pred, v_pred, s_plus: (G,) of one lead vehicle.
    """
    behind_zone = s >= (s_pred - s_plus)[None, :]
    return behind_zone & (v > v_pred[None, :] + tol)
