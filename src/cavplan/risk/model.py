"""Risk model: set-based safety plus probabilistic perception (paper eqs. 5-8, MATH.md §4).

For each candidate and each relevant or virtual object i with Gaussian prediction μ_i(t), σ_i(t)
along the target lane, the probability that the object is inside the ego's safety interval
[s(t) − s⁻(t), s(t) + s⁺(t)] is the normal mass (corrected eq. 7)

    p̃̃_i(t) = Φ((s + s⁺ − μ_i)/σ_i) − Φ((s − s⁻ − μ_i)/σ_i),

maximised over the passageway [t_PNR, t_PGA] (eq. 8a). The virtual object at the end of sight
stands for the whole unobserved lane behind it, so its probability is P(front ≥ s − s⁻), the mass
of the interval (−∞, front]. The p̃ are combined over objects by the iteration
p_{i+1} = p_i + (1 − p_i) p̃_{i+1} (eq. 8b-c) and blended with the perception reliability
p_risk = (1 − p_rel) + p_rel · p_N (eq. 8d). Candidates without a passageway have p_risk = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from cavplan.safety.safe_distance import safe_distance


@dataclass(frozen=True)
class ObjectPredictions:
    """N_o predicted objects on the grid (G,), in ego-path coordinates along the target lane.

    mu, sigma, v: (N_o, G) mean position [m], its standard deviation [m] and the mean speed [m/s];
    length: (N_o,) vehicle lengths [m]; ids: labels for diagnostics (virtual ones start with
    "virtual"). hidden: (N_o,) True for the virtual object at the end of sight, which stands for
    the whole unobserved part of the lane: μ is the front of that region (the foremost place a
    hidden vehicle can be), every position behind it may be occupied.
    """

    mu: np.ndarray
    sigma: np.ndarray
    v: np.ndarray
    length: np.ndarray
    ids: tuple[str, ...]
    hidden: np.ndarray | None = None

    def hidden_mask(self) -> np.ndarray:
        if self.hidden is None:
            return np.zeros(self.count, dtype=bool)
        return np.asarray(self.hidden, dtype=bool)

    @property
    def count(self) -> int:
        return int(self.mu.shape[0])


@dataclass(frozen=True)
class SafetyGaps:
    """Parameters of s⁺ (ego follows the object) and s⁻ (the object follows the ego)."""

    ego_reaction: float
    ego_brake: float
    other_reaction: float
    other_brake_follow: float
    other_brake_lead: float
    ego_length: float


def normal_mass(lo: np.ndarray, hi: np.ndarray, mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """P(lo ≤ X ≤ hi) for X ~ N(μ, σ²) — the corrected eq. 7 (Φ, not erf, and hi before lo)."""
    return ndtr((hi - mu) / sigma) - ndtr((lo - mu) / sigma)


def combine_objects(p_tilde: np.ndarray) -> np.ndarray:
    """Eq. 8b-c over the last axis: p_0 = p̃_0, p_{i+1} = p_i + (1 − p_i) p̃_{i+1}."""
    if p_tilde.shape[-1] == 0:
        return np.zeros(p_tilde.shape[:-1])
    return 1.0 - np.prod(1.0 - p_tilde, axis=-1)


def blend_reliability(p_n: np.ndarray, p_rel: float) -> np.ndarray:
    """Eq. 8d: p_risk = (1 − p_rel) + p_rel · p_N."""
    return (1.0 - p_rel) + p_rel * p_n


def safety_interval(
    v_ego: np.ndarray, v_obj: np.ndarray, obj_length: np.ndarray, gaps: SafetyGaps
) -> tuple[np.ndarray, np.ndarray]:
    """(s⁻, s⁺) [m] between reference points: Δ_safe of both orders plus half lengths."""
    half = 0.5 * (gaps.ego_length + obj_length)
    s_plus = (
        safe_distance(v_ego, v_obj, gaps.ego_reaction, gaps.ego_brake, gaps.other_brake_lead) + half
    )
    s_minus = (
        safe_distance(v_obj, v_ego, gaps.other_reaction, gaps.other_brake_follow, gaps.ego_brake)
        + half
    )
    return s_minus, s_plus


def object_risk(
    s: np.ndarray,
    v: np.ndarray,
    window: np.ndarray,
    objects: ObjectPredictions,
    gaps: SafetyGaps,
) -> np.ndarray:
    """p̃_i (K, N_o): max over the passageway window (K, G) of the normal mass (eqs. 7, 8a)."""
    k = s.shape[0]
    out = np.zeros((k, objects.count))
    rows = np.flatnonzero(window.any(axis=1))
    if rows.size == 0 or objects.count == 0:
        return out
    # compact the window: only grid points inside some passageway
    cols = np.flatnonzero(window[rows].any(axis=0))
    ss = s[np.ix_(rows, cols)][:, :, None]
    vv = v[np.ix_(rows, cols)][:, :, None]
    mask = window[np.ix_(rows, cols)][:, :, None]
    mu = objects.mu[:, cols].T[None]
    sig = objects.sigma[:, cols].T[None]
    vo = objects.v[:, cols].T[None]
    s_minus, s_plus = safety_interval(vv, vo, objects.length[None, None, :], gaps)
    mass = normal_mass(ss - s_minus, ss + s_plus, mu, sig)
    # the unobserved region (−∞, X], X ~ N(μ, σ²) meets [lo, hi] iff X ≥ lo
    hidden = objects.hidden_mask()[None, None, :]
    mass = np.where(hidden, ndtr((mu - (ss - s_minus)) / sig), mass)
    out[rows] = np.where(mask, mass, 0.0).max(axis=1)
    return out


def evaluate_risk(
    s: np.ndarray,
    v: np.ndarray,
    window: np.ndarray,
    objects: ObjectPredictions,
    gaps: SafetyGaps,
    p_rel: float,
) -> tuple[np.ndarray, np.ndarray]:
    """p_risk (K,) and p̃ (K, N_o); candidates with an empty window get exactly 0 (set-based)."""
    p_tilde = object_risk(s, v, window, objects, gaps)
    p_n = combine_objects(p_tilde)
    has_window = window.any(axis=1)
    p = np.where(has_window, blend_reliability(p_n, p_rel), 0.0)
    return np.clip(p, 0.0, 1.0), p_tilde
