"""Any cavplan :class:`~cavplan.road.junction.Junction` as a CommonRoad scenario with a planning
problem — e.g. one loaded from a user's Lanelet2 map — so that an episode run on it can be
written as a CommonRoad solution (:func:`solution_for`) and checked by the drivability checker
(:func:`cavplan.maps.commonroad_check.check_solution`).

Lengths [m], speeds [m/s], angles [rad]; the junction's own frame. Needs the ``peers`` extra.

The lanelets, cut from the lanes' own boundary polylines (the same six as
:func:`cavplan.maps.commonroad_export.export_commonroad` writes for the built-in junction, where
they give the same geometry):

* ``approach``: the ego lane on route s ∈ [0, s_stop], with the yield sign 205 and a stop line
  at its end; ``turn``: the ego lane on [s_stop, s_exit];
* ``main_west`` / ``main_east``: the target lane before / after the merge point (target
  s = s_exit + target_offset); the priority sign 306 and the max-speed sign 274 (v_sl, m/s as
  CommonRoad states it) on main_west;
* ``opp_east`` / ``opp_west``: the opposite lane before / after the point beside the merge point
  (the merge point projected onto its centre line);
* links as the built-in export has them (main_east's predecessors: main_west and turn);
  adjacency (opposite direction) only between a target and an opposite piece whose shared
  boundaries coincide within ``ADJACENT_TOL`` over ≥ ``ADJACENT_OVERLAP`` of both lengths;
  a piece shorter than ``MIN_PIECE`` is left out (with its links and adjacency).

Each lanelet's left and right bound are sampled at common stations of the lane's centre line:
the centre's own samples in the piece and its ends, and (where a boundary is not the centre's
offset sample by sample) the stations of the boundary's vertices, each boundary interpolated
there along its own polyline — so every vertex of an offset boundary is kept, the bounds have
the same length, and repeated points are dropped; the centre is their mid-points.

The occluders (``house``) are static obstacles (building, ids 100, 101, …; holes left out).
Planning problem 1: the start at route s = ``ego_s0`` — CommonRoad's KS position is the
vehicle's centre, b ahead of cavplan's reference point (the rear axle; as in
``export_commonroad``) — and a goal of 20 m × the lane width on main_east centred
``GOAL_AFTER_PGA`` past the PGA (at most 10 m before the target lane's end), within 60 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from cavplan.maps.commonroad import closest_vehicle_type
from cavplan.maps.commonroad_export import GOAL_AFTER_PGA, _cr, _write, write_solution
from cavplan.road.junction import Junction, Lane

NAMES = ("approach", "turn", "main_west", "main_east", "opp_east", "opp_west")
ADJACENT_TOL = 0.05  # [m] shared boundaries of adjacent lanelets coincide within this
ADJACENT_OVERLAP = 0.9  # share of both boundaries' lengths that must lie side by side
MIN_PIECE = 0.5  # [m] a lane piece shorter than this is left out
GOAL_LENGTH = 20.0  # [m] the goal rectangle's length along the target lane
DT = 0.1  # [s] the scenario's time step (as export_commonroad's)
_SAME = 1e-6  # [m] points closer than this are one point
_OFFSET_TOL = 1e-6  # [m] a boundary is its centre's offset if every sample is width/2 off
_YIELD_ID, _PRIORITY_ID, _SPEED_ID, _HOUSE_ID = 11, 12, 13, 100


# ------------------------------------------------------------------------------ geometry


def _stations(lane: Lane, bound) -> tuple[np.ndarray, bool]:
    """Centre-line arc length [m] of each vertex of ``bound`` (NaN for a vertex that would go
    back), and whether ``bound`` is the centre's offset sample by sample (then its stations
    are the centre's)."""
    c = lane.centre
    if len(bound.xy) == len(c.xy):
        off = np.hypot(*(bound.xy - c.xy).T)
        if np.all(np.abs(off - 0.5 * lane.width) <= _OFFSET_TOL):
            return np.asarray(c.s, float), True
    u = np.asarray(c.to_frenet(bound.xy)[0], float)
    ahead = np.concatenate([[True], u[1:] > np.maximum.accumulate(u)[:-1]])
    return np.where(ahead, u, np.nan), False


def _at(bound_xy: np.ndarray, u: np.ndarray, stations: np.ndarray) -> np.ndarray:
    """Points of the polyline ``bound_xy`` (vertex stations ``u``) at ``stations``."""
    keep = np.isfinite(u)
    uk, xy = u[keep], bound_xy[keep]
    return np.column_stack([np.interp(stations, uk, xy[:, k]) for k in range(2)])


def lane_bounds(lane: Lane, s0: float, s1: float) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) bound vertices (K, 2) [m] of ``lane`` between centre arc lengths ``s0`` <
    ``s1`` [m] (module docstring: common stations, K ≥ 2, no repeated points); ValueError if
    the piece is degenerate."""
    c = lane.centre
    s0, s1 = max(float(s0), 0.0), min(float(s1), c.length)
    if not s1 - s0 > _SAME:
        raise ValueError(f"lane '{lane.name}': the piece [{s0:.3f}, {s1:.3f}] m is empty")
    (u_left, left_offset), (u_right, right_offset) = map(
        _stations, (lane, lane), (lane.left, lane.right)
    )
    inner = [np.asarray(c.s, float)]
    inner += [u for u, offset in ((u_left, left_offset), (u_right, right_offset)) if not offset]
    st = np.concatenate([[s0, s1], *(u[np.isfinite(u) & (u > s0) & (u < s1)] for u in inner)])
    st = np.unique(st)
    st = st[np.concatenate([np.diff(st) > _SAME, [True]])]  # (s1 kept)
    left = _at(np.asarray(lane.left.xy), u_left, st)
    right = _at(np.asarray(lane.right.xy), u_right, st)
    keep = [0]
    for i in range(1, len(st)):
        last = keep[-1]
        if min(np.hypot(*(left[i] - left[last])), np.hypot(*(right[i] - right[last]))) > _SAME:
            keep.append(i)
    if len(keep) < 2:
        raise ValueError(f"lane '{lane.name}': the piece [{s0:.3f}, {s1:.3f}] m has no length")
    if keep[-1] != len(st) - 1:  # end on the piece's end
        keep[-1] = len(st) - 1
    return left[keep], right[keep]


def _beside(a: np.ndarray, b: np.ndarray) -> bool:
    """Do the polylines ``a`` and ``b`` (b in the other direction) coincide within
    ADJACENT_TOL over ≥ ADJACENT_OVERLAP of both lengths?"""
    la, lb = LineString(a), LineString(b[::-1])

    def covered(p: LineString, q: LineString) -> bool:
        near = shapely.intersection(p, q.buffer(ADJACENT_TOL, cap_style="flat"))
        return near.length >= ADJACENT_OVERLAP * p.length

    return covered(la, lb) and covered(lb, la)


# ------------------------------------------------------------------------------ scenario


def _pieces(j: Junction) -> dict[str, tuple[Lane, float, float]]:
    """The lane and centre arc-length interval [m] of each lanelet (module docstring)."""
    s_merge = j.s_exit + j.target_offset
    merge_xy = j.ego_route.point_at(np.array([j.s_exit]))
    u_merge = float(j.opposite_lane.centre.to_frenet(merge_xy)[0][0])
    tl, ol = j.target_lane, j.opposite_lane
    pieces = {
        "approach": (j.ego_lane, 0.0, j.s_stop),
        "turn": (j.ego_lane, j.s_stop, j.s_exit),
        "main_west": (tl, 0.0, s_merge),
        "main_east": (tl, s_merge, tl.centre.length),
        "opp_east": (ol, 0.0, u_merge),
        "opp_west": (ol, u_merge, ol.centre.length),
    }
    out = {}
    for name, (lane, s0, s1) in pieces.items():
        s0, s1 = max(s0, 0.0), min(s1, lane.centre.length)
        if s1 - s0 >= MIN_PIECE:
            out[name] = (lane, s0, s1)
        elif name in ("approach", "turn", "main_east"):
            raise ValueError(f"the junction's {name} lanelet would be {s1 - s0:.2f} m long "
                             f"(at least {MIN_PIECE:g} m)")  # fmt: skip
    return out


def junction_scenario(
    junction: Junction, path: str | Path, ego_s0: float = 60.0, ego_v0: float = 8.33,
    source: str = "cavplan junction",
) -> dict[str, int]:  # fmt: skip
    """Write ``junction`` as a CommonRoad scenario XML at ``path`` (module docstring) with
    planning problem 1: the CAV at route s = ``ego_s0`` [m] (its reference point; the initial
    state holds the CommonRoad vehicle's centre, b ahead) with ``ego_v0`` [m/s], the goal on
    main_east past the PGA; ``source`` goes into the file's header. Returns the ids of the
    lanelets written (of NAMES; a piece too short is left out). ValueError for a junction the
    scenario cannot be made of (a degenerate piece, a goal off main_east)."""
    m = _cr()
    ll_mod, sg, sh, st = m.lanelet, m.sign, m.shape, m.state
    j = junction
    if not 0.0 <= ego_s0 < j.s_exit:
        raise ValueError(f"ego_s0 = {ego_s0:g} m is not on the route before the merge point "
                         f"(0 to {j.s_exit:.2f} m)")  # fmt: skip
    pieces = _pieces(j)
    ids = {name: k + 1 for k, name in enumerate(NAMES) if name in pieces}
    bounds = {name: lane_bounds(lane, s0, s1) for name, (lane, s0, s1) in pieces.items()}

    def links(*names: str) -> list[int]:
        return [ids[n] for n in names if n in ids]

    succ = {"approach": links("turn"), "turn": links("main_east"), "main_west": links("main_east"),
            "opp_east": links("opp_west")}  # fmt: skip
    pred = {"turn": links("approach"), "main_east": links("main_west", "turn"),
            "opp_west": links("opp_east")}  # fmt: skip
    adjacency: dict[str, dict] = {name: {} for name in ids}
    for a, b in (("main_west", "opp_west"), ("main_east", "opp_east")):
        if a not in ids or b not in ids:
            continue
        for side in ("left", "right"):
            k = 0 if side == "left" else 1
            if _beside(bounds[a][k], bounds[b][k]):
                for x, y in ((a, b), (b, a)):
                    adjacency[x].update({f"adjacent_{side}": ids[y],
                                         f"adjacent_{side}_same_direction": False})  # fmt: skip
    solid, dashed = ll_mod.LineMarking.SOLID, ll_mod.LineMarking.DASHED
    left_end, right_end = (bounds["approach"][k][-1] for k in (0, 1))
    stop = ll_mod.StopLine(left_end, right_end, solid, {_YIELD_ID})
    sid = m.scenario.ScenarioID(country_id="DEU", map_name="CavplanJunction", map_id=1)
    scn = m.scenario.Scenario(dt=DT, scenario_id=sid)
    for name in ids:
        left, right = bounds[name]
        kw = dict(adjacency[name])
        kw["line_marking_right_vertices"] = dashed if "adjacent_right" in kw else solid
        if name.startswith(("main", "opp")):  # the road's marking: dashed between the lanes
            kw["line_marking_left_vertices"] = dashed if "adjacent_left" in kw else solid
        scn.add_objects(ll_mod.Lanelet(
            left, 0.5 * (left + right), right, ids[name], predecessor=pred.get(name, []),
            successor=succ.get(name, []), stop_line=stop if name == "approach" else None,
            lanelet_type={ll_mod.LaneletType.URBAN}, **kw,
        ))  # fmt: skip

    main = "main_west" if "main_west" in ids else "main_east"
    tc, w = j.target_lane.centre, j.target_lane.width
    sign_xy = tc.from_frenet(np.array([1.0, 2.0]), np.full(2, -(0.5 * w + 1.0)))
    de = sg.TrafficSignIDGermany
    signs = (
        (_YIELD_ID, [sg.TrafficSignElement(de.YIELD)], "approach", right_end),
        (_PRIORITY_ID, [sg.TrafficSignElement(de.PRIORITY)], main, sign_xy[0]),
        (_SPEED_ID, [sg.TrafficSignElement(de.MAX_SPEED, [f"{j.v_sl:.12g}"])], main, sign_xy[1]),
    )
    for sign_id, elements, on, pos in signs:
        sign = sg.TrafficSign(sign_id, elements, {ids[on]}, np.asarray(pos, float))
        scn.add_objects(sign, lanelet_ids={ids[on]})

    origin = st.InitialState(time_step=0, position=np.zeros(2), orientation=0.0, velocity=0.0,
                             acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    polys = [p for p in shapely.get_parts(j.house) if p.geom_type == "Polygon" and not p.is_empty]
    for k, poly in enumerate(polys):
        shape = sh.Polygon(np.asarray(poly.exterior.coords))
        obstacle = m.obstacle.StaticObstacle(_HOUSE_ID + k, m.obstacle.ObstacleType.BUILDING,
                                             shape, origin)  # fmt: skip
        scn.add_objects(obstacle)

    yaw0 = float(j.ego_route.heading_at(np.array([ego_s0]))[0])
    b = closest_vehicle_type()[1].b  # the initial state holds the CommonRoad vehicle's centre
    xy0 = j.ego_route.point_at(np.array([ego_s0]))[0] + b * np.array([np.cos(yaw0), np.sin(yaw0)])
    init = st.InitialState(time_step=0, position=xy0, orientation=yaw0, velocity=ego_v0,
                           acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    s_merge = pieces["main_east"][1]
    u_goal = min(j.s_pga + GOAL_AFTER_PGA + j.target_offset, tc.length - 0.5 * GOAL_LENGTH)
    if u_goal - 0.5 * GOAL_LENGTH < s_merge - _SAME:
        raise ValueError(f"the target lane ends {tc.length - s_merge:.1f} m past the merge "
                         "point: too soon for the goal past the PGA")  # fmt: skip
    centre = tc.point_at(np.array([u_goal]))[0]
    area = sh.Rectangle(GOAL_LENGTH, w, centre, float(tc.heading_at(np.array([u_goal]))[0]))
    goal = m.goal.GoalRegion([st.CustomState(time_step=m.util.Interval(0, 600), position=area)],
                             {0: [ids["main_east"]]})  # fmt: skip
    pps = m.pp.PlanningProblemSet([m.pp.PlanningProblem(1, init, goal)])
    _write(m, scn, pps, path, source)
    return ids


# ------------------------------------------------------------------------------ solution


def solution_for(
    episode, junction: Junction, out_dir: str | Path, vehicle_type=None, model=None,
    source: str = "cavplan junction",
) -> dict[str, Path]:  # fmt: skip
    """Write ``junction`` as a scenario (``junction.xml``, :func:`junction_scenario` with the
    episode's ego_s0 and ego_v0) and ``episode``'s executed trajectory as its solution with
    the scenario as executed (:func:`~cavplan.maps.commonroad_export.write_solution`; its
    ``vehicle_type`` and ``model``) in ``out_dir``. The episode must have run on ``junction``
    with ``record_frames=True`` (ValueError if it did not start in the ego lane).
    Returns {"junction": Path, "solution": Path, "scenario": Path}."""
    if episode.state.shape[0] == 0:
        raise ValueError("the episode has no states")
    start = Point(episode.state[0, :2])
    off = junction.ego_lane.polygon.distance(start)
    if off > _SAME:
        raise ValueError(f"the episode did not start in this junction's ego lane ({off:.2f} m "
                         "off): was it run on another junction?")  # fmt: skip
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scn = episode.scenario
    path = out / "junction.xml"
    junction_scenario(junction, path, scn.ego_s0, scn.ego_v0, source)
    files = write_solution(episode, path, out, vehicle_type=vehicle_type, model=model)
    return {"junction": path, **files}
