"""The built-in junction written as a Lanelet2 map (OSM), for users who want to see it in their
tools and for the round-trip test of :mod:`cavplan.maps.lanelet2`. Needs the ``maps`` extra."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cavplan.maps.lanelet2 import lanelet2_modules
from cavplan.road.junction import Junction


def export_lanelet2(junction: Junction, path: Path, origin: tuple[float, float] = (49.0, 8.4)):
    """Write ``junction`` (the built-in geometry) as a Lanelet2 OSM file at ``path``: the minor
    road up to the merge point (the yield lanelet, with the stop line at the yield line), the
    target lane west and east of the merge point, the opposite lane, the house as a building,
    and a right_of_way element. Returns the ids {"ego", "main_west", "main_east", "opposite"}."""
    core, io, projection, _, _ = lanelet2_modules()
    pts: dict[tuple[float, float], object] = {}

    def point(x: float, y: float, shared: bool = True):
        key = (round(float(x), 6), round(float(y), 6))
        if not shared:
            return core.Point3d(core.getId(), key[0], key[1], 0.0)
        if key not in pts:  # lanelets that meet share their boundary points (routing)
            pts[key] = core.Point3d(core.getId(), key[0], key[1], 0.0)
        return pts[key]

    def line(xy, kind="line_thin", sub="solid", shared=True):
        attrs = core.AttributeMap({"type": kind, "subtype": sub})
        return core.LineString3d(core.getId(), [point(x, y, shared) for x, y in xy], attrs)

    def lanelet(left, right, speed_kmh):
        attrs = {"type": "lanelet", "subtype": "road", "speed_limit": f"{speed_kmh:g}"}
        return core.Lanelet(core.getId(), left, right, core.AttributeMap(attrs))

    j, w = junction, junction.params.lane_width
    v_kmh = j.v_sl * 3.6
    upto = j.ego_route.s <= j.s_exit + 1e-9  # the boundaries share the centre's sampling
    ego = lanelet(line(j.ego_lane.left.xy[upto]), line(j.ego_lane.right.xy[upto]), v_kmh)
    west, east = -j.params.main_road_west, j.params.main_road_east
    main_west = lanelet(line([(west, 0.0), (0.0, 0.0)], sub="dashed"),
                        line([(west, -w), (0.0, -w)]), v_kmh)  # fmt: skip
    main_east = lanelet(line([(0.0, 0.0), (east, 0.0)], sub="dashed"),
                        line([(0.0, -w), (east, -w)]), v_kmh)  # fmt: skip
    opposite = lanelet(line([(east, 0.0), (west, 0.0)], sub="dashed", shared=False),
                       line([(east, w), (west, w)], shared=False), v_kmh)  # fmt: skip
    i_stop = int(np.argmin(np.abs(j.ego_route.s - j.s_stop)))
    stop = line([j.ego_lane.left.xy[i_stop], j.ego_lane.right.xy[i_stop]], kind="stop_line")
    attrs = core.AttributeMap({"type": "regulatory_element", "subtype": "right_of_way"})
    row = core.RightOfWay(core.getId(), attrs, [main_west, opposite], [ego], stop)
    ego.addRegulatoryElement(row)
    main_west.addRegulatoryElement(row)
    opposite.addRegulatoryElement(row)
    m = core.LaneletMap()
    for ll in (ego, main_west, main_east, opposite):
        m.add(ll)
    house = np.asarray(j.house.exterior.coords)[:-1]
    m.add(core.Polygon3d(core.getId(), [point(x, y) for x, y in house],
                         core.AttributeMap({"type": "building", "area": "yes"})))  # fmt: skip
    io.write(str(path), m, projection.LocalCartesianProjector(io.Origin(*origin)))
    return {"ego": ego.id, "main_west": main_west.id, "main_east": main_east.id,
            "opposite": opposite.id}  # fmt: skip
