"""Risk model: set-based safety plus probabilistic perception (paper eqs. 5-8, docs/design.md §4).

For each candidate and each relevant or virtual object i with Gaussian prediction μ_i(t), σ_i(t)
along the target lane, the probability that the object is inside the ego's safety interval
[s(t) − s⁻(t), s(t) + s⁺(t)] is the normal mass (corrected eq. 7)

    p̃̃_i(t) = Φ((s + s⁺ − μ_i)/σ_i) − Φ((s − s⁻ − μ_i)/σ_i),

maximised over the passageway [t_PNR, t_PGA] (eq. 8a). The virtual object at the end of sight
stands for the whole unobserved lane behind it, so its probability is P(front ≥ s − s⁻), the mass
of the interval (−∞, front]. An object may stand for a stretch of lane of length ``extent``
behind its front μ (a worst-case occupant of a corrupt object, a redundant pair): it meets the
safety interval iff its front lies in [s − s⁻, s + s⁺ + extent]; the virtual object is the
extent ∞.

Uncertainty never lowers the risk (the σ rule). The normal mass of an interval that contains μ
shrinks as σ grows: a very uncertain car would look like no car. So the p̃ of an object is the
envelope over the spreads it may have, the largest mass any σ' ∈ [σ_floor, max(σ, σ_floor)]
gives (σ_floor = ``RiskParams.sigma_min``): non-decreasing in σ by construction, equal to the
mass itself wherever that already grows with σ (μ outside the interval, σ below the maximiser
σ*² = (b² − a²) / (2 ln(b/a)) of the distances a < b of the interval's ends from μ), and the
mass at σ_floor (≈ 1) for μ inside. An object of unknown σ (∞) has the largest mass any σ gives.
The p̃ are combined over objects by the iteration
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
    hidden vehicle can be), every position behind it may be occupied. extent: (N_o, G) [m] the
    stretch of lane behind μ the object may occupy (0: a vehicle; a worst-case occupant or a
    redundant pair: more; hidden ones: ∞). v_slow: (N_o, G) [m/s] the lowest speed it may have,
    used where the ego follows it (s⁺); v (the highest) where it follows the ego (s⁻). worst:
    (N_o,) True for a worst-case occupant (an object with a corrupt field): the merge options
    are not timed to it.
    """

    mu: np.ndarray
    sigma: np.ndarray
    v: np.ndarray
    length: np.ndarray
    ids: tuple[str, ...]
    hidden: np.ndarray | None = None
    extent: np.ndarray | None = None
    v_slow: np.ndarray | None = None
    worst: np.ndarray | None = None

    def hidden_mask(self) -> np.ndarray:
        if self.hidden is None:
            return np.zeros(self.count, dtype=bool)
        return np.asarray(self.hidden, dtype=bool)

    def worst_mask(self) -> np.ndarray:
        if self.worst is None:
            return np.zeros(self.count, dtype=bool)
        return np.asarray(self.worst, dtype=bool)

    def extent_array(self) -> np.ndarray:
        """(N_o, G) extent [m], ∞ for the hidden objects."""
        ext = np.zeros(self.mu.shape) if self.extent is None else np.asarray(self.extent, float)
        return np.where(self.hidden_mask()[:, None], np.inf, ext)

    def v_slow_array(self) -> np.ndarray:
        return np.asarray(self.v if self.v_slow is None else self.v_slow, dtype=float)

    def select(self, keep: np.ndarray) -> ObjectPredictions:
        """The objects where the mask ``keep`` (N_o,) is True."""
        keep = np.asarray(keep, dtype=bool)

        def rows(a):
            return None if a is None else np.asarray(a)[keep]

        return ObjectPredictions(
            mu=self.mu[keep], sigma=self.sigma[keep], v=self.v[keep], length=self.length[keep],
            ids=tuple(i for i, k in zip(self.ids, keep, strict=True) if k),
            hidden=rows(self.hidden), extent=rows(self.extent), v_slow=rows(self.v_slow),
            worst=rows(self.worst),
        )  # fmt: skip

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


SIGMA_FLOOR = 0.1  # [m] default σ_floor of the envelope (= RiskParams.sigma_min)


def normal_mass(lo: np.ndarray, hi: np.ndarray, mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """P(lo ≤ X ≤ hi) for X ~ N(μ, σ²) — the corrected eq. 7 (Φ, not erf, and hi before lo)."""
    return ndtr((hi - mu) / sigma) - ndtr((lo - mu) / sigma)


def envelope_sigma(a: np.ndarray, b: np.ndarray, sigma, sigma_floor: float) -> np.ndarray:
    """The σ' ∈ [σ_floor, max(σ, σ_floor)] that maximises Φ(b/σ') − Φ(a/σ') for 0 ≤ a ≤ b
    (the ends of the interval relative to μ, mirrored so that μ is at or below it; b may be ∞):
    σ_floor if a ≤ 0 (μ inside: the mass falls with σ'), else σ* = √((b² − a²)/(2 ln(b/a)))
    clipped to the range (∞ for b = ∞: the mass grows with σ')."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    s_hi = np.maximum(sigma, sigma_floor)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r = (b - a) / a
        star = np.sqrt((b - a) / (2.0 * np.log1p(r))) * np.sqrt(b + a)
        star = np.where(r > 0, star, a)  # the limit b → a
    star = np.where(np.isinf(b), np.inf, star)
    star = np.where(a <= 0, 0.0, star)
    return np.clip(star, sigma_floor, s_hi)


def envelope_mass(
    lo: np.ndarray, hi: np.ndarray, mu: np.ndarray, sigma, sigma_floor: float = SIGMA_FLOOR
) -> np.ndarray:
    """max over σ' ∈ [σ_floor, max(σ, σ_floor)] of P(lo ≤ X ≤ hi), X ~ N(μ, σ'²): the corrected
    eq. 7 under the σ rule (module docstring); hi may be ∞, σ may be ∞."""
    lo, hi, mu = np.broadcast_arrays(*(np.asarray(x, float) for x in (lo, hi, mu)))
    sigma = np.where(np.isnan(sigma), np.inf, sigma)  # an unknown σ
    with np.errstate(invalid="ignore"):
        a, b = lo - mu, hi - mu
    mirror = b < 0  # μ above the interval: reflect it
    a, b = np.where(mirror, -b, a), np.where(mirror, -a, b)
    s = envelope_sigma(a, b, sigma, sigma_floor)
    with np.errstate(invalid="ignore", divide="ignore"):
        zb = np.where(np.isinf(b), np.inf, b / s)  # b = ∞ (a region behind μ) over σ = ∞
        za = a / s
        # upper tails where a > 0 (precision), else the plain difference
        p = np.where(a > 0, ndtr(-za) - ndtr(-zb), ndtr(zb) - ndtr(za))
    p = np.where(b > a, np.clip(p, 0.0, 1.0), 0.0)
    # anything not a number (a NaN mean or interval end) is no evidence of a free lane
    return np.where(np.isnan(a) | np.isnan(b) | np.isnan(p), 1.0, p)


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
    sigma_floor: float = SIGMA_FLOOR,
) -> np.ndarray:
    """p̃_i (K, N_o): max over the passageway window (K, G) of the enveloped normal mass (eqs. 7,
    8a, the σ rule of the module docstring)."""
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
    vs = objects.v_slow_array()[:, cols].T[None]
    ext = objects.extent_array()[:, cols].T[None]
    s_minus = safety_interval(vv, vo, objects.length[None, None, :], gaps)[0]
    s_plus = safety_interval(vv, vs, objects.length[None, None, :], gaps)[1]
    # the region [X − extent, X], X ~ N(μ, σ²), meets [lo, hi] iff lo ≤ X ≤ hi + extent (the
    # unobserved region (−∞, X]: extent ∞)
    mass = envelope_mass(ss - s_minus, ss + s_plus + ext, mu, sig, sigma_floor)
    out[rows] = np.where(mask, mass, 0.0).max(axis=1)
    return out


def evaluate_risk(
    s: np.ndarray,
    v: np.ndarray,
    window: np.ndarray,
    objects: ObjectPredictions,
    gaps: SafetyGaps,
    p_rel: float,
    sigma_floor: float = SIGMA_FLOOR,
) -> tuple[np.ndarray, np.ndarray]:
    """p_risk (K,) and p̃ (K, N_o); candidates with an empty window get exactly 0 (set-based)."""
    p_tilde = object_risk(s, v, window, objects, gaps, sigma_floor)
    p_n = combine_objects(p_tilde)
    has_window = window.any(axis=1)
    p = np.where(has_window, blend_reliability(p_n, p_rel), 0.0)
    return np.clip(p, 0.0, 1.0), p_tilde
