"""Compiled evaluation of candidates on the grid (numba), the planner's hot path.

`evaluate_grid` is the closed-form solution of eq. 9 (docs/design.md §1) evaluated at every grid
time of every candidate, one fused loop instead of ~40 numpy temporaries; it is what `cavplan
bench` calls the floor. `check_grid` then walks the same arrays once for the constraints of
eq. 11 and the PNR/PGA of the stop set (docs/design.md §3). Both produce exactly what the numpy
reference functions in `candidates.py`, `planning/constraints.py` and `safety/iss.py` produce
(tested).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cavplan.safety.kernel import safe_distance_scalar

# reason codes of check_grid, in the order in which they name a rejection
OK, A_BOUNDS, V_NEGATIVE, V_MAX, V_MAX_DYNAMIC, NO_PGA = 0, 1, 2, 3, 4, 5
REASONS = ("", "a_bounds", "v_negative", "v_max", "v_max_dynamic", "no_pga")


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _eval_row_poly(starts, t_start, r, t, k, s, v, a, j):  # pragma: no cover - compiled
    """Row k for w_t = 1: u is the quadratic r0 + r1τ + r2τ², s the minimum-jerk quintic."""
    n_seg = t_start.shape[1]
    i = 0
    for g in range(t.shape[0]):
        tg = t[g]
        while i + 1 < n_seg and tg > t_start[k, i + 1]:
            i += 1
        tau = tg - t_start[k, i]
        s0 = starts[k, i, 0]
        v0 = starts[k, i, 1]
        a0 = starts[k, i, 2]
        r0 = r[k, i, 0]
        r1 = r[k, i, 1]
        r2 = r[k, i, 2]
        j[k, g] = r0 + tau * (r1 + tau * r2)
        a[k, g] = a0 + tau * (r0 + tau * (r1 / 2.0 + tau * r2 / 3.0))
        v[k, g] = v0 + tau * (a0 + tau * (r0 / 2.0 + tau * (r1 / 6.0 + tau * r2 / 12.0)))
        s[k, g] = s0 + tau * (
            v0 + tau * (a0 / 2.0 + tau * (r0 / 6.0 + tau * (r1 / 24.0 + tau * r2 / 60.0)))
        )


@numba.njit(cache=True, nogil=True, fastmath=True)
def _evaluate_poly(starts, t_start, r, t, s, v, a, j):  # pragma: no cover - compiled
    for k in range(t_start.shape[0]):
        _eval_row_poly(starts, t_start, r, t, k, s, v, a, j)


@numba.njit(cache=True, nogil=True, fastmath=True)
def _evaluate_log(starts, t_start, r, t, w_t, s, v, a, j):  # pragma: no cover - compiled
    """General w_t: the polynomial part plus R times the log antiderivatives (docs/design.md §1)."""
    _evaluate_poly(starts, t_start, r, t, s, v, a, j)
    k_n, n_seg = t_start.shape
    g_n = t.shape[0]
    for k in range(k_n):
        i = 0
        for g in range(g_n):
            tg = t[g]
            while i + 1 < n_seg and tg > t_start[k, i + 1]:
                i += 1
            big_r = r[k, i, 3]
            if big_r == 0.0:
                continue
            tau = tg - t_start[k, i]
            x = tau / w_t
            lg = math.log1p(x)
            if abs(x) < 1e-3:
                f2 = w_t * (x * x / 2.0 - x**3 / 6.0 + x**4 / 12.0)
                f3 = w_t * w_t * (x**3 / 6.0 - x**4 / 24.0 + x**5 / 60.0)
            else:
                f2 = w_t * ((1.0 + x) * lg - x)
                f3 = w_t * w_t * (0.5 * (1.0 + x) ** 2 * lg - 0.75 * x * x - 0.5 * x)
            a[k, g] += big_r * lg
            v[k, g] += big_r * f2
            s[k, g] += big_r * f3
            j[k, g] += big_r / (tau + w_t)


def evaluate_grid(starts, t_start, r, t, w_t, s, v, a, j) -> None:
    """Fill s, v, a, j (K, G) from segment starts (K, S, 3), start times (K, S) and the
    coefficients r (K, S, 4) = (r0, r1, r2, R) of u = r0 + r1τ + r2τ² + R/(τ + w_t)."""
    if w_t == 1.0:
        _evaluate_poly(starts, t_start, r, t, s, v, a, j)
    else:
        _evaluate_log(starts, t_start, r, t, float(w_t), s, v, a, j)


def check_grid(s, v, a, t, lim, vmax_breaks, vmax_values, stop, lead_mu, lead_v, lead_half, gap):
    """Reason code (K,) and PNR/PGA (K,) of every candidate in one pass (see `_check_grid`)."""
    has_stop = not (np.isnan(stop[0]) or np.isnan(stop[1]))
    stop = np.where(np.isnan(stop), 0.0, stop)
    out = _check_grid(
        s, v, a, t, lim, vmax_breaks, vmax_values, has_stop, stop, lead_mu, lead_v, lead_half,
        gap,
    )  # fmt: skip
    return _unpack(out)


@numba.njit(cache=True, nogil=True, inline="always")
def _check_row(
    s,
    v,
    a,
    k,
    slack,
    a_lo,
    a_hi,
    v_neg_tol,
    v_tol,
    vmax_breaks,
    vmax_values,
    has_stop,
    stop,
    lead_mu,
    lead_v,
    lead_half,
    gap,
    out,
):  # pragma: no cover - compiled
    """Checks of row k; writes (reason, leaves, reaches, i_pnr, i_pga) into out[k]."""
    g_n = s.shape[1]
    s_stop, s_pga, delta, a_brake = stop[0], stop[1], stop[2], stop[3]
    n_lead = lead_mu.shape[0]
    n_br = vmax_breaks.shape[0]
    bad_a = False  # a NaN anywhere fails every comparison below: count it as a_bounds
    bad_vn = False
    bad_vm = False
    bad_dyn = False
    first_out = -1
    first_pga = -1
    b = 0
    for g in range(g_n):
        ss = s[k, g]
        vv = v[k, g]
        aa = a[k, g]
        if not (a_lo <= aa <= a_hi) or ss != ss or vv != vv:
            bad_a = True  # the first reason in order: the rest of the row cannot change it
            break
        if vv < -v_neg_tol:
            bad_vn = True
        # static limit: piecewise constant; s grows along a candidate, so b mostly moves on
        while b + 1 < n_br and ss >= vmax_breaks[b + 1]:
            b += 1
        while b > 0 and ss < vmax_breaks[b]:
            b -= 1
        if vv > vmax_values[b] + slack[g]:
            bad_vm = True
        for li in range(n_lead):
            vl = lead_v[li, g]
            s_plus = safe_distance_scalar(vv, vl, gap[0], gap[1], gap[2]) + lead_half[li] + gap[3]
            if ss >= lead_mu[li, g] - s_plus and vv > vl + v_tol:
                bad_dyn = True
            if ss > lead_mu[li, g] - lead_half[li]:
                bad_dyn = True
        if has_stop:
            vp = max(vv, 0.0)
            if first_out < 0 and ss + vp * delta + vp * vp / (2.0 * a_brake) > s_stop:
                first_out = g
            if first_pga < 0 and ss >= s_pga - 1e-6:
                first_pga = g
    leaves = False
    reaches = False
    i_pnr = 0
    i_pga = g_n - 1
    if has_stop:
        # it leaves the ISS only if its end state cannot stop before the line either
        ve = max(v[k, g_n - 1], 0.0)
        end_out = s[k, g_n - 1] + ve * delta + ve * ve / (2.0 * a_brake) > s_stop
        leaves = first_out >= 0 and end_out
        reaches = first_pga >= 0
        i_pnr = max(first_out - 1, 0)
        if first_pga >= 0:
            i_pga = first_pga
    code = 0
    if bad_a:
        code = 1
    elif bad_vn:
        code = 2
    elif bad_vm:
        code = 3
    elif bad_dyn:
        code = 4
    elif leaves and not reaches:
        code = 5
    out[k, 0] = code
    out[k, 1] = leaves
    out[k, 2] = reaches
    out[k, 3] = i_pnr
    out[k, 4] = i_pga


@numba.njit(cache=True, nogil=True)
def _slack(t, v_tol, v0_excess, t_grace):  # pragma: no cover - compiled
    """v tolerance plus the grace ramp (constraints.speed_grace), per grid time."""
    out = np.empty(t.shape[0])
    for g in range(t.shape[0]):
        tau = min(max(t[g] / t_grace, 0.0), 1.0)
        out[g] = v_tol + v0_excess * (1.0 - tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau))
    return out


@numba.njit(cache=True, nogil=True)
def _check_setup(lim, t, k_n):  # pragma: no cover - compiled
    """Unpack lim = (a_min, a_max, a_tol, v_tol, v0_excess, t_grace, v_neg_tol): the per-time
    speed slack, the acceleration bounds with tolerance, and the (K, 5) result array."""
    a_min, a_max, a_tol, v_tol, v0_excess, t_grace, v_neg_tol = lim
    slack = _slack(t, v_tol, v0_excess, t_grace)
    out = np.zeros((k_n, 5), dtype=np.int64)
    return slack, a_min - a_tol, a_max + a_tol, v_neg_tol, v_tol, out


@numba.njit(cache=True, nogil=True)
def _check_grid(
    s,
    v,
    a,
    t,
    lim,
    vmax_breaks,
    vmax_values,
    has_stop,
    stop,
    lead_mu,
    lead_v,
    lead_half,
    gap,
):  # pragma: no cover - compiled
    """Reason code, leaves, reaches, i_pnr, i_pga of every candidate: (K, 5) int64.

    PNR/PGA are diagnostics only for a candidate rejected for its acceleration (its row stops
    there). lim = (a_min, a_max, a_tol, v_tol, v0_excess, t_grace, v_neg_tol);
    stop = (s_stop, s_pga, delta, a_brake), used only if has_stop;
    leaders: predicted position and speed (L, G), half the summed lengths (L,); gap = (δ, |a_ego|,
    |a_lead|) of s⁺(t) = Δ_safe(v_ego(t), v_pred(t)) + half, so eq. 4 reads: where
    s ≥ s_pred − s⁺ the speed must not exceed v_pred; the bumpers never touch.
    A candidate leaves the stop set if its final state cannot stop before s_stop (one that stops
    before the line, or could still, is its own fail-safe continuation).
    """
    slack, a_lo, a_hi, v_neg_tol, v_tol, out = _check_setup(lim, t, s.shape[0])
    for k in range(s.shape[0]):
        _check_row(
            s, v, a, k, slack, a_lo, a_hi, v_neg_tol, v_tol, vmax_breaks, vmax_values, has_stop,
            stop, lead_mu, lead_v, lead_half, gap, out,
        )  # fmt: skip
    return out


@numba.njit(cache=True, nogil=True, fastmath=True)
def _evaluate_check_poly(
    starts,
    t_start,
    r,
    t,
    s,
    v,
    a,
    j,
    lim,
    vmax_breaks,
    vmax_values,
    has_stop,
    stop,
    lead_mu,
    lead_v,
    lead_half,
    gap,
):  # pragma: no cover - compiled
    """_evaluate_poly and _check_grid fused row by row (the row is still in cache).

    Compiled with fastmath: its inputs are finite by construction (the planner validates x₀,
    `options._group` drops non-finite targets, segment durations are ≥ min_segment_time, or ≥ one
    grid step for the free stops at the yield line), so the
    NaN test of `_check_row` is moot here; `check_grid` keeps it for arbitrary arrays.
    """
    slack, a_lo, a_hi, v_neg_tol, v_tol, out = _check_setup(lim, t, s.shape[0])
    for k in range(s.shape[0]):
        _eval_row_poly(starts, t_start, r, t, k, s, v, a, j)
        _check_row(
            s, v, a, k, slack, a_lo, a_hi, v_neg_tol, v_tol, vmax_breaks, vmax_values, has_stop,
            stop, lead_mu, lead_v, lead_half, gap, out,
        )  # fmt: skip
    return out


def _unpack(out):
    return (
        out[:, 0].astype(np.int8),
        out[:, 1].astype(bool),
        out[:, 2].astype(bool),
        out[:, 3].copy(),
        out[:, 4].copy(),
    )


def evaluate_and_check(starts, t_start, r, t, s, v, a, j, lim, vmax_breaks, vmax_values, stop,
                       lead_mu, lead_v, lead_half, gap):  # fmt: skip
    """w_t = 1: fill s, v, a, j like `evaluate_grid` and return what `check_grid` returns."""
    has_stop = not (np.isnan(stop[0]) or np.isnan(stop[1]))
    stop = np.where(np.isnan(stop), 0.0, stop)
    out = _evaluate_check_poly(
        starts, t_start, r, t, s, v, a, j, lim, vmax_breaks, vmax_values, has_stop, stop,
        lead_mu, lead_v, lead_half, gap,
    )  # fmt: skip
    return _unpack(out)
