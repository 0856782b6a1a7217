"""A found yield-then-merge junction (:class:`~cavplan.maps.yield_junctions.YieldMerge`) →
the :class:`~cavplan.road.junction.Junction` the planner plans on, with a report of what was
read from the map and what was assumed.

* **paths**: the chained centre lines, resampled, and smoothed where a vertex turns by more
  than 2° (:func:`cavplan.maps.assemble.centre_path`; deviation ≤ the bound of
  :mod:`cavplan.road.centreline` from the map's line), so curvature and the Frenet frame are
  defined;
  a bend tighter than half the lane width is an error naming the lanelet and the position;
  on the ego route one tighter than the CAV's minimum turning radius (which no speed lets it
  follow) is cut within the lane — smoothed with a wider deviation bound, up to where the
  CAV's box (``VehicleParams.width``) keeps ``CUT_MARGIN`` from the lane's edge — and where
  no such cut passes, it is that error;
* **the yield line** ``s_stop``: the rule's stop line (ref_line) where it crosses the route
  before the merge point; without one ``YIELD_SETBACK`` before the route, from the yield
  lanelet on, enters the priority road (its lanes within ``ENTRY_REACH`` of the merge point),
  or the end of the yield lanelet if that comes first on a map whose convention it is
  (Lanelet2: ``LaneGraph.yield_at_lanelet_end``);
* **the merge point** ``s_exit``: the start of the merge lanelet;
* **the approach**: the route starts ``approach`` [m] (default: as on the built-in junction)
  before its yield line — cut where the map's is longer, continued straight where it ends;
* **lengths**: where the map ends before the lengths the planner needs — the priority road
  ``infra_fov_length`` upstream of the merge point (the sight distance), the route
  ``PAST_PGA`` past the PGA — the last lane is continued straight and a note says by how much;
* **the other lanes of the target lane's direction** (a multi-lane priority road): their
  chains' centre lines, continued straight to the sight distance like the priority road;
* **the speed limit**: the first the map states on the merge lanelet, the feeder and the
  target chain (downstream first), else ``default_speed_kmh``; the note says which.

Lengths [m], speeds [km/h] as the maps state them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from cavplan.config import VehicleParams
from cavplan.maps.assemble import (
    DEFAULT_SPEED_KMH,
    SPACING,
    YIELD_SETBACK,
    centre_path,
    chain_xy,
    junction_from_geometry,
)
from cavplan.maps.errors import MapError
from cavplan.maps.lane_graph import LaneGraph
from cavplan.maps.yield_junctions import YieldMerge
from cavplan.road.junction import Junction
from cavplan.road.path import ReferencePath

PAST_PGA = 30.0  # [m] the route continues this far past the PGA (the episode ends 15 m past)
# [m] the built-in junction's yield line from its route's start: a map's route is cut or
# continued to it, so the built-in scenarios (the CAV 60 m into its route at 8.33 m/s, the main
# road's vehicles timed to that) mean on a map what they mean on the built-in junction
BUILTIN_APPROACH = 149.27
CUT_MARGIN = 0.1  # [m] kept between the CAV's box and the lane's edge where a bend is cut
ENTRY_REACH = 40.0  # [m] without a stop line: the priority road within this of the merge point


@dataclass(frozen=True)
class JunctionReport:
    """What the reader took from the map: the ``merge`` found, the ``speed_kmh`` and where it
    came from (``speed_source``), the yield line's source (``stop_source``), and ``notes``
    (extensions, the projection, what the map lacked)."""

    merge: YieldMerge
    speed_kmh: float
    speed_source: str
    stop_source: str
    notes: tuple[str, ...]


def _extend(xy: np.ndarray, length: float, at_start: bool) -> np.ndarray:
    """``xy`` continued straight by ``length`` [m] before its start or after its end."""
    if length <= 0.0:
        return xy
    a, b = (xy[1], xy[0]) if at_start else (xy[-2], xy[-1])
    u = (b - a) / max(np.hypot(*(b - a)), 1e-12)
    far = b + u * length
    return np.vstack([far, xy]) if at_start else np.vstack([xy, far])


def _path(xy: np.ndarray, spans, half_width: float, source: str,
          turning_radius: float = 0.0, corridor: float = 0.0,
          notes: list[str] | None = None) -> ReferencePath:  # fmt: skip
    """The smoothed reference path of the chained centre line ``xy`` (module docstring);
    ``spans``: (lanelet id, s0, s1) along ``xy`` for the message of a too-tight bend (than half
    the lane width, or than ``turning_radius`` [m], the CAV's on its route). A bend only the
    turning radius forbids is cut within the lane where it can be: smoothed again with the
    deviation bound widened step by step up to ``corridor`` [m] (how far the CAV's centre may
    leave the lane's centre with its box still inside), the first that passes is taken and a
    note (appended to ``notes``) says by how much."""
    from cavplan.road import centreline

    path = centre_path(xy)
    bad = centreline.min_radius_violation(path, half_width, spans, turning_radius)
    if bad is not None and bad.radius > half_width and corridor > centreline.MAX_DEVIATION:
        for bound in np.linspace(centreline.MAX_DEVIATION, corridor, 6)[1:]:
            cut = centreline.to_path(centreline.smooth_centreline(xy, bound, SPACING))
            if centreline.min_radius_violation(cut, half_width, spans, turning_radius) is None:
                if notes is not None:
                    where = f"lanelet {bad.lanelet_id}" if bad.lanelet_id is not None else "it"
                    notes.append(f"the route's bend in {where} (radius {bad.radius:.2f} m) is "
                                 f"tighter than the CAV's turning radius {turning_radius:.2f} "
                                 f"m: the route cuts it within the lane, up to {bound:.2f} m "
                                 "off the lane's centre")  # fmt: skip
                return cut
    if bad is not None:
        raise MapError(f"{source}: {bad}")
    return path


def _parallel_path(graph: LaneGraph, chain, merge_xy, fov: float, w: float, notes: list[str]):
    """The path of another lane of the target lane's direction (``chain``: lanelet ids in its
    driving direction), continued straight before its start to ``fov`` + 5 m upstream of the
    merge point ``merge_xy`` ((2,) [m]) where the map ends before (a note says so)."""
    xy = chain_xy([graph[lid].centre for lid in chain])
    spans = _spans(graph, chain)
    rough = ReferencePath.from_polyline(xy, spacing=SPACING)
    short = fov + 5.0 - float(rough.to_frenet(merge_xy[None, :])[0][0])
    if short > 0.0:
        xy = _extend(xy, short, at_start=True)
        spans = [(lid, s0 + short, s1 + short) for lid, s0, s1 in spans]
        notes.append(f"the lane beside the target lane (lanelet {chain[0]}) is continued "
                     f"{short:.0f} m straight (the map ends) to the infrastructure's "
                     f"{fov:g} m")  # fmt: skip
    return _path(xy, spans, 0.5 * w, graph.source)


def _turn_side(ego_route: ReferencePath, s_exit: float) -> int:
    """Where a mirrored opposite lane goes when the map has none: left of the target lane
    (+1) if the route turns right into it (right-hand traffic), right (−1) if it turns left."""
    h = ego_route.heading_at(np.array([max(s_exit - 30.0, 0.0), s_exit]))
    return 1 if h[1] - h[0] <= 0.0 else -1


def _spans(graph: LaneGraph, ids) -> list[tuple[int, float, float]]:
    out, s = [], 0.0
    for lid in ids:
        out.append((lid, s, s + graph[lid].length))
        s += graph[lid].length
    return out


def _speed(graph: LaneGraph, merge: YieldMerge, default: float) -> tuple[float, str]:
    for lid in (merge.route[merge.i_merge], *merge.target_chain[::-1]):
        ll = graph[lid]
        if ll.speed_kmh is not None:
            return ll.speed_kmh, f"{ll.speed_source} of lanelet {lid}"
    return default, "no speed limit in the map: the default"


def _yield_line(graph, merge: YieldMerge, ego_route: ReferencePath, s_exit: float):
    """(s_stop [m], its source): module docstring."""
    route_line = LineString(ego_route.xy)
    for line in merge.rule.stop_lines:
        if line.shape[0] < 2:
            continue
        cross = LineString(line).intersection(route_line)
        if cross.is_empty:
            continue
        s = float(ego_route.to_frenet(np.array(cross.centroid.coords))[0][0])
        if 0.0 < s < s_exit:
            return s, f"the stop line of rule {merge.rule.id}"
    y = graph[merge.route[merge.i_yield]]
    s_end = float(ego_route.to_frenet(y.centre[-1][None, :])[0][0])
    near = shapely.Point(ego_route.point_at(np.array([s_exit]))[0]).buffer(ENTRY_REACH)
    road = shapely.intersection(shapely.union_all(
        [shapely.make_valid(graph[c].polygon)
         for c in (*merge.target_chain, *merge.opposite_chain)]), near)  # fmt: skip
    s_yield_start = float(ego_route.to_frenet(y.centre[0][None, :])[0][0])
    upto = (ego_route.s < s_exit) & (ego_route.s >= s_yield_start)
    inside = shapely.contains_xy(road, ego_route.xy[upto, 0], ego_route.xy[upto, 1])
    s_entry = (
        float(ego_route.s[upto][np.argmax(inside)]) - YIELD_SETBACK if inside.any() else np.inf
    )
    if s_entry < s_end or (not graph.yield_at_lanelet_end and np.isfinite(s_entry)):
        return s_entry, f"{YIELD_SETBACK:g} m before the route enters the priority road"
    if not 0.0 < s_end < s_exit:
        raise MapError(f"{graph.source}: the yield lanelet {y.id} does not end before the merge "
                       f"point (s = {s_end:.1f} m, merge at {s_exit:.1f} m)")  # fmt: skip
    return s_end, f"the end of the yield lanelet {y.id}"


def junction_of(
    graph: LaneGraph, merge: YieldMerge, pga_after_exit: float = 10.0,
    infra_fov_length: float | None = None, default_speed_kmh: float = DEFAULT_SPEED_KMH,
    approach: float | None = BUILTIN_APPROACH, turning_radius: float | None = None,
) -> tuple[Junction, JunctionReport]:  # fmt: skip
    """The Junction of ``merge`` in ``graph`` and its report (module docstring); ``approach``
    [m]: the yield line's distance from the route's start (None: the map's);
    ``turning_radius`` [m]: the CAV's minimum turning radius, which the route must not bend
    tighter than (None: the default vehicle's, :func:`cavplan.vehicle.model.min_turning_radius`;
    0: not checked)."""
    from cavplan.road.junction import JunctionParams
    from cavplan.vehicle.model import VehicleModel, min_turning_radius

    if turning_radius is None:
        turning_radius = min_turning_radius(VehicleModel())

    fov = JunctionParams().infra_fov_length if infra_fov_length is None else infra_fov_length
    src, notes = graph.source, list(graph.notes)
    route = merge.route
    if graph[route[merge.i_yield]].traffic_light:
        notes.append(f"the traffic lights of lanelet {route[merge.i_yield]} taken to be off: "
                     f"the fallback right of way {merge.rule.id} holds")  # fmt: skip
    w_target = graph[merge.feeder].width_end
    w_minor = graph[route[merge.i_yield]].width_end
    # how far the CAV's centre may leave the lane's centre with its box still inside
    corridor = 0.5 * (w_minor - VehicleParams().width) - CUT_MARGIN
    for name, w, lid in (("priority", w_target, merge.feeder),
                         ("minor", w_minor, route[merge.i_yield])):  # fmt: skip
        if not (np.isfinite(w) and 1.5 <= w <= 10.0):
            raise MapError(f"{src}: lanelet {lid} ({name} road) is {w:.2f} m wide where it ends "
                           "(1.5 m to 10 m expected)")  # fmt: skip

    # the ego route, continued straight where the map ends before the PGA + PAST_PGA
    ego_xy = chain_xy([graph[lid].centre for lid in route])
    past = sum(graph[lid].length for lid in route[merge.i_merge :])
    short = pga_after_exit + PAST_PGA - past
    if short > 0.0:
        ego_xy = _extend(ego_xy, short, at_start=False)
        notes.append(f"the route is continued {short:.0f} m straight past lanelet {route[-1]} "
                     "(the map ends)")  # fmt: skip
    spans = _spans(graph, route)
    ego_route = _path(ego_xy, spans, 0.5 * w_minor, src, turning_radius, corridor, notes)
    merge_xy = graph[route[merge.i_merge]].centre[0]
    s_exit = float(ego_route.to_frenet(merge_xy[None, :])[0][0])
    s_stop, stop_source = _yield_line(graph, merge, ego_route, s_exit)
    if approach is not None and abs(s_stop - approach) > 0.01:
        cut = s_stop - approach  # > 0: trim the route's start, < 0: continue it straight
        if cut > 0.0:
            u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ego_xy, axis=0).T))])
            k = int(np.searchsorted(u, cut))
            first = ego_xy[k - 1] + (cut - u[k - 1]) / (u[k] - u[k - 1]) * (
                ego_xy[k] - ego_xy[k - 1]
            )
            ego_xy = np.vstack([first, ego_xy[k:]])
            notes.append(f"the route starts {approach:.0f} m before its yield line, as on the "
                         f"built-in one ({cut:.0f} m cut from lanelet {route[0]})")  # fmt: skip
        else:
            ego_xy = _extend(ego_xy, -cut, at_start=True)
            notes.append(f"the route starts {approach:.0f} m before its yield line, as on the "
                         f"built-in junction (continued {-cut:.0f} m straight before lanelet "
                         f"{route[0]}: the map ends)")  # fmt: skip
        spans = [(lid, s0 - cut, s1 - cut) for lid, s0, s1 in spans]
        ego_route = _path(ego_xy, spans, 0.5 * w_minor, src, turning_radius, corridor, notes)
        s_exit = float(ego_route.to_frenet(merge_xy[None, :])[0][0])
        s_stop, stop_source = _yield_line(graph, merge, ego_route, s_exit)

    # the priority road up to the merge point, continued straight to the sight distance
    up_xy = chain_xy([graph[lid].centre for lid in merge.target_chain])
    up_len = float(np.sum(np.hypot(*np.diff(up_xy, axis=0).T)))
    if up_len < fov + 5.0:
        up_xy = _extend(up_xy, fov + 5.0 - up_len, at_start=True)
        notes.append(f"the priority road is continued {fov + 5.0 - up_len:.0f} m straight "
                     f"before lanelet {merge.target_chain[0]} (the map ends) to the "
                     f"infrastructure's {fov:g} m")  # fmt: skip
    ext = max(fov + 5.0 - up_len, 0.0)
    up_spans = [(lid, s0 + ext, s1 + ext) for lid, s0, s1 in _spans(graph, merge.target_chain)]
    up_path = _path(up_xy, up_spans, 0.5 * w_target, src)
    opp_xy = None
    if merge.opposite_chain:
        opp_path = _path(chain_xy([graph[lid].centre for lid in merge.opposite_chain]),
                         _spans(graph, merge.opposite_chain), 0.5 * w_target, src)  # fmt: skip
        opp_xy = opp_path.xy
    else:
        notes.append("no opposite lane found: the target lane mirrored to its left (beyond "
                     "the lanes of its direction there)")  # fmt: skip
    if merge.parallel_chains:
        notes.append(f"the priority road has {1 + len(merge.parallel_chains)} lanes of the "
                     "target lane's direction: vehicles on the others (lanelets "
                     f"{', '.join(str(c[0]) for c in merge.parallel_chains)} on) count once "
                     "they are predicted to enter the target lane")  # fmt: skip
    parallel_xy = tuple(_parallel_path(graph, chain, merge_xy, fov, w_target, notes).xy
                        for chain in merge.parallel_chains)  # fmt: skip
    speed, speed_source = _speed(graph, merge, default_speed_kmh)
    house = shapely.union_all(graph.occluders) if graph.occluders else Polygon()
    if not graph.occluders:
        notes.append("no buildings in the map: nothing occludes")
    j = junction_from_geometry(
        ego_route, s_exit, s_stop, up_path.xy, opp_xy, w_target, w_minor, house, speed,
        pga_after_exit, fov, src, merge.opposite_side or _turn_side(ego_route, s_exit),
        parallel_xy,
    )  # fmt: skip
    return j, JunctionReport(merge, speed, speed_source, stop_source, tuple(notes))


__all__ = ["JunctionReport", "PAST_PGA", "SPACING", "junction_of"]
