"""Compiled risk kernel: the same p̃_i as `model.object_risk`, fused into one loop (numba).

The numpy version materialises (K, W, N_o) arrays for the safe distances and the normal masses;
at 1,000 candidates that dominates a planning cycle (see `cavplan bench`). This kernel walks each
candidate's passageway once, computes s⁻, s⁺ (MATH.md §3) and the normal mass (corrected eq. 7)
in registers, and skips the two Φ evaluations where the mass is below 1e-16.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cavplan.safety.kernel import safe_distance_scalar

_SQRT1_2 = 1.0 / math.sqrt(2.0)
_Z_CUT = 8.3  # Φ(−8.3) ≈ 5e-17


@numba.njit(cache=True, nogil=True, inline="always")
def _max_mass(s, v, k, i, t0, t1, stride, mu, sigma, v_obj, half, hidden_i, params):
    """max over t = t0, t0 + stride, … ≤ t1 of the normal mass of object i for candidate k."""
    d_e, a_e, d_o, a_of, a_ol = params[0], params[1], params[2], params[3], params[4]
    k_set = params[6]
    best = 0.0
    for t in range(t0, t1 + 1, stride):
        se = s[k, t]
        ve = v[k, t]
        vo = v_obj[i, t]
        sg = sigma[i, t]
        m = mu[i, t]
        s_minus = safe_distance_scalar(vo, ve, d_o, a_of, a_e) + half
        z_lo = (se - s_minus - m) / sg
        if z_lo > _Z_CUT:
            continue
        if k_set > 0.0:
            # set-based: the object's interval [μ − kσ, μ + kσ] (hidden: (−∞, μ + kσ]) meets
            # the safety interval [s − s⁻, s + s⁺]
            if z_lo <= k_set and (
                hidden_i
                or (se + safe_distance_scalar(ve, vo, d_e, a_e, a_ol) + half - m) / sg >= -k_set
            ):
                return 1.0
            continue
        if hidden_i:
            # unobserved region (−∞, X]: it meets the safety interval iff X ≥ lo
            p = 0.5 * math.erfc(z_lo * _SQRT1_2)
        else:
            s_plus = safe_distance_scalar(ve, vo, d_e, a_e, a_ol) + half
            z_hi = (se + s_plus - m) / sg
            if z_hi < -_Z_CUT:
                continue
            p = 0.5 * (math.erfc(-z_hi * _SQRT1_2) - math.erfc(-z_lo * _SQRT1_2))
        if p > best:
            best = p
    return best


@numba.njit(cache=True, nogil=True)
def object_risk_kernel(
    s, v, i_lo, i_hi, active, mu, sigma, v_obj, length, hidden, params, p_rel, p_stop
):  # pragma: no cover - compiled
    """p̃ (K, N_o) = max over t ∈ [i_lo, i_hi] of the normal mass, and p_risk (K,) (eq. 8).

    params = (ego_reaction, ego_brake, other_reaction, other_brake_follow, other_brake_lead,
    ego_length, set_k) — set_k > 0: the set-based indicator instead of the normal mass. With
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
                    s, v, k, i, i_lo[k], i_hi[k], stride, mu, sigma, v_obj, half, hidden[i], params
                )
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


def _params(gaps, set_k: float = 0.0) -> np.ndarray:
    return np.array(
        [
            gaps.ego_reaction,
            gaps.ego_brake,
            gaps.other_reaction,
            gaps.other_brake_follow,
            gaps.other_brake_lead,
            gaps.ego_length,
            set_k,
        ]
    )


def _call(s, v, passage, objects, gaps, p_rel, p_stop, set_k=0.0):
    return object_risk_kernel(
        np.ascontiguousarray(s, dtype=np.float64),
        np.ascontiguousarray(v, dtype=np.float64),
        passage.i_pnr.astype(np.int64),
        passage.i_pga.astype(np.int64),
        passage.leaves_stop_set.astype(np.bool_),
        np.ascontiguousarray(objects.mu, dtype=np.float64),
        np.ascontiguousarray(objects.sigma, dtype=np.float64),
        np.ascontiguousarray(objects.v, dtype=np.float64),
        np.ascontiguousarray(objects.length, dtype=np.float64),
        objects.hidden_mask(),
        _params(gaps, set_k),
        float(p_rel),
        float(p_stop),
    )


def object_risk_fast(s, v, passage, objects, gaps) -> np.ndarray:
    """Drop-in for `model.object_risk` taking a `Passageway` instead of the window mask."""
    if objects.count == 0:
        return np.zeros((s.shape[0], 0))
    return _call(s, v, passage, objects, gaps, 1.0, 2.0)[0]


def risk_fast(s, v, passage, objects, gaps, p_rel: float, p_stop: float = 2.0, set_k=0.0):
    """(p_risk (K,), p̃ (K, N_o)): eq. 8 with the early stop described in the kernel.

    Candidates without a passageway get exactly 0 (the set-based guarantee). ``set_k`` > 0:
    the set-based baseline — p̃ = 1 where the ±set_k·σ interval meets the safety interval,
    else 0 (pass p_rel = 1 for a purely set-based p_risk).
    """
    if objects.count == 0:
        p = np.where(passage.leaves_stop_set, 1.0 - p_rel, 0.0)
        return p, np.zeros((s.shape[0], 0))
    p_t, p = _call(s, v, passage, objects, gaps, p_rel, p_stop, set_k)
    return np.clip(p, 0.0, 1.0), p_t
