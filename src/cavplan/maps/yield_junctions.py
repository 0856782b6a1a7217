"""Yield-then-merge junctions in a :class:`~cavplan.maps.lane_graph.LaneGraph`: the paper's
manoeuvre (stop or slow down at a yield line, then merge into the priority road) found on a
user's map, and the reasons the other yield routes do not qualify.

The rules (x, y [m], lengths [m], angles [rad]):

* **the yield**: the first route lanelet that a yield rule names among its yielding lanelets
  (a right_of_way element found by its members, not only by the lanelets that reference it;
  an all-way stop is refused);
* **the merge**: after the yield lanelet, the route may pass any number of junction-interior
  lanelets (up to ``MAX_INTERIOR``); the merge lanelet is the first route lanelet with a
  predecessor off the route — the *feeder*, the priority road's lane. The feeder must carry
  the priority: its straightest upstream chain (within ``PRIORITY_REACH``) meets a lanelet the
  rule names among its priority lanelets, or, for a sign, no lanelet of it yields.
  Where several predecessors qualify, the straightest is the feeder;
* **no signal**: a yield lanelet with a traffic light is refused (the light decides there),
  unless the rule is the junction's fallback for lights out of order (``YieldRule.fallback``):
  then the lights are taken to be off, and :func:`cavplan.maps.build.junction_of` says so;
* **no crossing**: a route lanelet between the yield and the merge whose centre line crosses
  the centre line of a lanelet that does not yield (away from the joints, by more than
  ``JOINT_TOLERANCE``) is a crossing conflict — refused until crossings are supported;
* **the target lane**: the feeder's upstream chain, at every branch the predecessor that does
  not yield, then the straightest one (smallest heading change over the lanelet, then the
  smallest kink at the joint), up to ``target_upstream``; then the route from the merge point
  on. Multi-lane roads: the lane the route joins is the target lane;
* **the opposite lane**: the nearest lanelet driven the other way (within ``OPPOSITE_ANGLE``
  of the reverse heading) crossed by the normal through the merge point, on either side
  (left in right-hand traffic, right in left-hand traffic; lanes of the same direction and a
  median in between are passed over) within ``OPPOSITE_REACH``, chained up- and downstream
  along the straightest continuations (none: the target lane mirrored, as
  :func:`cavplan.maps.assemble.junction_from_geometry` does, to the side the route turns
  away from);
* **the other lanes of the target lane's direction** (a multi-lane priority road): on each
  side of the merge point, the lanelets of the same direction (within ``OPPOSITE_ANGLE``)
  the normal crosses before the first lane driven the other way, at least half a lane width
  apart (up to ``MAX_PARALLEL`` a side), chained like the opposite lane. The lane the route
  joins stays the target lane; vehicles on these lanes are the planner's concern only when
  they are predicted to enter it (:mod:`cavplan.environment.relevance`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString, Point

from cavplan.maps.errors import MapError
from cavplan.maps.lane_graph import LaneGraph, YieldRule, angle_between

MAX_INTERIOR = 6  # junction-interior lanelets between the yield lanelet and the merge lanelet
MAX_INTERIOR_LENGTH = 150.0  # [m] their total length
PRIORITY_REACH = 150.0  # [m] upstream of the feeder a priority lanelet may lie
JOINT_TOLERANCE = 1.0  # [m] centre lines meeting this close to a joint merge, not cross
OPPOSITE_ANGLE = np.radians(30.0)  # [rad] a lane driven the other way: reverse heading ± this
OPPOSITE_REACH = 20.0  # [m] how far beside the merge point the opposite lane is looked for
MAX_PARALLEL = 3  # other lanes of the target lane's direction looked for on each side
MAX_LANE_TURN = np.radians(60.0)  # [rad] a lane's chain stops at a lanelet turning more
APPROACH_LENGTH = 80.0  # [m] the listed routes start this far before the yield where they can
PAST_MERGE_LENGTH = 60.0  # [m] and end this far past the merge point where they can


class NotAMerge(MapError):
    """A route that is not a yield-then-merge junction; ``reason`` names the kind
    ("no yield", "all-way stop", "traffic light", "crossing", "no merge", "priority yields")."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class YieldMerge:
    """A qualifying route (module docstring): the ego ``route`` (lanelet ids), the index of
    its yield lanelet ``i_yield`` and of its merge lanelet ``i_merge``, the ``rule``, the
    ``feeder``, the ``target_chain`` (upstream first, ending with the feeder) and the
    ``opposite_chain`` (in its driving direction; empty: none found) with the side it lies on
    (``opposite_side`` +1 left of the target lane, −1 right, 0 none found) and the
    ``parallel_chains``: the other lanes of the target lane's direction (each in its driving
    direction)."""

    route: tuple[int, ...]
    i_yield: int
    i_merge: int
    rule: YieldRule
    feeder: int
    target_chain: tuple[int, ...]
    opposite_chain: tuple[int, ...]
    opposite_side: int = 0
    parallel_chains: tuple[tuple[int, ...], ...] = ()

    @property
    def interior(self) -> tuple[int, ...]:
        """The junction-interior lanelets between the yield and the merge lanelet."""
        return self.route[self.i_yield + 1 : self.i_merge]


def _yields(graph: LaneGraph, lanelet_id: int) -> bool:
    return bool(graph.yields_at(lanelet_id))


def _rank(graph: LaneGraph, prev_heading: float, lanelet_id: int, upstream: bool):
    """Sort key of a continuation: non-yielding first, then straightest, then the smallest
    kink at the joint with the lanelet it continues."""
    ll = graph[lanelet_id]
    joint = ll.end_heading if upstream else ll.start_heading
    return (_yields(graph, lanelet_id), ll.turning, angle_between(joint, prev_heading))


def lane_chain(graph: LaneGraph, start: int, length: float, upstream: bool) -> list[int]:
    """``start`` and its straightest continuation (module docstring) until ``length`` [m] is
    reached past ``start`` (upstream: before it; the result then ends with ``start``), a
    lanelet turns by more than ``MAX_LANE_TURN``, or the map ends."""
    chain, total = [start], 0.0
    seen = {start}
    while total < length:
        here = graph[chain[0] if upstream else chain[-1]]
        nxt = here.predecessors if upstream else here.successors
        heading = here.start_heading if upstream else here.end_heading
        options = [n for n in nxt if n in graph.lanelets and n not in seen]
        options = [n for n in options if graph[n].turning <= MAX_LANE_TURN]
        if not options:
            break
        best = min(options, key=lambda n: _rank(graph, heading, n, upstream))
        seen.add(best)
        if upstream:
            chain.insert(0, best)
        else:
            chain.append(best)
        total += graph[best].length
    return chain


def _carries_priority(graph: LaneGraph, rule: YieldRule, feeder: int) -> bool:
    """Whether ``feeder`` is the priority road of ``rule`` (module docstring)."""
    chain = lane_chain(graph, feeder, PRIORITY_REACH, upstream=True)
    if any(c in rule.priority_ids for c in chain):
        return True
    return rule.kind == "sign" and not any(_yields(graph, c) for c in chain)


def _crossing(graph: LaneGraph, route: list[int], i_yield: int, i_merge: int, feeder_chain):
    """(route lanelet, crossed lanelet, point) of the first crossing conflict, or None."""
    merge_point = Point(graph[route[i_merge]].centre[0])
    exempt = set(route) | set(feeder_chain)
    for lid in route[i_yield + 1 : i_merge]:
        line = graph[lid].centre_line
        ends = [Point(graph[lid].centre[0]), Point(graph[lid].centre[-1]), merge_point]
        for other in graph.lanelets.values():
            if other.id in exempt or _yields(graph, other.id):
                continue
            if not line.intersects(other.centre_line):
                continue
            hit = line.intersection(other.centre_line)
            for g in getattr(hit, "geoms", [hit]):
                p = g if isinstance(g, Point) else g.representative_point()
                if min(p.distance(e) for e in ends) > JOINT_TOLERANCE:
                    return lid, other.id, (p.x, p.y)
    return None


def _beside(graph: LaneGraph, merge_id: int, exclude: set[int]) -> list[tuple]:
    """The lanelets crossed by the normal through the merge lanelet's first point within
    ``OPPOSITE_REACH`` on either side: (distance [m] rounded to 0.1, turning [rad], id, side
    (+1 left, −1 right), same direction (True) or reverse (False)), nearest first; lanelets
    driven neither way (beyond ``OPPOSITE_ANGLE``) are left out."""
    merge = graph[merge_id]
    p0, h = merge.centre[0], merge.start_heading
    normal = np.array([-np.sin(h), np.cos(h)])
    found = []
    for side in (1, -1):
        ray = LineString([p0, p0 + side * OPPOSITE_REACH * normal])
        for ll in graph.lanelets.values():
            if ll.id in exclude or not ray.intersects(ll.centre_line):
                continue
            hit = ray.intersection(ll.centre_line)
            pt = hit if isinstance(hit, Point) else next(iter(getattr(hit, "geoms", [hit])))
            pt = pt if isinstance(pt, Point) else pt.representative_point()
            u = ll.centre_line.project(pt)
            a = np.asarray(ll.centre_line.interpolate(max(u - 0.5, 0.0)).coords[0])
            b = np.asarray(ll.centre_line.interpolate(min(u + 0.5, ll.length)).coords[0])
            heading = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
            for same, ref in ((True, h), (False, h + np.pi)):
                if angle_between(heading, ref) <= OPPOSITE_ANGLE:
                    found.append((round(pt.distance(Point(p0)), 1), ll.turning, ll.id, side,
                                  same))  # fmt: skip
    return sorted(found)


def _opposite_at(graph: LaneGraph, merge_id: int, exclude: set[int]) -> tuple[int, int] | None:
    """(lanelet, side) of the lane driven opposite to the merge lanelet's start: the nearest
    centre line crossed by the normal through its first point within ``OPPOSITE_REACH`` on
    either side (side +1: left, −1: right) whose heading there is the reverse within
    ``OPPOSITE_ANGLE``, the straightest where several are as near; None if there is none."""
    found = [f for f in _beside(graph, merge_id, exclude) if not f[4]]
    if not found:
        return None
    _, _, lid, side, _ = found[0]
    return lid, side


def _parallel_at(graph: LaneGraph, merge_id: int, exclude: set[int]) -> list[int]:
    """The other lanes of the target lane's direction at the merge point (module docstring):
    on each side, the lanelets of the same direction crossed by the normal through the merge
    lanelet's first point before the first lane driven the other way, each at least half the
    merge lanelet's width beside the one before (an overlapping lanelet is no lane beside it;
    of several as near the straightest), at most ``MAX_PARALLEL`` on each side."""
    half = 0.5 * graph[merge_id].width_start
    out = []
    hits = _beside(graph, merge_id, exclude)
    for side in (1, -1):
        last, n = 0.0, 0
        for dist, _, lid, on, same in hits:
            if on != side or dist - last < half:
                continue
            if not same or n == MAX_PARALLEL:
                break
            out.append(lid)
            last, n = dist, n + 1
    return out


def find_merge(graph: LaneGraph, route: list[int], target_upstream: float = 200.0) -> YieldMerge:
    """The yield-then-merge junction of the ego ``route`` (lanelet ids along successors), or
    :class:`NotAMerge` naming the lanelet and the reason (module docstring)."""
    src = graph.source
    i_yield = next((i for i, lid in enumerate(route) if _yields(graph, lid)), None)
    if i_yield is None:
        raise NotAMerge("no yield", f"{src}: the route {route[0]} → {route[-1]} has no yield "
                        "or stop sign (no right_of_way element or sign names its "
                        "lanelets)")  # fmt: skip
    rules = graph.yields_at(route[i_yield])
    if all(r.kind == "all_way_stop" for r in rules):
        raise NotAMerge("all-way stop", f"{src}: lanelet {route[i_yield]} is part of an all-way "
                        "stop (only a yield to a priority road is supported)")  # fmt: skip
    rules = [r for r in rules if r.kind != "all_way_stop"]
    if graph[route[i_yield]].traffic_light and not any(r.fallback for r in rules):
        raise NotAMerge("traffic light", f"{src}: a traffic light regulates lanelet "
                        f"{route[i_yield]} (only a yield to a priority road is "
                        "supported)")  # fmt: skip
    interior = 0.0
    for k in range(i_yield + 1, len(route)):
        here = graph[route[k]]
        feeders = [p for p in here.predecessors if p != route[k - 1] and p in graph.lanelets]
        if feeders:
            priority = [(r, f) for r in rules for f in feeders if _carries_priority(graph, r, f)]
            if not priority:
                raise NotAMerge("priority yields", f"{src}: the road the route joins at lanelet "
                                f"{here.id} yields too (its lanelets {sorted(feeders)} carry no "
                                "priority)")  # fmt: skip
            rule, feeder = min(priority, key=lambda rf: graph[rf[1]].turning)
            chain = lane_chain(graph, feeder, target_upstream, upstream=True)
            cross = _crossing(graph, route, i_yield, k, chain)
            if cross is not None:
                a, b, (x, y) = cross
                raise NotAMerge("crossing", f"{src}: route lanelet {a} crosses lanelet {b} of "
                                f"the priority road at ({x:.1f}, {y:.1f}) before merging: "
                                "crossings are not supported yet")  # fmt: skip
            opp = _opposite_at(graph, route[k], set(route) | set(chain))
            opp_chain: list[int] = []
            side = 0
            if opp is not None:
                opp, side = opp
                up = lane_chain(graph, opp, target_upstream, upstream=True)
                down = lane_chain(graph, opp, target_upstream, upstream=False)
                opp_chain = up + down[1:]
            taken = set(route) | set(chain) | set(opp_chain)
            parallel = []
            for lid in _parallel_at(graph, route[k], taken):
                up = lane_chain(graph, lid, target_upstream, upstream=True)
                down = lane_chain(graph, lid, target_upstream, upstream=False)
                parallel.append(tuple(up + down[1:]))
            return YieldMerge(tuple(route), i_yield, k, rule, feeder, tuple(chain),
                              tuple(opp_chain), side, tuple(parallel))  # fmt: skip
        interior += here.length
        if k - i_yield > MAX_INTERIOR or interior > MAX_INTERIOR_LENGTH:
            break
    raise NotAMerge("no merge", f"{src}: the route does not merge into another road after its "
                    f"yield lanelet {route[i_yield]} (only merging is supported)")  # fmt: skip


@dataclass(frozen=True)
class YieldRoute:
    """A yield route of a map: ``route`` (lanelet ids: from an approach through the yield and
    the junction to past the merge), and either the ``merge`` or the ``reason`` it does not
    qualify (with the one-line ``message``)."""

    route: tuple[int, ...]
    yield_id: int
    merge: YieldMerge | None = None
    reason: str = ""
    message: str = ""


def _through_junction(graph: LaneGraph, yield_id: int) -> list[list[int]]:
    """Every chain of successors from ``yield_id`` that ends at the first lanelet with a
    predecessor off the chain (a merge), or after MAX_INTERIOR lanelets."""
    out: list[list[int]] = []

    def walk(path: list[int], length: float) -> None:
        here = graph[path[-1]]
        if len(path) > 1 and any(p != path[-2] for p in here.predecessors if p in graph.lanelets):
            out.append(path)
            return
        nxt = [n for n in here.successors if n in graph.lanelets and n not in path]
        if not nxt or len(path) > MAX_INTERIOR or length > MAX_INTERIOR_LENGTH:
            if len(path) > 1:
                out.append(path)
            return
        for n in nxt:
            walk([*path, n], length + graph[n].length)

    walk([yield_id], 0.0)
    return out


def _routable(graph: LaneGraph, route: list[int], i_yield: int, i_end: int):
    """``route`` cut so that the shortest route between its first and last lanelet is the
    route itself (what ``--route FROM TO`` gives back): the approach and the road past the
    junction are shortened, the lanelets from the yield (index ``i_yield``) to the junction's
    end (``i_end``) kept; None if no cut does."""
    for last in range(len(route) - 1, i_end - 1, -1):
        for first in range(0, i_yield + 1):
            cut = route[first : last + 1]
            if graph.route(cut[0], cut[-1]) == cut:
                return tuple(cut)
    return None


def yield_routes(graph: LaneGraph, target_upstream: float = 200.0) -> list[YieldRoute]:
    """Every yield route of the map (:class:`YieldRoute`), qualifying or not: for each lanelet
    a rule names as yielding, each way through the junction, with the approach before it
    (``APPROACH_LENGTH`` upstream, straightest chain) and the road after the merge
    (``PAST_MERGE_LENGTH``), both shortened where the shortest route between the ends would
    take another way (so its first and last ids are what to pass to ``--route``)."""
    out: list[YieldRoute] = []
    seen: set[tuple[int, ...]] = set()
    yielding = sorted({y for r in graph.rules for y in r.yield_ids if y in graph.lanelets})
    for y in yielding:
        before = lane_chain(graph, y, APPROACH_LENGTH, upstream=True)
        for path in _through_junction(graph, y):
            after = lane_chain(graph, path[-1], PAST_MERGE_LENGTH, upstream=False)
            route = _routable(graph, before[:-1] + path + after[1:], len(before) - 1,
                              len(before) - 1 + len(path) - 1)  # fmt: skip
            if route is None or route in seen:
                continue
            seen.add(route)
            try:
                merge = find_merge(graph, list(route), target_upstream)
            except NotAMerge as e:
                out.append(YieldRoute(route, y, None, e.reason, str(e)))
            else:
                out.append(YieldRoute(route, y, merge))
    return out
