"""Compiled per-step kernels of the simulator (numba): IDM traffic step and the vehicle's RK4.

They implement exactly the formulas of :mod:`cavplan.sim.traffic` (``accelerations`` + the
ballistic update of ``step``) and :mod:`cavplan.sim.vehicle` (``step``), whose numpy versions
stay the readable references; tests check that both agree. The physics loop calls them a few
thousand times per episode, where the numpy versions spend most of their time in call overhead.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# IDM parameter vector layout (see traffic.idm_param_vector)
A_MAX, B_COMF, T_HW, S0, DELTA, A_PHYS, V_TURN, TURN_DIST = range(8)
_MIN_TURN_DISTANCE = 0.5


@numba.njit(cache=True, nogil=True)
def idm_accelerations(s, v, v0, length, exit_s, obs_s, obs_v, obs_len, p):  # pragma: no cover
    """Accelerations [m/s²] of vehicles sorted by s, with obstacles (any order)."""
    n = s.shape[0]
    m = obs_s.shape[0]
    a = np.empty(n)
    root = 2.0 * math.sqrt(p[A_MAX] * p[B_COMF])
    for i in range(n):
        # leader: the next vehicle, or a nearer obstacle whose rear is not behind the front
        best = np.inf
        v_lead = v[i]
        l_lead = 0.0
        if i + 1 < n:
            best = s[i + 1]
            v_lead = v[i + 1]
            l_lead = length[i + 1]
        front = s[i] + 0.5 * length[i]
        for k in range(m):
            if obs_s[k] - 0.5 * obs_len[k] >= front and obs_s[k] < best:
                best = obs_s[k]
                v_lead = obs_v[k]
                l_lead = obs_len[k]
        if np.isfinite(best):
            gap = best - s[i] - 0.5 * (l_lead + length[i])
        else:
            gap = np.inf
        dv = v[i] - v_lead
        s_star = p[S0] + max(0.0, v[i] * p[T_HW] + v[i] * dv / root)
        if gap > 0.0:
            ratio = 0.0 if not np.isfinite(gap) else s_star / gap
            ai = p[A_MAX] * (1.0 - (v[i] / v0[i]) ** p[DELTA] - ratio * ratio)
        else:
            ai = -p[A_PHYS]
        ai = min(max(ai, -p[A_PHYS]), p[A_MAX])
        d_rem = exit_s[i] - s[i]
        if np.isfinite(d_rem) and d_rem <= p[TURN_DIST]:
            vt = p[V_TURN]
            if v[i] > vt:
                a_turn = -(v[i] ** 2 - vt**2) / (2.0 * max(d_rem, _MIN_TURN_DISTANCE))
            else:
                a_turn = p[A_MAX] * (1.0 - (v[i] / vt) ** p[DELTA])
            ai = min(ai, a_turn)
        a[i] = min(max(ai, -p[A_PHYS]), p[A_MAX])
    return a


@numba.njit(cache=True, nogil=True)
def idm_step(
    s, v, v0, length, exit_s, obs_s, obs_v, obs_len, p, dt, lane_length
):  # pragma: no cover
    """(s', v', keep) after dt [s] of the ballistic update; keep False = turned off / left."""
    a = idm_accelerations(s, v, v0, length, exit_s, obs_s, obs_v, obs_len, p)
    n = s.shape[0]
    s_new = np.empty(n)
    v_new = np.empty(n)
    keep = np.empty(n, dtype=np.bool_)
    for i in range(n):
        vn = v[i] + a[i] * dt
        if vn < 0.0:
            s_new[i] = s[i] - v[i] * v[i] / (2.0 * a[i])
            vn = 0.0
        else:
            s_new[i] = s[i] + v[i] * dt + 0.5 * a[i] * dt * dt
        v_new[i] = vn
        keep[i] = s_new[i] < lane_length and not (s_new[i] >= exit_s[i])
    return s_new, v_new, keep


@numba.njit(cache=True, nogil=True)
def _deriv(x, u, p, d):  # pragma: no cover - compiled
    l, v_char, delta_rate, tau_d, tau_a = p[0], p[1], p[3], p[4], p[5]
    psi, delta, a = x[2], x[4], x[5]
    v = max(x[3], 0.0)
    d[0] = v * math.cos(psi)
    d[1] = v * math.sin(psi)
    d[2] = v * delta / (l * (1.0 + (v / v_char) ** 2))
    d[3] = 0.0 if (x[3] <= 0.0 and a < 0.0) else a
    d[4] = min(max((u[0] - delta) / tau_d, -delta_rate), delta_rate)
    d[5] = (u[1] - a) / tau_a


@numba.njit(cache=True, nogil=True)
def vehicle_step(x, u_in, dt, p):  # pragma: no cover - compiled
    """One RK4 step of the single-track model; p = (l, v_char, δ_max, δ̇_max, τ_δ, τ_a,
    a_min, a_max). Same limits as :func:`cavplan.sim.vehicle.step`."""
    u = np.empty(2)
    u[0] = min(max(u_in[0], -p[2]), p[2])
    u[1] = min(max(u_in[1], p[6]), p[7])
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    tmp = np.empty(6)
    _deriv(x, u, p, k1)
    for i in range(6):
        tmp[i] = x[i] + 0.5 * dt * k1[i]
    _deriv(tmp, u, p, k2)
    for i in range(6):
        tmp[i] = x[i] + 0.5 * dt * k2[i]
    _deriv(tmp, u, p, k3)
    for i in range(6):
        tmp[i] = x[i] + dt * k3[i]
    _deriv(tmp, u, p, k4)
    out = np.empty(6)
    for i in range(6):
        out[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    out[4] = min(max(out[4], -p[2]), p[2])
    out[5] = min(max(out[5], p[6]), p[7])
    if out[3] <= 0.0:
        out[3] = 0.0
        if out[5] < 0.0:
            out[5] = 0.0
    return out
