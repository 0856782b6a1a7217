"""The vehicle model's RK4 step compiled (numba): exactly :func:`cavplan.vehicle.model.step`,
whose numpy version stays the readable reference (tests check that both agree). The physics
loop calls it a few thousand times per episode, where the numpy version spends most of its time
in call overhead."""

from __future__ import annotations

import math

import numba
import numpy as np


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
    a_min, a_max). Same limits as :func:`cavplan.vehicle.model.step`."""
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
