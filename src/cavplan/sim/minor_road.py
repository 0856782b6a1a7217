"""A vehicle ahead of the CAV on the minor road: drives the CAV's route, yields, merges.

It is one IDM driver on the ego lane (:class:`~cavplan.sim.traffic.LaneTraffic` along the ego
route, s = route arc length [m]) with two additions:

* a desired speed that respects the S-curve: v0(s) = min(v_sl, √(v_c² + 2 b_c (s_c − s))) before
  the curve (the speed it can still brake from at the comfortable ``b_curve`` [m/s²] to reach
  the curve speed v_c at the curve start s_c), v_c in the curve (up to the curve exit), v_sl
  after it;
* gap acceptance at the yield line: until released it treats a standing obstacle at the line as
  its leader (it stops with its front ``s0`` before the line). It is released, for good, once no
  main-road vehicle on the target lane would reach the merge point within ``critical_gap`` [s]
  at its current speed (those already past the merge point do not count).

Past the curve exit it is on the target lane: the simulator moves it to the target lane's
traffic there (same speed, desired speed v_sl), where it follows the IDM like everybody else.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.road.junction import Junction
from cavplan.sim import traffic as tr


class LeadVehicle(BaseModel):
    """The minor-road vehicle ahead of the CAV (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    gap: float = Field(30.0, gt=5.0, description="initial centre distance ahead of the CAV [m]")
    v: float | None = Field(None, ge=0, description="initial speed [m/s] (default: as the CAV)")
    critical_gap: float = Field(4.0, gt=0, description="accepted time gap at the yield line [s]")
    b_curve: float = Field(1.0, gt=0, description="deceleration towards the curve [m/s²]")


def desired_speed(s: np.ndarray, j: Junction, v_curve: float, b: float) -> np.ndarray:
    """v0(s) [m/s] of the module docstring (s [m] on the ego route)."""
    s = np.asarray(s, dtype=float)
    before = np.minimum(j.v_sl, np.sqrt(v_curve**2 + 2.0 * b * np.maximum(j.s_curve_start - s, 0)))
    v0 = np.where(s < j.s_curve_start, before, v_curve)
    return np.where(s >= j.s_exit, j.v_sl, v0)


def gap_acceptable(target: tr.LaneTraffic, s_merge: float, critical_gap: float) -> bool:
    """True if no target-lane vehicle upstream of the merge point (target-lane s_merge [m])
    would reach it within ``critical_gap`` [s] at its current speed."""
    upstream = target.s < s_merge
    if not upstream.any():
        return True
    t_arr = (s_merge - target.s[upstream]) / np.maximum(target.v[upstream], 0.1)
    return bool(np.all(t_arr > critical_gap))


def with_desired_speed(t: tr.LaneTraffic, v0: np.ndarray) -> tr.LaneTraffic:
    """The same vehicles with new desired speeds (> 0)."""
    return tr.LaneTraffic(
        t.ids, t.s, t.v, np.maximum(v0, 0.1), t.length, t.exit_s, t.lane_length, t.params
    )
