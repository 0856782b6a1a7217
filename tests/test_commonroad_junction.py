"""Any junction as a CommonRoad scenario (:mod:`cavplan.maps.commonroad_junction`): the built-in
one gives export_commonroad's lanelets; junctions from real Lanelet2 maps read back with
commonroad-io, their lanelets on the junction's lanes; an episode on a map junction written as
a solution and accepted by the drivability checker; trajectories moved into the building or off
the road rejected, against shapely's overlap of the same boxes."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import substring

with warnings.catch_warnings():  # commonroad-io's generated protobuf code warns on import
    warnings.simplefilter("ignore", DeprecationWarning)
    pytest.importorskip("commonroad.common.file_reader")
    pytest.importorskip("commonroad_dc.feasibility.feasibility_checker")
pytest.importorskip("lanelet2")

from commonroad.common.file_reader import CommonRoadFileReader  # noqa: E402
from commonroad.common.solution import CommonRoadSolutionReader, CommonRoadSolutionWriter  # noqa: E402
from commonroad_dc import pycrcc  # noqa: E402
from commonroad_dc.boundary.boundary import create_road_boundary_obstacle  # noqa: E402

from cavplan.maps.commonroad_check import check_solution  # noqa: E402
from cavplan.maps.commonroad_export import export_commonroad  # noqa: E402
from cavplan.maps.commonroad_junction import NAMES, junction_scenario, lane_bounds, solution_for
from cavplan.maps.lanelet2 import load_lanelet2  # noqa: E402
from cavplan.maps.lanelet2_export import export_lanelet2  # noqa: E402
from cavplan.planning.planner import Planner  # noqa: E402
from cavplan.road.junction import _make_lane, load_builtin  # noqa: E402
from cavplan.road.path import ReferencePath  # noqa: E402
from cavplan.sim.episode import run_episode  # noqa: E402
from cavplan.sim.scenario import BUILTIN  # noqa: E402

MAPS = Path(__file__).parent / "data" / "maps"
REAL = {
    "mapping_example": (MAPS / "lanelet2" / "mapping_example.osm", 45012, 45166),
    "autoware_intersection": (
        MAPS / "autoware" / "scenario_simulator_v2" / "intersection" / "lanelet2_map.osm", 577, 584,
    ),
}  # fmt: skip
BUILT_IN = load_builtin("occluded_yield_junction")
B_VW = 1.3211363976  # [m] rear axle to centre of CommonRoad's VW_VANAGON (the closest type)
SHIFT = 5.0  # [m] sideways shift of the rejected trajectories
TRUNCATION = 1.5e-4  # [m] commonroad-io's writer cuts coordinates after 4 decimals: < √2·1e-4


def _read(path):
    scn, pps = CommonRoadFileReader(str(path)).open()
    return scn, pps.planning_problem_dict[1]


def _lanelet(scn, ids, name):
    return scn.lanelet_network.find_lanelet_by_id(ids[name])


def _goal_area(pp):
    """The goal's rectangle (commonroad-io reads a single shape back as a ShapeGroup)."""
    area = pp.goal.state_list[0].position
    (area,) = getattr(area, "shapes", [area])
    return area


def _hausdorff(a, b) -> float:
    return LineString(a).hausdorff_distance(LineString(b))


# ------------------------------------------------------------------------------ (a) built-in


def test_the_built_in_junction_gives_export_commonroad_s_scenario(tmp_path):
    """export_commonroad (the independent reference) and junction_scenario on the built-in
    junction: the same lanelets — bounds and centre lines within 1e-6 m (Hausdorff, and the
    same end points: the same direction), links, adjacency, stop line —, the same signs,
    house, start and goal."""
    ref_ids = export_commonroad(BUILT_IN, tmp_path / "ref.xml")
    ids = junction_scenario(BUILT_IN, tmp_path / "new.xml")
    assert ids == ref_ids
    (ref, ref_pp), (new, new_pp) = _read(tmp_path / "ref.xml"), _read(tmp_path / "new.xml")
    for name in NAMES:
        a, b = _lanelet(new, ids, name), _lanelet(ref, ids, name)
        for attr in ("left_vertices", "right_vertices", "center_vertices"):
            va, vb = getattr(a, attr), getattr(b, attr)
            assert _hausdorff(va, vb) < 1e-6, (name, attr)
            assert np.abs(va[[0, -1]] - vb[[0, -1]]).max() < 1e-6, (name, attr)
        for attr in ("predecessor", "successor", "adj_left", "adj_right",
                     "adj_left_same_direction", "adj_right_same_direction"):  # fmt: skip
            assert getattr(a, attr) == getattr(b, attr), (name, attr)
        assert (a.stop_line is None) == (b.stop_line is None)
        if a.stop_line is not None:
            np.testing.assert_allclose(a.stop_line.start, b.stop_line.start, atol=1e-6)
            np.testing.assert_allclose(a.stop_line.end, b.stop_line.end, atol=1e-6)
            assert a.stop_line.traffic_sign_ref == b.stop_line.traffic_sign_ref
        assert a.traffic_signs == b.traffic_signs
    for sa, sb in zip(new.lanelet_network.traffic_signs, ref.lanelet_network.traffic_signs,
                      strict=True):  # fmt: skip
        ea, eb = sa.traffic_sign_elements, sb.traffic_sign_elements
        assert [(e.traffic_sign_element_id, e.additional_values) for e in ea] == [
            (e.traffic_sign_element_id, e.additional_values) for e in eb
        ]
    (house,), (ref_house,) = new.static_obstacles, ref.static_obstacles
    assert house.obstacle_id == ref_house.obstacle_id == 100
    np.testing.assert_allclose(house.obstacle_shape.vertices, ref_house.obstacle_shape.vertices)
    for attr in ("position", "orientation", "velocity"):
        np.testing.assert_allclose(getattr(new_pp.initial_state, attr),
                                   getattr(ref_pp.initial_state, attr), atol=1e-9)  # fmt: skip
    ga, gb = _goal_area(new_pp), _goal_area(ref_pp)
    assert ga.shapely_object.symmetric_difference(gb.shapely_object).area < 1e-9
    assert new_pp.goal.lanelets_of_goal_position == ref_pp.goal.lanelets_of_goal_position


def test_bounds_not_offset_sample_by_sample_are_resampled_at_common_stations():
    """A lane on a 20 m radius quarter circle whose left boundary has its own, coarser
    vertices (every 10th of its samples, ~2.3 m apart on the 18.25 m radius): for the piece
    [5, 25] m, bounds of equal length without repeated points, every coarse vertex of the
    piece kept on the left bound, and the mid-points off the centre line by at most half the
    coarse chords' sagitta h²/(8 · 18.25 m) (the right bound is exact)."""
    th = np.linspace(0.0, np.pi / 2, 400)
    centre = ReferencePath.from_polyline(np.column_stack([20 * np.sin(th), 20 - 20 * np.cos(th)]))
    lane = _make_lane(centre, 3.5, "arc")
    pick = slice(None, None, 10)
    coarse = ReferencePath.from_samples(lane.left.xy[pick], lane.left.heading[pick],
                                        lane.left.kappa[pick])  # fmt: skip
    lane = dataclasses.replace(lane, left=coarse)
    left, right = lane_bounds(lane, 5.0, 25.0)
    assert left.shape == right.shape and left.shape[0] >= 2
    assert np.hypot(*np.diff(left, axis=0).T).min() > 1e-6
    assert np.hypot(*np.diff(right, axis=0).T).min() > 1e-6
    station = 20.0 * np.arctan2(coarse.xy[:, 0], 20.0 - coarse.xy[:, 1])  # along the centre
    inside = coarse.xy[(station > 5.01) & (station < 24.99)]
    assert len(inside) >= 5
    assert all(LineString(left).distance(Point(p)) < 1e-9 for p in inside)
    h = np.hypot(*np.diff(coarse.xy, axis=0).T).max()
    off = max(LineString(centre.xy).distance(Point(p)) for p in 0.5 * (left + right))
    assert off <= 0.5 * h**2 / (8 * 18.25) + 1e-3


# ------------------------------------------------------------------------------ (b) real maps


@pytest.fixture(scope="module", params=list(REAL))
def real(request, tmp_path_factory):
    path = tmp_path_factory.mktemp("cr") / f"{request.param}.xml"
    j = load_lanelet2(*REAL[request.param], turning_radius=0.0)  # (the geometry, any car)
    ids = junction_scenario(j, path)
    return {"name": request.param, "j": j, "ids": ids, "path": path, "read": _read(path)}


def _expected_pieces(j) -> dict:
    """The lane centre line of each lanelet, cut with shapely (independent of the module's
    stations): route s for the ego lane, target s = s_exit + target_offset, the opposite lane
    at the merge point's projection onto its centre line."""
    ego, tgt, opp = (LineString(lane.centre.xy) for lane in
                     (j.ego_lane, j.target_lane, j.opposite_lane))  # fmt: skip
    s_m = j.s_exit + j.target_offset
    u_m = opp.project(Point(j.ego_route.point_at(np.array([j.s_exit]))[0]))
    return {
        "approach": substring(ego, 0.0, j.s_stop), "turn": substring(ego, j.s_stop, j.s_exit),
        "main_west": substring(tgt, 0.0, s_m), "main_east": substring(tgt, s_m, tgt.length),
        "opp_east": substring(opp, 0.0, u_m), "opp_west": substring(opp, u_m, opp.length),
    }  # fmt: skip


def test_a_real_map_junction_reads_back_on_its_lanes(real):
    """Read back by commonroad-io: six well-formed lanelets (bounds and centre of one length,
    ≥ 2 points, no repeated points, a valid polygon), each centre line within 0.05 m
    (Hausdorff) of its piece of the junction's lane; the links of the built-in export; the
    start b = 1.32 m ahead of the route point at 60 m; the goal on main_east."""
    j, ids = real["j"], real["ids"]
    scn, pp = real["read"]
    assert set(ids) == set(NAMES)
    expected = _expected_pieces(j)
    for name in NAMES:
        ll = _lanelet(scn, ids, name)
        n = len(ll.center_vertices)
        assert n >= 2 and len(ll.left_vertices) == len(ll.right_vertices) == n
        for v in (ll.left_vertices, ll.right_vertices, ll.center_vertices):
            assert np.hypot(*np.diff(v, axis=0).T).min() > 1e-6, name
        assert ll.polygon.shapely_object.is_valid, name
        assert LineString(ll.center_vertices).hausdorff_distance(expected[name]) < 0.05, name
    link = {n: (_lanelet(scn, ids, n).predecessor, _lanelet(scn, ids, n).successor) for n in NAMES}
    i = ids
    assert link == {"approach": ([], [i["turn"]]), "turn": ([i["approach"]], [i["main_east"]]),
                    "main_west": ([], [i["main_east"]]),
                    "main_east": ([i["main_west"], i["turn"]], []),
                    "opp_east": ([], [i["opp_west"]]),
                    "opp_west": ([i["opp_east"]], [])}  # fmt: skip
    yaw = float(j.ego_route.heading_at(np.array([60.0]))[0])
    xy = j.ego_route.point_at(np.array([60.0]))[0] + B_VW * np.array([np.cos(yaw), np.sin(yaw)])
    assert np.hypot(*(pp.initial_state.position - xy)) < TRUNCATION
    goal = _goal_area(pp)
    main_east = _lanelet(scn, ids, "main_east").polygon.shapely_object
    area = goal.shapely_object
    assert main_east.contains(area.centroid)
    assert area.intersection(main_east).area > 0.95 * area.area
    centre = np.array(area.centroid.coords[0])
    assert ids["main_east"] in scn.lanelet_network.find_lanelet_by_position([centre])[0]
    assert pp.goal.lanelets_of_goal_position == {0: [ids["main_east"]]}


def test_adjacency_only_where_the_boundaries_coincide(real):
    """Where a target and an opposite piece are adjacent, their shared boundaries lie within
    0.05 m of each other (each vertex near the other line, where they overlap); on the
    mapping example the priority road's other eastbound lane lies left of the target lane
    and the mirrored opposite lane beyond it (7.2 m), on the Autoware intersection its
    opposite lane is up to 12.8 m from it: no pair is adjacent."""
    scn, _ = real["read"]
    ids = real["ids"]
    pairs = 0
    for a, b in (("main_west", "opp_west"), ("main_east", "opp_east")):
        la, lb = _lanelet(scn, ids, a), _lanelet(scn, ids, b)
        assert (la.adj_left == ids[b]) == (lb.adj_left == ids[a])
        if la.adj_left == ids[b]:
            pairs += 1
            assert la.adj_left_same_direction is False
            line_a, line_b = LineString(la.left_vertices), LineString(lb.left_vertices)
            for p in map(Point, la.left_vertices):
                if 0.0 < line_b.project(p) < line_b.length:
                    assert line_b.distance(p) < 0.05
            assert line_a.distance(Point(lb.left_vertices[0])) < 0.05
        assert la.adj_right is None and lb.adj_right is None
    assert pairs == 0


# ------------------------------------------------------------------------------ (c) closed loop


def _with_house(j, s0=85.0, s1=120.0, gap=2.0, depth=10.0):
    """``j`` with a building right of its approach: route s ∈ [s0, s1] [m], from ``gap`` to
    ``gap + depth`` [m] outside the ego lane."""
    s = np.linspace(s0, s1, 30)
    d0, d1 = -(0.5 * j.ego_lane.width + gap), -(0.5 * j.ego_lane.width + gap + depth)
    near = j.ego_route.from_frenet(s, np.full_like(s, d0))
    far = j.ego_route.from_frenet(s[::-1], np.full_like(s, d1))
    house = Polygon(np.vstack([near, far]))
    for lane in (j.ego_lane, j.target_lane, j.opposite_lane):
        assert not house.intersects(lane.polygon), lane.name
    return dataclasses.replace(j, house=house)


def _episode(j, out):
    ep = run_episode(BUILTIN["no_traffic"], 0, Planner(j), record_frames=True)
    files = solution_for(ep, j, out)
    return {"j": j, "ep": ep, "files": files,
            "report": check_solution(files["scenario"], files["solution"])}  # fmt: skip


@pytest.fixture(scope="module")
def on_map(tmp_path_factory):
    """The mapping example's junction with a building beside the approach, no traffic."""
    j = _with_house(load_lanelet2(*REAL["mapping_example"]))
    return _episode(j, tmp_path_factory.mktemp("map"))


def _states(files):
    return CommonRoadSolutionReader.open(str(files["solution"])).planning_problem_solutions[0] \
        .trajectory.state_list  # fmt: skip


def _boxes(states, box) -> list[Polygon]:
    """The checked ego boxes (length, width) [m] around the states' positions (shapely)."""
    out = []
    for s in states:
        c, h = np.asarray(s.position), float(s.orientation)
        t, n = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
        corners = [c + a * 0.5 * box[0] * t + b * 0.5 * box[1] * n
                   for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]  # fmt: skip
        out.append(Polygon(corners))
    return out


def _off_road(scenario_xml, states, box) -> int | None:
    """The index of the first state whose box touches the road boundary commonroad_dc builds
    of the scenario's lanelets (None: none does)."""
    scn, _ = CommonRoadFileReader(str(scenario_xml)).open()
    _, boundary = create_road_boundary_obstacle(scn, method="obb_rectangles")
    return next((k for k, s in enumerate(states)
                 if boundary.collide(pycrcc.RectOBB(0.5 * box[0], 0.5 * box[1],
                                                    float(s.orientation), float(s.position[0]),
                                                    float(s.position[1])))), None)  # fmt: skip


def test_the_episode_on_a_real_map_junction_is_accepted(on_map):
    """run_episode on the mapping example's junction, written by solution_for: the checker
    accepts the executed trajectory (feasible at commonroad_dc's tolerance, no collision with
    the building), one state per 0.1 s; no box leaves commonroad_dc's road boundary of the
    lanelets; the building is obstacle 100. (On this map the planner holds the CAV at the
    yield line with no traffic — it does on the other real maps too; the next test drives
    through the turn.)"""
    r, ep, files = on_map["report"], on_map["ep"], on_map["files"]
    assert r.accepted, r
    assert r.steps == int(np.floor(ep.t[-1] / 0.1 + 1e-9)) + 1
    assert ep.outcome in ("merged", "stopped") and not ep.collision
    assert _off_road(files["scenario"], _states(files), r.box) is None
    scn, _ = CommonRoadFileReader(str(files["scenario"])).open()
    assert [o.obstacle_id for o in scn.static_obstacles] == [100]
    written = scn.static_obstacles[0].obstacle_shape.shapely_object
    assert written.hausdorff_distance(on_map["j"].house) < TRUNCATION


def test_an_episode_through_the_turn_of_a_lanelet2_map_is_accepted(tmp_path):
    """The built-in junction written as a Lanelet2 map and loaded from it (its own frame, far
    from the built-in one): the CAV merges; the checker accepts the executed trajectory
    through the turn, and no box leaves the road boundary of the lanelets."""
    osm = tmp_path / "b.osm"
    ids = export_lanelet2(BUILT_IN, osm)
    j = load_lanelet2(osm, ids["ego"], ids["main_east"])
    run = _episode(j, tmp_path / "out")
    assert run["ep"].outcome == "merged"
    assert run["report"].accepted, run["report"]
    states = _states(run["files"])
    s_end = LineString(j.ego_route.xy).project(Point(states[-1].position))
    assert s_end > j.s_pga  # the trajectory reaches past the PGA
    assert _off_road(run["files"]["scenario"], states, run["report"].box) is None


# ------------------------------------------------------------------------------ (d) rejected


def _shifted(on_map, side: float, name: str, ramp: int = 0) -> tuple[Path, list]:
    """The solution with every state moved SHIFT [m] to its left (``side`` = +1) or right
    (−1), sideways to its heading; with ``ramp`` the shift grows linearly over the first
    ``ramp`` steps."""
    sol = CommonRoadSolutionReader.open(str(on_map["files"]["solution"]))
    states = sol.planning_problem_solutions[0].trajectory.state_list
    for k, s in enumerate(states):
        h, d = float(s.orientation), side * SHIFT * min(1.0, k / ramp if ramp else 1.0)
        s.position = np.asarray(s.position) + d * np.array([-np.sin(h), np.cos(h)])
    out = on_map["files"]["solution"].parent
    CommonRoadSolutionWriter(sol).write_to_file(str(out), f"{name}.xml", overwrite=True)
    return out / f"{name}.xml", states


def test_a_trajectory_moved_into_the_building_collides(on_map):
    """Moved 5 m to the right, into the building: rejected, a collision with obstacle 100 at
    the first step at which shapely finds the same box overlapping the building."""
    path, states = _shifted(on_map, -1.0, "into_building")
    r = check_solution(on_map["files"]["scenario"], path)
    boxes = _boxes(states, r.box)
    hits = [int(s.time_step) for s, b in zip(states, boxes, strict=True)
            if b.intersects(on_map["j"].house)]  # fmt: skip
    assert hits, "independent truth: the shifted boxes do overlap the building"
    assert not r.accepted and not r.collision_free
    assert r.collision_obstacle == 100 and r.collision_step == hits[0]


def test_a_trajectory_moved_off_the_road_leaves_the_road_boundary(on_map):
    """Moved 5 m to the left (the shift growing over the first 3 s), off the road and clear of
    the building (shapely: no box overlaps it): check_solution, which checks obstacles only,
    finds no collision; the road boundary commonroad_dc builds of the lanelets is hit from the
    first step at which shapely finds a box leaving the lanelets' union, ± 1 step (the border
    is a chain of thin boxes)."""
    path, states = _shifted(on_map, 1.0, "off_road", ramp=30)
    r = check_solution(on_map["files"]["scenario"], path)
    boxes = _boxes(states, r.box)
    assert not any(b.intersects(on_map["j"].house) for b in boxes)
    assert r.collision_free
    scn, _ = CommonRoadFileReader(str(on_map["files"]["scenario"])).open()
    road = shapely.union_all([ll.polygon.shapely_object for ll in scn.lanelet_network.lanelets])
    leaving = [k for k, b in enumerate(boxes) if not road.contains(b)]
    assert leaving and 0 < leaving[0] < 30
    hit = _off_road(on_map["files"]["scenario"], states, r.box)
    assert hit is not None and abs(hit - leaving[0]) <= 1
