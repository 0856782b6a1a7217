"""Safe distance between a follower and a leader that both brake (docs/design.md §3).

The follower reacts after δ [s] and brakes with |a_f| [m/s²]; the leader brakes at once with
|a_l|. Δ_safe is the smallest gap [m] (between reference points, vehicle lengths excluded) that
keeps the follower behind the leader until both stand still. Vectorised, broadcast over inputs.
"""

from __future__ import annotations

import numpy as np


def stopping_distance(v: np.ndarray, delta: float, a_brake: float) -> np.ndarray:
    """Distance [m] to stand still from speed v [m/s]: v·δ + v²/(2|a|)."""
    v = np.maximum(v, 0.0)
    return v * delta + v * v / (2.0 * a_brake)


def safe_distance(
    v_f: np.ndarray, v_l: np.ndarray, delta: float, a_f: float, a_l: float
) -> np.ndarray:
    """Δ_safe = max(0, D_end, D_cross) for follower speed v_f and leader speed v_l [m/s].

    D_end = v_f δ + v_f²/(2|a_f|) − v_l²/(2|a_l|);
    D_cross = (v_f − v_l)δ + ½|a_l|δ² + (v_f − v_l')²/(2(|a_f| − |a_l|)), v_l' = v_l − |a_l|δ,
    applied only when |a_f| > |a_l|, v_f > v_l' > 0 and the speeds equalise at
    t* = (v_f − v_l + |a_f|δ)/(|a_f| − |a_l|) before the leader stands still (t* ≤ v_l/|a_l|);
    otherwise the leader stops first and D_end is the binding gap. (Without the last clause
    the condition overestimates the gap; checked against simulation, docs/design.md §3.)
    """
    v_f = np.maximum(np.asarray(v_f, dtype=float), 0.0)
    v_l = np.maximum(np.asarray(v_l, dtype=float), 0.0)
    d_end = v_f * delta + v_f * v_f / (2.0 * a_f) - v_l * v_l / (2.0 * a_l)
    out = np.maximum(d_end, 0.0)
    if a_f > a_l:
        v_lp = v_l - a_l * delta
        rel = v_f - v_lp
        d_cross = (v_f - v_l) * delta + 0.5 * a_l * delta**2 + rel * rel / (2.0 * (a_f - a_l))
        t_star = (v_f - v_l + a_f * delta) / (a_f - a_l)
        cross = (v_lp > 0.0) & (v_f > v_lp) & (t_star * a_l <= v_l)
        out = np.where(cross, np.maximum(out, d_cross), out)
    return out
