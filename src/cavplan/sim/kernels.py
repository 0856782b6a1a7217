"""Compiled per-step kernels of the simulator's traffic (numba): the IDM step.

They implement exactly the formulas of :mod:`cavplan.sim.traffic` (``accelerations`` + the
ballistic update of ``step``), whose numpy versions stay the readable references; tests check
that both agree. The physics loop calls them a few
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
