"""Compiled scalar safe distance (numba), shared by the constraint and the risk kernels.

The same formula as `safe_distance.safe_distance` (docs/design.md §3, with the crossing condition
t* ≤ v_l/|a_l|), for one pair of speeds; tested against it.
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, inline="always")
def safe_distance_scalar(v_f, v_l, delta, a_f, a_l):  # pragma: no cover - compiled
    """Δ_safe [m] for follower speed v_f and leader speed v_l [m/s]."""
    v_f = max(v_f, 0.0)
    v_l = max(v_l, 0.0)
    d = v_f * delta + v_f * v_f / (2.0 * a_f) - v_l * v_l / (2.0 * a_l)
    d = max(d, 0.0)
    if a_f > a_l:
        v_lp = v_l - a_l * delta
        t_star = (v_f - v_l + a_f * delta) / (a_f - a_l)
        if v_lp > 0.0 and v_f > v_lp and t_star * a_l <= v_l:
            rel = v_f - v_lp
            dc = (v_f - v_l) * delta + 0.5 * a_l * delta * delta + rel * rel / (2.0 * (a_f - a_l))
            d = max(d, dc)
    return d
