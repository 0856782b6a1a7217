"""Compiled risk kernel: the same p̃_i as `model.object_risk`, fused into one loop (numba).

The numpy version materialises (K, W, N_o) arrays for the safe distances and the normal masses;
at 1,000 candidates that dominates a planning cycle (see `cavplan bench`). This kernel walks each
candidate's passageway once, computes s⁻, s⁺ (docs/design.md §3) and the enveloped normal mass
(corrected eq. 7 under the σ rule of `cavplan.risk.model`) in registers, and skips the two Φ
evaluations where the mass is below 1e-16.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cavplan.risk.model import SIGMA_FLOOR
from cavplan.safety.kernel import safe_distance_scalar

_SQRT1_2 = 1.0 / math.sqrt(2.0)
_Z_CUT = 8.3  # Φ(−8.3) ≈ 5e-17


@numba.njit(cache=True, nogil=True, inline="always")
def _envelope_mass(a, b, sg, floor):  # pragma: no cover - compiled
    """max over σ' ∈ [floor, max(σ, floor)] of Φ((b)/σ') − Φ((a)/σ'), a ≤ b the interval's ends
    relative to μ (b may be ∞): `model.envelope_mass` for one point (the σ rule)."""
    if a != a or b != b:
        return 1.0  # not a number: no evidence of a free lane
    if sg != sg:
        sg = math.inf  # an unknown σ
    if b < 0.0:  # μ above the interval: reflect it
        a, b = -b, -a
    if not b > a:
        return 0.0
    s_hi = max(sg, floor)
    if a <= 0.0:
        s = floor  # μ inside: the mass falls with σ'
    elif math.isinf(b):
        s = s_hi  # the mass of [a, ∞) grows with σ'
    else:
        r = (b - a) / a
        star = math.sqrt((b - a) / (2.0 * math.log1p(r))) * math.sqrt(b + a) if r > 0.0 else a
        s = min(max(star, floor), s_hi)
    zb = math.inf if math.isinf(b) else b / s  # b = ∞ over σ = ∞
    if a > 0.0:  # upper tails: Φ(−a/s) − Φ(−b/s)
        return 0.5 * (math.erfc(a / s * _SQRT1_2) - math.erfc(zb * _SQRT1_2))
    return 0.5 * (math.erfc(-zb * _SQRT1_2) - math.erfc(-a / s * _SQRT1_2))


@numba.njit(cache=True, nogil=True, inline="always")
def _max_mass(s, v, k, i, t0, t1, stride, mu, sigma, v_obj, v_slow, extent, half, params):
    """max over t = t0, t0 + stride, … ≤ t1 of the enveloped normal mass of object i for
    candidate k (the region [X − extent, X] meets [s − s⁻, s + s⁺] iff X ∈ [lo, hi + extent])."""
    d_e, a_e, d_o, a_of, a_ol = params[0], params[1], params[2], params[3], params[4]
    k_set, floor = params[6], params[7]
    best = 0.0
    for t in range(t0, t1 + 1, stride):
        se = s[k, t]
        ve = v[k, t]
        sg = sigma[i, t]
        m = mu[i, t]
        ext = extent[i, t]
        s_minus = safe_distance_scalar(v_obj[i, t], ve, d_o, a_of, a_e) + half
        a = se - s_minus - m
        s_hi = max(sg, floor)
        if a > _Z_CUT * s_hi:
            continue  # the whole region lies behind the interval
        b = se + safe_distance_scalar(ve, v_slow[i, t], d_e, a_e, a_ol) + half + ext - m
        if k_set > 0.0:
            # set-based: the object's interval [μ − extent − kσ, μ + kσ] meets the safety
            # interval [s − s⁻, s + s⁺] (or is not a number)
            if a != a or b != b or sg != sg:
                return 1.0
            if a <= k_set * sg and b >= -k_set * sg:
                return 1.0
            continue
        if b < -_Z_CUT * s_hi:
            continue
        p = _envelope_mass(a, b, sg, floor)
        if p > best:
            best = p
    return best


@numba.njit(cache=True, nogil=True)
def object_risk_kernel(
    s, v, i_lo, i_hi, active, mu, sigma, v_obj, v_slow, extent, length, params, p_rel, p_stop
):  # pragma: no cover - compiled
    """p̃ (K, N_o) = max over t ∈ [i_lo, i_hi] of the enveloped normal mass, and p_risk (K,)
    (eq. 8).

    params = (ego_reaction, ego_brake, other_reaction, other_brake_follow, other_brake_lead,
    ego_length, set_k, sigma_floor) — set_k > 0: the set-based indicator instead of the normal
    mass. extent (N_o, G): ∞ for the unobserved region behind a virtual vehicle. With
    p_stop ≤ 1 a candidate is rejected as soon as p_risk is certain to exceed p_stop: first on
    every 4th grid point (a max over fewer points is a lower bound of p̃, and p_risk only grows
    with p̃ and with further objects), then, if that did not decide it, on all points. A
    rejected candidate's p_risk and p̃ are then lower bounds (p̃ NaN where not evaluated). Pass
    p_stop > 1 to evaluate everything exactly.
    """
    k_n = s.shape[0]
    n_o = mu.shape[0]
    l_e = params[5]
    out = np.zeros((k_n, n_o))
    p_risk = np.zeros(k_n)
    # objects in the order in which they last decided a rejection: neighbouring candidates (the
    # caller sorts them by cost) tend to fail on the same object, so the early stop comes sooner
    order = np.arange(n_o)
    for k in range(k_n):
        if not active[k]:
            continue
        decided = False
        passes = (4, 1) if p_stop <= 1.0 else (1, 1)
        for pass_no in range(2):
            stride = passes[pass_no]
            if pass_no == 1 and passes[0] == 1:
                break  # the first pass was already exact
            keep = 1.0  # Π (1 − p̃_i)
            p_risk[k] = 1.0 - p_rel
            for n in range(n_o):
                i = order[n]
                half = 0.5 * (l_e + length[i])
                best = _max_mass(
                    s, v, k, i, i_lo[k], i_hi[k], stride, mu, sigma, v_obj, v_slow, extent, half,
                    params,
                )  # fmt: skip
                out[k, i] = best
                keep *= 1.0 - best
                p_risk[k] = (1.0 - p_rel) + p_rel * (1.0 - keep)
                if p_risk[k] > p_stop:
                    for m in range(n + 1, n_o):
                        out[k, order[m]] = np.nan
                    for m in range(n, 0, -1):  # move the deciding object to the front
                        order[m] = order[m - 1]
                    order[0] = i
                    decided = True
                    break
            if decided:
                break
    return out, p_risk


def _params(gaps, set_k: float = 0.0, sigma_floor: float = SIGMA_FLOOR) -> np.ndarray:
    return np.array(
        [
            gaps.ego_reaction,
            gaps.ego_brake,
            gaps.other_reaction,
            gaps.other_brake_follow,
            gaps.other_brake_lead,
            gaps.ego_length,
            set_k,
            sigma_floor,
        ]
    )


def _call(s, v, passage, objects, gaps, p_rel, p_stop, set_k=0.0, sigma_floor=SIGMA_FLOOR):
    return object_risk_kernel(
        np.ascontiguousarray(s, dtype=np.float64),
        np.ascontiguousarray(v, dtype=np.float64),
        passage.i_pnr.astype(np.int64),
        passage.i_pga.astype(np.int64),
        passage.leaves_stop_set.astype(np.bool_),
        np.ascontiguousarray(objects.mu, dtype=np.float64),
        np.ascontiguousarray(objects.sigma, dtype=np.float64),
        np.ascontiguousarray(objects.v, dtype=np.float64),
        np.ascontiguousarray(objects.v_slow_array(), dtype=np.float64),
        np.ascontiguousarray(objects.extent_array(), dtype=np.float64),
        np.ascontiguousarray(objects.length, dtype=np.float64),
        _params(gaps, set_k, sigma_floor),
        float(p_rel),
        float(p_stop),
    )


def object_risk_fast(s, v, passage, objects, gaps, sigma_floor: float = SIGMA_FLOOR) -> np.ndarray:
    """Drop-in for `model.object_risk` taking a `Passageway` instead of the window mask."""
    if objects.count == 0:
        return np.zeros((s.shape[0], 0))
    return _call(s, v, passage, objects, gaps, 1.0, 2.0, sigma_floor=sigma_floor)[0]


def risk_fast(
    s, v, passage, objects, gaps, p_rel: float, p_stop: float = 2.0, set_k=0.0,
    sigma_floor: float = SIGMA_FLOOR,
):  # fmt: skip
    """(p_risk (K,), p̃ (K, N_o)): eq. 8 with the early stop described in the kernel.

    Candidates without a passageway get exactly 0 (the set-based guarantee). ``set_k`` > 0:
    the set-based baseline — p̃ = 1 where the ±set_k·σ interval meets the safety interval,
    else 0 (pass p_rel = 1 for a purely set-based p_risk).
    """
    if objects.count == 0:
        p = np.where(passage.leaves_stop_set, 1.0 - p_rel, 0.0)
        return p, np.zeros((s.shape[0], 0))
    p_t, p = _call(s, v, passage, objects, gaps, p_rel, p_stop, set_k, sigma_floor)
    return np.clip(p, 0.0, 1.0), p_t
