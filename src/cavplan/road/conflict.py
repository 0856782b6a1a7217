"""Where the CAV's box would first reach a priority lane along its route (the conflict zone).

The yield line lies before the priority road, but on a turning route the front corner nearer
the road reaches the priority lane soon after the front centre reaches the line (on the
built-in junction with the box centre 0.34 m past the yield-line reference).
:func:`box_entry` finds the route arc length [m] of the box centre at which a box of length ×
width [m], centred on the route and aligned with its heading, first comes within
``clearance`` [m] of a priority-lane polygon (a negative clearance: first reaches that deep
into it).

:func:`lane_footprint` tabulates, along the route, which stretch of the target lane the box
covers within a band about the lane's centre line (where a vehicle driving on the lane is);
:func:`contacts` checks trajectories against predicted vehicles on the lane with that table
(the contact check past the point of no return, :mod:`cavplan.planning.planner`).
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.ops import unary_union

from cavplan.road.geometry import box_corners
from cavplan.road.junction import Junction

ENTRY_STEP = 0.01  # [m] sampling of the search along the route
FOOTPRINT_STEP = 0.05  # [m] sampling of the footprint table along the route
FOOTPRINT_BEYOND = 5.0  # [m] the table runs this far past the PGA (then the box is on the lane)


def box_entry(
    junction: Junction, s_from: float, length: float, width: float, clearance: float = 0.0
) -> float:
    """Centre arc length [m] in [s_from, s_exit] at which the box first comes within
    ``clearance`` [m] of the priority lanes, or for clearance < 0 first intrudes −clearance
    [m] into them (s_from if it already does, s_exit if never)."""
    j = junction
    if not j.priority_lanes or s_from >= j.s_exit:
        return float(max(s_from, j.s_exit))
    zone = unary_union(j.priority_lanes)
    if clearance < 0.0:
        zone, clearance = zone.buffer(clearance), 0.0
        if zone.is_empty:
            return float(j.s_exit)
    s = np.arange(s_from, j.s_exit + ENTRY_STEP, ENTRY_STEP)
    centre = j.ego_route.point_at(s)
    corners = box_corners(centre[:, 0], centre[:, 1], j.ego_route.heading_at(s), length, width)
    boxes = shapely.polygons(corners)
    near = shapely.distance(boxes, zone) <= clearance
    return float(s[np.argmax(near)]) if near.any() else float(j.s_exit)


def lane_footprint(
    junction: Junction, s_from: float, length: float, width: float, half_band: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the box (length × width [m], centred on the route and aligned with it) overlaps
    the band of ±``half_band`` [m] about the target lane's centre line, per route position.

    Returns (s, lo, hi), each (S,): route arc lengths of the box centre [m] from ``s_from`` to
    FOOTPRINT_BEYOND past the PGA, every FOOTPRINT_STEP, and the first and last target-lane
    arc length [m] (in route coordinates, lane arc length − target_offset) the overlap
    covers; NaN where the box does not reach the band.
    """
    j = junction
    s = np.arange(s_from, j.s_pga + FOOTPRINT_BEYOND + FOOTPRINT_STEP, FOOTPRINT_STEP)
    centre = j.ego_route.point_at(s)
    corners = box_corners(centre[:, 0], centre[:, 1], j.ego_route.heading_at(s), length, width)
    lane = j.target_lane.centre
    reach = s[[0, -1]] + j.target_offset + np.array([-length - width, length + width])
    near = (lane.s >= reach[0]) & (lane.s <= reach[1])  # the lane beside the route only
    band = shapely.buffer(shapely.linestrings(lane.xy[near]), half_band, cap_style="flat")
    parts = shapely.intersection(shapely.polygons(corners), band)
    xy, idx = shapely.get_coordinates(parts, return_index=True)
    lo, hi = np.full(s.size, np.nan), np.full(s.size, np.nan)
    if idx.size:
        s_lane = lane.to_frenet(xy)[0] - j.target_offset
        np.fmin.at(lo, idx, s_lane)
        np.fmax.at(hi, idx, s_lane)
    return s, lo, hi


def contacts(
    s_traj: np.ndarray,
    table: tuple[np.ndarray, np.ndarray, np.ndarray],
    length: float,
    mu: np.ndarray,
    obj_length: np.ndarray,
    margin: float,
) -> np.ndarray:
    """(K,) True for each trajectory whose box meets a vehicle on the target lane.

    s_traj: (K, G) route positions of the box centre [m]; table: :func:`lane_footprint` of
    the box (length [m]); mu: (N, G) centre positions of the vehicles on the same grid, in
    route coordinates of the lane [m], obj_length (N,) their lengths [m]; margin [m] is added
    to each vehicle's ends. Before the table the box is off the band; past it, it drives on
    the lane (covers s ∓ length/2).
    """
    s_traj = np.atleast_2d(np.asarray(s_traj, dtype=float))
    if mu.shape[0] == 0:
        return np.zeros(s_traj.shape[0], dtype=bool)
    s_tab, lo_tab, hi_tab = table
    step = s_tab[1] - s_tab[0]
    i = np.clip(np.rint((s_traj - s_tab[0]) / step).astype(int), 0, s_tab.size - 1)
    lo, hi = lo_tab[i], hi_tab[i]
    before, past = s_traj < s_tab[0], s_traj > s_tab[-1]
    lo = np.where(before, np.nan, np.where(past, s_traj - 0.5 * length, lo))
    hi = np.where(before, np.nan, np.where(past, s_traj + 0.5 * length, hi))
    half = 0.5 * np.asarray(obj_length, dtype=float)[:, None] + margin  # (N, 1)
    rear, front = mu - half, mu + half  # (N, G)
    meet = (lo[:, None, :] <= front[None]) & (hi[:, None, :] >= rear[None])  # NaN: False
    return meet.any(axis=(1, 2))
