"""Reachable positions of another road user under the rational-driver assumption
(docs/design.md §3).

A rational driver keeps v ≤ v_cap and brakes no harder than |a_brake|; it accelerates at most with
a_acc. Its position at time t lies in [lo(t), hi(t)]: lo from braking at once to standstill, hi
from accelerating to v_cap and holding it. Vectorised over t.
"""

from __future__ import annotations

import numpy as np


def reachable_interval(
    s0: float, v0: float, t: np.ndarray, v_cap: float, a_acc: float, a_brake: float
) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) [m] of the positions reachable at times t [s] from (s0 [m], v0 [m/s])."""
    t = np.asarray(t, dtype=float)
    v0 = max(float(v0), 0.0)
    t_stop = v0 / a_brake
    tb = np.minimum(t, t_stop)
    lo = s0 + v0 * tb - 0.5 * a_brake * tb * tb
    if v0 >= v_cap:
        hi = s0 + v0 * t
    else:
        t_acc = (v_cap - v0) / a_acc
        ta = np.minimum(t, t_acc)
        hi = s0 + v0 * ta + 0.5 * a_acc * ta * ta + v_cap * np.maximum(t - t_acc, 0.0)
    return lo, hi
