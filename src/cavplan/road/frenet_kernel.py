"""Compiled Frenet projection (numba): the per-point work of `ReferencePath.to_frenet`.

Same algorithm as the method's docstring states: seed on the two polyline segments next to the
nearest vertex (end segments extended), Newton on (xy − P(s))·T(s) = 0 on the continuous frame
P(s) (linear interpolation), ψ(s) (interpolated heading), fallback to the seed where Newton does
not converge. One loop over the query points instead of ~150 small numpy operations per call.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _frame(s_path, xy, heading, s):  # pragma: no cover - compiled
    """P(s), ψ(s), dψ/ds, dP/ds at one s, extended along the end tangents."""
    n = s_path.shape[0]
    length = s_path[n - 1]
    if s < 0.0 or s > length:
        k = 0 if s < 0.0 else n - 1
        s_end = 0.0 if s < 0.0 else length
        c = math.cos(heading[k])
        si = math.sin(heading[k])
        return xy[k, 0] + (s - s_end) * c, xy[k, 1] + (s - s_end) * si, heading[k], 0.0, c, si
    i = np.searchsorted(s_path, s, side="right") - 1
    if i > n - 2:
        i = n - 2
    if i < 0:
        i = 0
    ds = s_path[i + 1] - s_path[i]
    w = (s - s_path[i]) / ds
    dx = xy[i + 1, 0] - xy[i, 0]
    dy = xy[i + 1, 1] - xy[i, 1]
    dh = heading[i + 1] - heading[i]
    return xy[i, 0] + w * dx, xy[i, 1] + w * dy, heading[i] + w * dh, dh / ds, dx / ds, dy / ds


@numba.njit(cache=True, nogil=True)
def _segment(s_path, xy, seg, px, py):  # pragma: no cover - compiled
    last = s_path.shape[0] - 2
    ax = xy[seg, 0]
    ay = xy[seg, 1]
    vx = xy[seg + 1, 0] - ax
    vy = xy[seg + 1, 1] - ay
    t = ((px - ax) * vx + (py - ay) * vy) / (vx * vx + vy * vy)
    lo = -np.inf if seg == 0 else 0.0
    hi = np.inf if seg == last else 1.0
    t = min(max(t, lo), hi)
    dist = math.hypot(px - ax - t * vx, py - ay - t * vy)
    return s_path[seg] + t * (s_path[seg + 1] - s_path[seg]), dist


@numba.njit(cache=True, nogil=True)
def frenet_project(
    s_path, xy, heading, pts, nearest, max_step, iters, tol, fallback_tol
):  # pragma: no cover - compiled
    """(s, d) of the points pts (M, 2) given their nearest vertex indices (M,)."""
    m = pts.shape[0]
    n = s_path.shape[0]
    s_out = np.empty(m)
    d_out = np.empty(m)
    for p in range(m):
        px = pts[p, 0]
        py = pts[p, 1]
        k = nearest[p]
        sa, da = _segment(s_path, xy, min(max(k - 1, 0), n - 2), px, py)
        sb, db = _segment(s_path, xy, min(max(k, 0), n - 2), px, py)
        seed = sa if da <= db else sb
        s = seed
        for _ in range(iters):
            fx, fy, psi, dpsi, dpx, dpy = _frame(s_path, xy, heading, s)
            c = math.cos(psi)
            si = math.sin(psi)
            rx = px - fx
            ry = py - fy
            g = rx * c + ry * si
            d = -rx * si + ry * c
            dg = -(dpx * c + dpy * si) + d * dpsi
            step = -g / dg if abs(dg) > 1e-12 else 0.0
            step = min(max(step, -max_step), max_step)
            s += step
            if abs(step) < tol:
                break
        fx, fy, psi, _, _, _ = _frame(s_path, xy, heading, s)
        if abs((px - fx) * math.cos(psi) + (py - fy) * math.sin(psi)) > fallback_tol:
            s = seed
            fx, fy, psi, _, _, _ = _frame(s_path, xy, heading, s)
        s_out[p] = s
        d_out[p] = -(px - fx) * math.sin(psi) + (py - fy) * math.cos(psi)
    return s_out, d_out


@numba.njit(cache=True, nogil=True)
def nearest_in_window(s_path, xy, px, py, s_lo, s_hi):  # pragma: no cover - compiled
    """Index of the vertex nearest to (px, py) among those with s in [s_lo, s_hi] (the
    nearest one to that range if it holds none)."""
    n = s_path.shape[0]
    lo = np.searchsorted(s_path, s_lo)
    hi = np.searchsorted(s_path, s_hi, side="right")
    lo = min(max(lo, 0), n - 1)
    hi = min(max(hi, lo + 1), n)
    best = lo
    best_d = np.inf
    for k in range(lo, hi):
        d = (xy[k, 0] - px) ** 2 + (xy[k, 1] - py) ** 2
        if d < best_d:
            best_d = d
            best = k
    return best
