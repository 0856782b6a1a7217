"""Shared assertions and junctions of the map-loader and multi-lane tests (not a test
module)."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon

from cavplan.maps.assemble import junction_from_geometry
from cavplan.road.path import ReferencePath


def assert_same_junction(j, b) -> None:
    """A junction loaded from a map file equals the built-in one ``b`` it was exported from:
    key positions (2 mm), v_sl, the route (2 mm), occluder, FOV, priority area and lanes
    (1e-2 m² of symmetric difference) and the curve radius from the centre line (5 %; the
    built-in arcs are 12.5 m)."""
    for key in ("s_stop", "s_exit", "s_pga", "target_offset"):
        assert getattr(j, key) == pytest.approx(getattr(b, key), abs=2e-3), key
    assert j.v_sl == pytest.approx(b.v_sl)
    s = np.linspace(0.0, b.ego_route.length, 400)
    assert np.max(np.hypot(*(j.ego_route.point_at(s) - b.ego_route.point_at(s)).T)) < 2e-3
    for name in ("house", "infra_fov"):
        assert getattr(j, name).symmetric_difference(getattr(b, name)).area < 1e-2, name
    assert j.priority_lanes[0].symmetric_difference(b.priority_lanes[0]).area < 1e-2
    assert j.target_lane.polygon.symmetric_difference(b.target_lane.polygon).area < 1e-2
    assert j.opposite_lane.polygon.symmetric_difference(b.opposite_lane.polygon).area < 1e-2
    assert j.params.turn_radius == pytest.approx(12.5, rel=0.05)


W = 3.5  # [m] lane width of two_lane_junction


def straight_path(y: float, x0: float = -250.0, x1: float = 150.0) -> ReferencePath:
    x = np.linspace(x0, x1, 801)
    return ReferencePath.from_polyline(np.column_stack([x, np.full_like(x, y)]), spacing=0.25)


def two_lane_junction(parallel_y: float = W, parallel_xy=None):
    """A right turn from the south into an eastbound lane (y = 0) of a two-lane road whose
    other eastbound lane is at y = ``parallel_y`` (or has the centre ``parallel_xy``); the
    route joins at (20, 0)."""
    up = np.column_stack([np.full(141, 10.0), np.linspace(-150.0, -10.0, 141)])
    a = np.linspace(np.pi, np.pi / 2, 40)[1:]  # quarter circle, radius 10, centre (20, -10)
    arc = np.column_stack([20.0 + 10.0 * np.cos(a), -10.0 + 10.0 * np.sin(a)])
    east = np.column_stack([np.linspace(20.5, 150.0, 260), np.zeros(260)])
    route = ReferencePath.from_polyline(np.vstack([up, arc, east]), spacing=0.25)
    s_exit = float(route.to_frenet(np.array([[20.0, 0.0]]))[0][0])
    s_stop = float(route.to_frenet(np.array([[10.0, -12.0]]))[0][0])
    upstream = np.column_stack([np.linspace(-250.0, 20.0, 541), np.zeros(541)])
    par = straight_path(parallel_y).xy if parallel_xy is None else parallel_xy
    return junction_from_geometry(route, s_exit, s_stop, upstream, None, W, W, Polygon(), 30.0,
                                  10.0, 120.0, "test", 1, (par,))  # fmt: skip


# The CAV's starts that derive_yield.py gave the derived Moelln file's planning problems 1 and 3
# before its start rule took the route's bends into account: (x, y [m], heading [rad]) at 8 m/s,
# wheels straight, in a bend of radius ≈ 17 m (lanelet 55141) and 0.5 m into one of ≈ 7 m
# (lanelet 54739). The shipped file no longer starts there; the closed-loop and curve-speed
# tests keep them as the hard starts they are.
MOELLN_BEND_STARTS = {1: (843.9592, -839.8662, -1.7192), 3: (985.6869, -884.7522, -1.0912)}


def moelln_bend_start(problem: int):
    """The CommonRoadCase of the shipped derived Moelln scenario with planning problem
    ``problem`` (1 or 3) started as MOELLN_BEND_STARTS has it (its goal as shipped)."""
    from commonroad.planning.planning_problem import PlanningProblem
    from commonroad.scenario.state import InitialState

    from cavplan.bench.real import PACKAGE_MAPS
    from cavplan.maps.commonroad import case_from_scenario, read_scenario

    path = PACKAGE_MAPS / "commonroad" / "DEU_Moelln-4_4_T-1.xml"
    scenario, pps = read_scenario(path)
    x, y, yaw = MOELLN_BEND_STARTS[problem]
    init = InitialState(time_step=0, position=np.array([x, y]), orientation=yaw, velocity=8.0,
                        acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    goal = pps.find_planning_problem_by_id(problem).goal
    return case_from_scenario(scenario, PlanningProblem(problem, init, goal), source=path)
