"""Where the CAV's box would first reach a priority lane along its route (the conflict zone).

The yield line lies before the priority road, but on a turning route the front corner nearer
the road reaches the priority lane soon after the front centre reaches the line (on the
built-in junction with the box centre 0.34 m past the yield-line reference).
:func:`box_entry` finds the route arc length [m] of the box centre at which a box of length ×
width [m], centred on the route and aligned with its heading, first comes within
``clearance`` [m] of a priority-lane polygon (a negative clearance: first reaches that deep
into it).
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.ops import unary_union

from cavplan.metrics.lane_keeping import box_corners
from cavplan.road.junction import Junction

ENTRY_STEP = 0.01  # [m] sampling of the search along the route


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
