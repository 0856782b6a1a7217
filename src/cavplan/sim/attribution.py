"""Who caused a collision: the CAV, or a recorded driver who could not react to it.

A replayed vehicle (:mod:`cavplan.sim.replay`) drives as recorded, blind to the CAV, so some
collisions in a replay are the recording's doing. The rule, at the first contact (the first
physics step at which the boxes overlap), with poses (x, y [m], ψ [rad], v [m/s]) of the CAV
(its reference point, on which its box is centred) and of the other vehicle (its centre):

* :data:`RECORDED_DRIVER` if the other vehicle is replayed and
  (a) the CAV stands: v_cav ≤ :data:`STANDING` [m/s], or
  (b) it hits the CAV from behind: its centre lies behind the CAV's reference point along
  the CAV's heading h, (p_o − p_c)·h < 0, it drives along that heading, |ψ_o − ψ_c| ≤
  :data:`ALIGNED` (30°, the TTC's "driving along the lane"), and faster along it,
  v_o cos(ψ_o − ψ_c) > v_cav;
  unless (c) the CAV drives into it from behind: its centre lies ahead, (p_o − p_c)·h > 0,
  aligned as in (b), and the CAV is the faster along h, v_cav > v_o cos(ψ_o − ψ_c) — a
  rear-end collision is the follower's, also one at walking pace that (a) alone would give
  the recorded driver (a CAV creeping into a recorded lead vehicle standing ahead of it on
  the minor road, or into a queue on the target lane);
* :data:`CAV` otherwise — and for every collision with a vehicle that reacts: the IDM's and
  SUMO's drivers brake for the CAV once it is on their lane, so there a contact stays the
  CAV's (as before this rule), as does one with the IDM's vehicle ahead on the minor road.

A recorded vehicle on the CAV's own approach (:mod:`cavplan.sim.replay`, lane "minor") falls
under the same rule: the CAV rear-ending a recorded lead vehicle is (c), the CAV's; a recorded
vehicle behind it driving into it is (b) (or (a) while the CAV waits), the recorded driver's.

nuPlan's at-fault collision metric draws the same line (a stopped ego, or a hit on its rear,
is not the ego's fault). The rule does not judge the gap the CAV merged into: a CAV that cuts
in too close ahead, aligns and is then hit from behind counts as (b); ``min_gap`` and
``min_ttc`` of the episode measure that.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

CAV, RECORDED_DRIVER = "cav", "recorded_driver"
STANDING = 0.1  # [m/s] the CAV counts as standing at or below this speed
ALIGNED = np.deg2rad(30.0)  # [rad] heading difference of a vehicle driving behind the CAV


def recorded_driver_at_fault(ego: ArrayLike, other: ArrayLike) -> NDArray[np.bool_]:
    """Rule ((a) or (b)) and not (c) of the module docstring, for poses (..., 4) = (x, y, ψ,
    v) of the CAV and of the replayed vehicle in contact with it; broadcast over the leading
    axes."""
    e, o = np.asarray(ego, dtype=float), np.asarray(other, dtype=float)
    standing = e[..., 3] <= STANDING
    h = np.stack([np.cos(e[..., 2]), np.sin(e[..., 2])], axis=-1)
    along = np.sum((o[..., :2] - e[..., :2]) * h, axis=-1)  # [m] the other's centre ahead
    dpsi = np.angle(np.exp(1j * (o[..., 2] - e[..., 2])))
    aligned = np.abs(dpsi) <= ALIGNED
    v_other = o[..., 3] * np.cos(dpsi)  # [m/s] its speed along the CAV's heading
    hits_cav = (along < 0.0) & aligned & (v_other > e[..., 3])  # (b)
    cav_hits = (along > 0.0) & aligned & (e[..., 3] > v_other)  # (c)
    return (standing | hits_cav) & ~cav_hits


def collision_party(ego: ArrayLike, other: ArrayLike, replayed: bool) -> str:
    """:data:`RECORDED_DRIVER` or :data:`CAV` for one contact (module docstring): ``ego`` and
    ``other`` poses (4,) = (x, y, ψ, v); ``replayed``: the other vehicle is a recorded one."""
    return RECORDED_DRIVER if replayed and bool(recorded_driver_at_fault(ego, other)) else CAV
