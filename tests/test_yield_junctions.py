"""The yield-then-merge finder (cavplan.maps.yield_junctions) and the junction built from it
(cavplan.maps.build), on public maps kept in tests/data/maps (see its SOURCES.md) and on maps
built here: junction-interior lanelets, right_of_way elements found by their members, the
priority road's chain through branches, local_x/local_y coordinates, speed limits from
regulatory elements, coarse centre lines, and the refusals (crossing, traffic light, all-way
stop, a bend too tight), each a one-line error naming the lanelet."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely

lanelet2 = pytest.importorskip("lanelet2")

from lanelet2.core import (  # noqa: E402
    AttributeMap,
    GPSPoint,  # noqa: E402
    Lanelet,
    LaneletMap,
    LineString3d,
    Point3d,
    RightOfWay,
    SpeedLimit,
    TrafficSignsWithType,
    getId,
)
from lanelet2.io import Origin  # noqa: E402
from lanelet2.projection import LocalCartesianProjector  # noqa: E402
from shapely.geometry import LineString, Point  # noqa: E402

from cavplan.maps.any_map import read_lane_graph, route_junction  # noqa: E402
from cavplan.maps.errors import MapError  # noqa: E402
from cavplan.maps.lanelet2 import load_lanelet2_report, read_lanelet2  # noqa: E402
from cavplan.maps.yield_junctions import NotAMerge, find_merge, yield_routes  # noqa: E402

DATA = Path(__file__).parent / "data" / "maps"
EXAMPLE = DATA / "lanelet2" / "mapping_example.osm"
DESIGNER = DATA / "lanelet2" / "traffic_priority_lanelets_utm.osm"
TIER4 = DATA / "autoware" / "scenario_simulator_v2" / "intersection" / "lanelet2_map.osm"
KASHIWA = DATA / "autoware" / "scenario_simulator_v2" / "kashiwanoha_map" / "lanelet2_map.osm"
AUTOWARE = DATA / "autoware" / "autoware_core" / "intersection" / "lanelet2_map.osm"
ORIGIN = (49.0, 8.4)


def _qualifying(path) -> dict[tuple[int, int], object]:
    graph = read_lane_graph(path)
    return {(r.route[0], r.route[-1]): r for r in yield_routes(graph) if r.merge is not None}


# ------------------------------------------------------------------------------ public maps


def test_lanelet2_example_merges_through_four_junction_interior_lanelets():
    """Lanelet2's example map: the right turn 45012 → 45166 passes the yield lanelet 45016 and
    four interior lanelets before the lanelet where the priority road joins (45166, whose
    predecessors in the file are the route's 45118 and the priority road's 45116); the
    right_of_way 45230 is the junction's fallback for lights out of order, which the report
    says."""
    graph = read_lanelet2(EXAMPLE)
    merge = find_merge(graph, graph.route(45012, 45166))
    assert merge.route[merge.i_yield] == 45016
    assert merge.interior == (45020, 45024, 45028, 45118)
    assert merge.route[merge.i_merge] == 45166 and merge.feeder == 45116
    assert set(graph[45166].predecessors) == {45118, 45116}
    assert merge.rule.id == 45230 and merge.rule.fallback
    j, report = route_junction(graph, 45012, 45166)
    assert any("fallback right of way 45230" in n for n in report.notes)
    assert report.stop_source == "the stop line of rule 45230"


def test_the_target_lane_is_the_lane_the_route_joins_on_a_two_lane_road():
    """The example's priority road has two eastbound lanes (45116 and 45114 beside it): the
    target lane is the one the route joins; the merge point lies on its centre line, and the
    other lane's centre is a lane width away (independently: lanelet 45114's centre line)."""
    graph = read_lanelet2(EXAMPLE)
    merge = find_merge(graph, graph.route(45012, 45166))
    assert 45116 in merge.target_chain and 45114 not in merge.target_chain
    j, _ = route_junction(graph, 45012, 45166)
    p = j.ego_route.point_at([j.s_exit])
    _, d = j.target_lane.centre.to_frenet(p)
    assert abs(d[0]) < 0.25
    other = LineString(graph[45114].centre).distance(LineString(j.target_lane.centre.xy[:10]))
    assert other > 2.5


@pytest.mark.parametrize(
    ("path", "route", "beside", "side"),
    [(EXAMPLE, (45012, 45166), 45114, 1), (TIER4, (577, 584), 581, -1)],
)
def test_the_other_lane_of_a_two_lane_priority_road_is_found_beside_the_target_lane(
    path, route, beside, side
):
    """Two lanes of the target lane's direction (the example's eastbound 45116 / 45114;
    tier4's 575 / 581, left-hand traffic): the other one is a parallel lane on its side, its
    centre where the map's lanelet is (independently: the distance of the merge point to that
    lanelet's centre line), and no mirrored opposite lane lies on it."""
    graph = read_lanelet2(path)
    merge = find_merge(graph, graph.route(*route))
    assert len(merge.parallel_chains) == 1 and beside in merge.parallel_chains[0]
    assert not set(merge.parallel_chains[0]) & set(merge.target_chain)
    j, _ = route_junction(graph, *route, turning_radius=0.0)  # (tier4 turns tighter than the car)
    (par,) = j.parallel_lanes
    p = j.ego_route.point_at([j.s_exit])
    _, d = j.target_lane.centre.to_frenet(par.centre.point_at(par.centre.to_frenet(p)[0]))
    expected = LineString(graph[beside].centre).distance(Point(p[0]))
    assert side * d[0] == pytest.approx(expected, abs=0.3)
    _, d_opp = j.target_lane.centre.to_frenet(
        j.opposite_lane.centre.point_at(j.opposite_lane.centre.to_frenet(p)[0])
    )
    assert side * d_opp[0] > side * d[0] + 2.5  # beyond it


def test_the_priority_road_chain_takes_the_priority_branch():
    """tier4's intersection: upstream of the merge, lanelet 573 of the priority road has two
    predecessors (in the file): 570 of the same road and 661, another approach's lane that
    yields (a right_of_way names it) — the chain takes 570 although 661 turns less."""
    graph = read_lanelet2(TIER4)
    assert set(graph[573].predecessors) == {570, 661}
    assert graph[661].turning < graph[570].turning and graph.yields_at(661)
    merge = find_merge(graph, graph.route(577, 584))
    assert 573 in merge.target_chain and 570 in merge.target_chain
    assert 661 not in merge.target_chain


def test_the_priority_road_reaches_the_infrastructure_view():
    """The example's priority road is shorter upstream than the infrastructure's 85 m: it is
    continued straight, and the report says so."""
    j, report = route_junction(read_lanelet2(EXAMPLE), 45012, 45166)
    assert j.ego_to_target(j.s_exit) >= 85.0
    assert any("priority road is continued" in n for n in report.notes)


def test_crossings_are_refused_naming_both_lanelets():
    """The example's left turn 45012 → 45150 crosses the priority road before it merges: a
    one-line refusal naming the route's lanelet and the crossed one."""
    graph = read_lanelet2(EXAMPLE)
    with pytest.raises(NotAMerge) as err:
        find_merge(graph, graph.route(45012, 45150))
    msg = str(err.value)
    assert err.value.reason == "crossing" and "\n" not in msg
    assert "route lanelet 45032 crosses lanelet 45110" in msg


def test_a_right_of_way_no_lanelet_references_is_found_by_its_members():
    """commonroad-scenario-designer's test map: its right_of_way relation −1775403 is no
    lanelet's regulatory_element member (checked in the XML), yet the route yielding under it
    qualifies."""
    root = ET.parse(DESIGNER).getroot()
    refs = {m.get("ref") for r in root.iter("relation") for m in r.iter("member")
            if m.get("role") == "regulatory_element"}  # fmt: skip
    assert "-1775403" not in refs
    merge = _qualifying(DESIGNER)[(-1775240, -1775247)].merge
    assert merge.rule.id == -1775403 and merge.route[merge.i_yield] == -1775240


def test_local_x_local_y_coordinates_are_the_nodes_tags():
    """tier4's intersection map (Autoware format, local_x/local_y on every node): the merge
    point is the middle of lanelet 578's first bound points as the XML's local_x/local_y give
    them (independent parse), not the lat/lon projection."""
    root = ET.parse(TIER4).getroot()
    local = {}
    for n in root.iter("node"):
        tags = {t.get("k"): t.get("v") for t in n.iter("tag")}
        local[n.get("id")] = (float(tags["local_x"]), float(tags["local_y"]))
    ways = {w.get("id"): [nd.get("ref") for nd in w.iter("nd")] for w in root.iter("way")}
    rel = next(r for r in root.iter("relation") if r.get("id") == "578")
    bounds = {m.get("role"): ways[m.get("ref")] for m in rel.iter("member")}
    first = np.mean([local[bounds["left"][0]], local[bounds["right"][0]]], axis=0)
    j, report = load_lanelet2_report(TIER4, 577, 584, turning_radius=0.0)  # (the map's only)
    p = j.ego_route.point_at([j.s_exit])[0]
    assert np.hypot(*(p - first)) < 0.3
    assert "local_x/local_y" in report.notes[0]
    j_ll, _ = load_lanelet2_report(TIER4, 577, 584, coordinates="latlon", turning_radius=0.0)
    assert np.hypot(*(j_ll.ego_route.point_at([j_ll.s_exit])[0] - first)) > 1000.0


def test_a_traffic_light_is_refused_naming_the_lanelet():
    """Autoware's test intersection: every yield lanelet has a traffic light (no fallback), so
    no route qualifies, each refusal naming its lanelet."""
    routes = yield_routes(read_lane_graph(AUTOWARE))
    lights = [r for r in routes if r.reason == "traffic light"]
    assert lights and all(r.merge is None for r in routes)
    assert all(f"lanelet {r.yield_id}" in r.message for r in lights)


def test_a_bend_tighter_than_half_the_lane_names_the_lanelet_and_position():
    """Kashiwanoha: the priority road turns a corner of about 1.4 m radius upstream of the
    merge, which no lane of 3 m fits: the error names a lanelet of the priority road and the
    position."""
    with pytest.raises(MapError) as err:
        load_lanelet2_report(KASHIWA, 34981, 34690)
    msg = str(err.value)
    graph = read_lanelet2(KASHIWA)
    chain = find_merge(graph, graph.route(34981, 34690)).target_chain
    named = re.search(r"lanelet (-?\d+) at s = [\d.]+ m: the centre line bends with radius", msg)
    assert named and int(named.group(1)) in chain and "\n" not in msg


# ------------------------------------------------------------------------------ maps built here

R, W = 10.0, 3.5  # turn radius, lane width [m]


def _pt(x, y):
    return Point3d(getId(), float(x), float(y), 0.0)


def _ls(points, kind="line_thin"):
    return LineString3d(getId(), points, AttributeMap({"type": kind, "subtype": "solid"}))


def _ll(left, right, **tags):
    return Lanelet(getId(), left, right, AttributeMap({"type": "lanelet", "subtype": "road",
                                                       **tags}))  # fmt: skip


def _junction_map(path, *, interior=2, steps=60, speed_element=None, reference=True,
                  branch=False, local=False, opposite_turn=False):  # fmt: skip
    """A yield T junction: an approach north along x = −R (yield lanelet), a right quarter turn
    of radius R split into ``interior`` lanelets with ``steps`` vertices over the 90°, into
    the eastbound lane (centre y = −W/2) at (0, −W/2); the priority road from x = −100;
    ``branch``: a second approach's left-turn lanelet joins the priority road 40 m upstream
    (a lanelet with two predecessors); ``speed_element``: a speed_limit regulatory element on
    the merge lanelet with that sign_type; ``reference``: the lanelets reference the
    right_of_way; ``opposite_turn``: the westbound lane is split at x = 20 m, where a lanelet
    turning 45° left leaves it. Returns (approach, merge lanelet) ids."""
    cy = -W / 2 - R

    def arc(r, th):
        return [_pt(r * np.cos(t), cy + r * np.sin(t)) for t in th]

    a_l0, a_r0 = _pt(-R - W / 2, cy - 50.0), _pt(-R + W / 2, cy - 50.0)
    th = np.linspace(np.pi, np.pi / 2, steps + 1)
    outer, inner = arc(R + W / 2, th), arc(R - W / 2, th)
    approach = _ll(_ls([a_l0, outer[0]]), _ls([a_r0, inner[0]]))
    cuts = np.linspace(0, steps, interior + 1).round().astype(int)
    pairs = zip(cuts[:-1], cuts[1:], strict=True)
    turns = [_ll(_ls(outer[a : b + 1]), _ls(inner[a : b + 1])) for a, b in pairs]
    m_l, m_r = outer[-1], inner[-1]
    w_l, w_r = _pt(-40.0, 0.0), _pt(-40.0, -W)
    far = _ll(_ls([_pt(-100.0, 0.0), w_l]), _ls([_pt(-100.0, -W), w_r]))
    near = _ll(_ls([w_l, m_l]), _ls([w_r, m_r]))
    tags = {} if speed_element else {"speed_limit": "50"}
    merge = _ll(_ls([m_l, _pt(100.0, 0.0)]), _ls([m_r, _pt(100.0, -W)]), **tags)
    opposite = _ll(_ls([_pt(100.0, 0.0), _pt(-100.0, 0.0)]),
                   _ls([_pt(100.0, W), _pt(-100.0, W)]))  # fmt: skip
    lanelets = [approach, *turns, far, near, merge, opposite]
    if opposite_turn:
        j_l, j_r = _pt(20.0, 0.0), _pt(20.0, W)
        east = _ll(_ls([_pt(100.0, 0.0), j_l]), _ls([_pt(100.0, W), j_r]))
        opposite = _ll(_ls([j_l, _pt(-100.0, 0.0)]), _ls([j_r, _pt(-100.0, W)]))
        d = 30.0 / np.sqrt(2.0)  # 30 m away to the south-west
        away = _ll(_ls([j_l, _pt(20.0 - d, -d)]), _ls([j_r, _pt(20.0 - d - W, -d + W)]))
        lanelets = [approach, *turns, far, near, merge, east, opposite, away]
    if branch:  # from the south at x = −60: a right turn into the eastbound lane at x = −40
        c2 = (-40.0, -W / 2 - 20.0)
        th2 = np.linspace(np.pi, np.pi / 2, 31)
        o2 = [_pt(c2[0] + (20.0 + W / 2) * np.cos(t), c2[1] + (20.0 + W / 2) * np.sin(t))
              for t in th2]  # fmt: skip
        i2 = [_pt(c2[0] + (20.0 - W / 2) * np.cos(t), c2[1] + (20.0 - W / 2) * np.sin(t))
              for t in th2]  # fmt: skip
        o2[-1], i2[-1] = w_l, w_r
        lanelets.append(_ll(_ls(o2), _ls(i2)))
    stop = _ls([outer[0], inner[0]], kind="stop_line")
    attrs = AttributeMap({"type": "regulatory_element", "subtype": "right_of_way"})
    row = RightOfWay(getId(), attrs, [near, opposite], [approach], stop)
    if speed_element:
        sl = SpeedLimit(getId(), AttributeMap({"type": "regulatory_element",
                                               "subtype": "speed_limit",
                                               "sign_type": speed_element}),
                        TrafficSignsWithType([]))  # fmt: skip
        merge.addRegulatoryElement(sl)
    if reference:
        for lanelet in (approach, near, opposite):
            lanelet.addRegulatoryElement(row)
    m = LaneletMap()
    for lanelet in lanelets:
        m.add(lanelet)
    if not reference:
        m.add(row)
    lanelet2.io.write(str(path), m, LocalCartesianProjector(Origin(*ORIGIN)))
    if local:  # as INTERACTION files have it: local_x/local_y on every node, lat = lon = 0
        tree = ET.parse(path)
        proj = LocalCartesianProjector(Origin(*ORIGIN))
        for n in tree.getroot().iter("node"):
            xy = proj.forward(GPSPoint(float(n.get("lat")), float(n.get("lon"))))
            x, y = xy.x + 5000.0, xy.y - 3000.0  # the local frame: shifted by (5 km, −3 km)
            for k, v in (("local_x", x), ("local_y", y)):
                ET.SubElement(n, "tag", k=k, v=f"{v:.4f}")
            n.set("lat", "0.0"), n.set("lon", "0.0")
        tree.write(path)
    return approach.id, merge.id


@pytest.mark.parametrize("interior", [1, 2, 3])
def test_any_number_of_interior_lanelets_gives_the_same_junction(tmp_path, interior):
    """The turn split into 1, 2 or 3 lanelets: the same merge point (s = 50 + πR/2 on the map's
    route, by hand) and yield line (the stop line at the turn's start, s = 50)."""
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, interior=interior)
    j, report = load_lanelet2_report(path, a, m, origin=ORIGIN, approach=None)
    assert len(report.merge.interior) == interior
    assert j.s_exit == pytest.approx(50.0 + np.pi * R / 2, abs=0.05)
    assert j.s_stop == pytest.approx(50.0, abs=0.05)


def test_an_unreferenced_right_of_way_is_found(tmp_path):
    """The right_of_way element is in the map but no lanelet references it."""
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, reference=False)
    assert "regulatory_element" not in {mem.get("role") for mem in ET.parse(path).iter("member")}
    j, report = load_lanelet2_report(path, a, m, origin=ORIGIN)
    assert report.merge.rule.kind == "right_of_way"


def test_the_chain_passes_a_branch_straight(tmp_path):
    """A right-turning lanelet of another approach joins the priority road 40 m upstream of the
    merge: the chain goes on along the straight lanelet to x = −100 (60 m more), not into the
    turn."""
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, branch=True)
    graph = read_lanelet2(path, ORIGIN)
    merge = find_merge(graph, graph.route(a, m))
    first = graph[merge.target_chain[0]]
    assert first.turning < np.radians(5.0)
    assert first.centre[0][0] == pytest.approx(-100.0, abs=0.1)


def test_the_opposite_lane_goes_on_straight_past_a_turn(tmp_path):
    """The westbound lane passes a lanelet turning 45° off it 20 m east of the merge point: the
    opposite lane's chain takes the straight lanelet, not the turn."""
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, opposite_turn=True)
    graph = read_lanelet2(path, ORIGIN)
    merge = find_merge(graph, graph.route(a, m))
    assert len(merge.opposite_chain) == 2
    assert all(graph[lid].turning < np.radians(1.0) for lid in merge.opposite_chain)
    assert graph[merge.opposite_chain[-1]].centre[-1][0] == pytest.approx(-100.0, abs=0.1)
    assert merge.opposite_side == 1


@pytest.mark.parametrize(
    ("sign_type", "kmh"), [("40 km/h", 40.0), ("25 mph", 40.2336), ("70", 70.0)]
)
def test_a_speed_limit_element_sets_v_sl(tmp_path, sign_type, kmh):
    """A speed_limit regulatory element on the merge lanelet (no tag): its sign_type."""
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, speed_element=sign_type)
    j, report = load_lanelet2_report(path, a, m, origin=ORIGIN)
    assert j.v_sl * 3.6 == pytest.approx(kmh, rel=1e-6)
    assert "speed_limit element" in report.speed_source


def test_without_a_speed_limit_the_default_is_said(tmp_path):
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, speed_element=None)
    tree = ET.parse(path)
    for tag in tree.getroot().iter("tag"):
        if tag.get("k") == "speed_limit":
            tag.set("k", "note")
    tree.write(path)
    j, report = load_lanelet2_report(path, a, m, origin=ORIGIN, default_speed_kmh=20.0)
    assert j.v_sl * 3.6 == pytest.approx(20.0)
    assert report.speed_source.startswith("no speed limit in the map")


def test_coarse_centre_lines_load_within_the_bound(tmp_path):
    """The quarter turn drawn with 4 vertices (22.5° steps): the route loads, stays within
    0.2 m (+ the sampling's 1 %) of the map's centre line (symmetric Hausdorff distance over the
    turn, shapely) and bends nowhere tighter than half the lane width."""
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, interior=1, steps=4)
    j, _ = load_lanelet2_report(path, a, m, origin=ORIGIN, approach=None)
    graph = read_lanelet2(path, ORIGIN)
    route = graph.route(a, m)
    turn = LineString(graph[route[1]].centre)
    mine = LineString(j.ego_route.xy[(j.ego_route.s > 50.0) & (j.ego_route.s < j.s_exit)])
    assert shapely.hausdorff_distance(mine, turn, densify=0.01) <= 0.2 * 1.02 + 1e-6
    assert np.max(np.abs(j.ego_route.kappa)) * 0.5 * W < 1.0


def test_local_coordinates_of_a_map_built_here(tmp_path):
    """The same junction with local_x/local_y tags and lat = lon = 0 (which collapsed the map
    before): it loads in the tags' frame (the merge point at (5000, −3000 − W/2) m) with the
    same merge-point distance as the original."""
    path = tmp_path / "j.osm"
    a, m = _junction_map(path, local=True)
    j, report = load_lanelet2_report(path, a, m, approach=None)
    assert j.s_exit == pytest.approx(50.0 + np.pi * R / 2, abs=0.05)
    merge = j.ego_route.point_at([j.s_exit])[0]
    assert merge == pytest.approx([5000.0, -3000.0 - W / 2], abs=0.05)
    assert "local_x/local_y" in report.notes[0]


@pytest.mark.parametrize("path", [EXAMPLE, DESIGNER, TIER4, KASHIWA, AUTOWARE],
                         ids=lambda p: p.parent.name)  # fmt: skip
def test_a_listed_route_is_what_its_from_and_to_give_back(path):
    """Every route `cavplan junctions` lists is the shortest route between its first and
    last lanelet, so `--route FROM TO` gives the junction (or the refusal) listed."""
    graph = read_lane_graph(path)
    routes = yield_routes(graph)
    assert routes
    for r in routes:
        assert graph.route(r.route[0], r.route[-1]) == list(r.route)
        if r.merge is not None:
            assert find_merge(graph, graph.route(r.route[0], r.route[-1])) == r.merge


@pytest.mark.parametrize("style", ["interaction", "autoware"])
def test_a_real_map_in_interaction_and_autoware_coordinates(tmp_path, style):
    """INTERACTION's maps give lat/lon as the UTM projection with the origin (0, 0) of their
    local x/y (their own loaders read them with ``UtmProjector(Origin(0, 0))``); Autoware's
    give every node ``local_x``/``local_y`` tags (its local projector). Neither kind of public
    map holds a route the default CAV can drive (INTERACTION's cannot be redistributed; tier4's
    and Autoware's test junctions are too tight or signalised), so Lanelet2's example map is
    written both ways here: the route 45012 → 45166 gives the same junction (INTERACTION: up to
    the projections' scale error, UTM's 0.9996–1.001 near zone 31's edge on the equator)."""
    from lanelet2.core import BasicPoint3d
    from lanelet2.projection import UtmProjector

    tree = ET.parse(EXAMPLE)
    here = LocalCartesianProjector(Origin(49.0034565, 8.4242759))
    utm = UtmProjector(Origin(0.0, 0.0))
    for n in tree.getroot().iter("node"):
        p = here.forward(GPSPoint(float(n.get("lat")), float(n.get("lon"))))
        if style == "interaction":
            g = utm.reverse(BasicPoint3d(p.x + 1000.0, p.y + 1000.0, 0.0))
            n.set("lat", f"{g.lat:.12f}"), n.set("lon", f"{g.lon:.12f}")
        else:  # local_x/local_y in a frame shifted by (3 km, −2 km); lat/lon left as they are
            for k, v in (("local_x", p.x + 3000.0), ("local_y", p.y - 2000.0)):
                ET.SubElement(n, "tag", k=k, v=f"{v:.4f}")
    path = tmp_path / f"{style}.osm"
    tree.write(path)
    graph = read_lanelet2(path)
    if style == "autoware":
        assert any("local_x/local_y" in note for note in graph.notes)
        assert float(np.mean([ll.centre[0, 0] for ll in graph.lanelets.values()])) > 2000.0
    mine, _ = route_junction(graph, 45012, 45166)
    ref, _ = route_junction(read_lanelet2(EXAMPLE), 45012, 45166)
    rel = 2e-3 if style == "interaction" else 1e-6
    for name in ("s_stop", "s_exit", "s_pga", "target_offset"):
        assert getattr(mine, name) == pytest.approx(getattr(ref, name), rel=rel, abs=1e-6), name
    assert mine.ego_route.length == pytest.approx(ref.ego_route.length, rel=rel)
    assert len(mine.parallel_lanes) == len(ref.parallel_lanes) == 1
