"""CommonRoad scenarios: the built-in junction exported and read back; a yield T junction built
here with the commonroad-io API (hand geometry, the vehicles' merge times), driven in closed
loop, its executed trajectory written as a solution and accepted by the drivability checker;
solutions the checker must reject; malformed files (one-line errors, exit code 2)."""

from __future__ import annotations

import warnings
from dataclasses import asdict

import numpy as np
import pytest

with warnings.catch_warnings():  # commonroad-io's generated protobuf code warns on import
    warnings.simplefilter("ignore", DeprecationWarning)
    pytest.importorskip("commonroad.common.file_reader")
    pytest.importorskip("commonroad_dc.feasibility.feasibility_checker")

import typer  # noqa: E402
from commonroad.common.file_reader import CommonRoadFileReader  # noqa: E402
from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile  # noqa: E402
from commonroad.common.solution import CommonRoadSolutionReader, CommonRoadSolutionWriter  # noqa: E402
from commonroad.common.util import Interval  # noqa: E402
from commonroad.geometry.shape import Polygon, Rectangle  # noqa: E402
from commonroad.planning.goal import GoalRegion  # noqa: E402
from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet  # noqa: E402
from commonroad.prediction.prediction import TrajectoryPrediction  # noqa: E402
from commonroad.scenario.lanelet import Lanelet, LaneletType, LineMarking, StopLine  # noqa: E402
from commonroad.scenario.obstacle import (  # noqa: E402
    DynamicObstacle,
    EnvironmentObstacle,
    ObstacleType,
    StaticObstacle,
)
from commonroad.scenario.scenario import Location, Scenario, ScenarioID, Tag  # noqa: E402
from commonroad.scenario.state import CustomState, InitialState, KSState  # noqa: E402
from commonroad.scenario.traffic_sign import (  # noqa: E402
    TrafficSign,
    TrafficSignElement,
    TrafficSignIDGermany,
)
from commonroad.scenario.trajectory import Trajectory  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from cavplan.cli.check import check  # noqa: E402
from cavplan.maps.commonroad import (  # noqa: E402
    MapError,
    case_from_scenario,
    closest_vehicle_type,
    load_commonroad,
)
from cavplan.maps.commonroad_check import check_solution  # noqa: E402
from cavplan.maps.commonroad_export import export_commonroad, write_solution  # noqa: E402
from cavplan.metrics.episode import episode_metrics  # noqa: E402
from cavplan.road.junction import load_builtin  # noqa: E402
from cavplan.sim.commonroad_traffic import (  # noqa: E402
    case_scenario,
    commonroad_scenarios,
    default_traffic,
    scenario_start,
)
from cavplan.sim.episode import run_episode  # noqa: E402
from cavplan.studies.campaign import make_planner  # noqa: E402
from junction_checks import assert_same_junction  # noqa: E402

BUILT_IN = load_builtin("occluded_yield_junction")
R, APPROACH, W, WEST, EAST = 10.0, 50.0, 3.5, 150.0, 100.0  # [m] T junction dimensions
V_A, X_A = 8.33, -91.63  # car A: constant speed [m/s] from x [m]; 4 s of trajectory
V_B, X_B, DEC_B = 9.0, -120.0, 0.05  # car B: from x [m] at V_B [m/s], braking DEC_B [m/s²]
V_C, X_C = 8.0, 60.0  # car C on the opposite lane (westbound) from x [m]
B_VW = 1.3211363976  # [m] rear axle to centre of CommonRoad's VW_VANAGON (the closest type)


def _write(path, scn, pps):
    writer = CommonRoadFileWriter(scn, pps, author="test", affiliation="test", source="test",
                                  tags={Tag.URBAN}, location=Location())  # fmt: skip
    writer.write_to_file(str(path), OverwriteExistingFile.ALWAYS)


def _lanelet(lid, left, right, **kw):
    left, right = np.asarray(left, float), np.asarray(right, float)
    return Lanelet(left, 0.5 * (left + right), right, lid, lanelet_type={LaneletType.URBAN}, **kw)


def _line(x0, x1, y):
    return [(x0, y), (x1, y)]


def _state(k, x, y, yaw, v, cls=CustomState):
    return cls(time_step=k, position=np.array([x, y]), orientation=yaw, velocity=v)


def _car(oid, xs, ys, yaw, vs, dt=0.1):
    """A dynamic obstacle (4.5 m × 1.8 m) along the sampled positions and speeds."""
    init = InitialState(
        time_step=0,
        position=np.array([xs[0], ys[0]]),
        orientation=yaw,
        velocity=vs[0],
        acceleration=0.0,
        yaw_rate=0.0,
        slip_angle=0.0,
    )
    states = [_state(k, xs[k], ys[k], yaw, vs[k]) for k in range(1, len(xs))]
    shape = Rectangle(4.5, 1.8)
    pred = TrajectoryPrediction(Trajectory(1, states), shape)
    return DynamicObstacle(oid, ObstacleType.CAR, shape, init, pred)


def t_junction(path, stop_line: bool = True, yield_sign: bool = True, speed: str = "8.3333333333",
               cars: bool = True, turning: bool = False, start_s: float = 5.0,
               start_v: float = 8.33, standing: bool = True,
               more_problems: tuple[tuple[int, float], ...] = ()) -> dict:  # fmt: skip
    """A yield T junction: a straight approach north along x = −R (50 m), a right quarter turn
    of radius R into the eastbound lane (centre y = −W/2) at the merge point (0, −W/2), the main
    road from x = −150 to 100 (the westbound lane too); the yield sign (205) on the approach,
    the stop line on the turn at route s = 57 m; priority (306) and max speed (274, m/s) on the
    main road west of the merge point; a house (static, 25 m × 22 m) west of the approach and a
    building (environment obstacle, 10 m × 15 m) east of it. Cars: A from x = X_A at V_A
    (4 s of trajectory), B from X_B at V_B braking DEC_B (20 s), C on the westbound lane from
    X_C at V_C, D standing on the approach (``standing``; its box overlaps the CAV's start).
    The CAV (its centre) starts at route s = ``start_s`` (5 m) with 8.33 m/s in planning
    problem 7; ``more_problems``: (id, start_s) of more planning problems, the same goal."""
    cy = -W / 2 - R  # centre of the turn: (0, cy)
    y0 = cy - APPROACH
    th = np.linspace(np.pi, np.pi / 2, 61)

    def arc(r):
        return np.column_stack([r * np.cos(th), cy + r * np.sin(th)])

    solid = LineMarking.SOLID
    stop = None
    if stop_line:
        t = 7.0 / R  # angle turned at s = 57

        def at(r):
            return np.array([-r * np.cos(t), cy + r * np.sin(t)])

        stop = StopLine(at(R + W / 2), at(R - W / 2), solid, {21} if yield_sign else set())
    opp = {"adjacent_left_same_direction": False}
    lanelets = [
        _lanelet(1, [(-R - W / 2, y0), (-R - W / 2, cy)], [(-R + W / 2, y0), (-R + W / 2, cy)],
                 successor=[2]),
        _lanelet(2, arc(R + W / 2), arc(R - W / 2), predecessor=[1], successor=[4],
                 stop_line=stop),
        _lanelet(3, _line(-WEST, 0, 0), _line(-WEST, 0, -W), successor=[4], adjacent_left=6,
                 **opp),
        _lanelet(4, _line(0, EAST, 0), _line(0, EAST, -W), predecessor=[3, 2], adjacent_left=5,
                 **opp),
        _lanelet(5, _line(EAST, 0, 0), _line(EAST, 0, W), successor=[6], adjacent_left=4, **opp),
        _lanelet(6, _line(0, -WEST, 0), _line(0, -WEST, W), predecessor=[5], adjacent_left=3,
                 **opp),
    ]  # fmt: skip
    scn = Scenario(dt=0.1, scenario_id=ScenarioID(country_id="DEU", map_name="TestT", map_id=1))
    for ll in lanelets:
        scn.add_objects(ll)
    signs = [(22, TrafficSignElement(TrafficSignIDGermany.PRIORITY), 3),
             (23, TrafficSignElement(TrafficSignIDGermany.MAX_SPEED, [speed]), 3)]  # fmt: skip
    if yield_sign:
        signs.append((21, TrafficSignElement(TrafficSignIDGermany.YIELD), 1))
    for sid, element, on in signs:
        scn.add_objects(TrafficSign(sid, [element], {on}, np.array([-20.0, -5.0])),
                        lanelet_ids={on})  # fmt: skip
    origin = InitialState(
        time_step=0,
        position=np.array([-27.5, -19.0]),
        orientation=0.0,
        velocity=0.0,
        acceleration=0.0,
        yaw_rate=0.0,
        slip_angle=0.0,
    )
    scn.add_objects(StaticObstacle(31, ObstacleType.BUILDING, Rectangle(25.0, 22.0), origin))
    building = Polygon(np.array([[5.0, -25.0], [15.0, -25.0], [15.0, -10.0], [5.0, -10.0]]))
    scn.add_objects(EnvironmentObstacle(32, ObstacleType.BUILDING, building))
    if cars:
        k = np.arange(41)
        scn.add_objects(_car(41, X_A + V_A * 0.1 * k, np.full(41, -W / 2), 0.0, np.full(41, V_A)))
        tb = 0.1 * np.arange(201)
        scn.add_objects(_car(42, X_B + V_B * tb - 0.5 * DEC_B * tb**2, np.full(201, -W / 2),
                             0.0, V_B - DEC_B * tb))  # fmt: skip
        scn.add_objects(_car(43, X_C - V_C * 0.1 * k, np.full(41, W / 2), np.pi,
                             np.full(41, V_C)))  # fmt: skip
        if standing:
            scn.add_objects(_car(44, np.full(3, -R), np.full(3, y0 + 2.5), np.pi / 2,
                                 np.zeros(3)))  # fmt: skip
    if turning:  # E: along the eastbound lane from x = −100 at 8 m/s, leaving it at 45° from −40
        xe = -100.0 + 0.8 * np.arange(101)
        ye = -W / 2 - np.maximum(xe + 40.0, 0.0)
        scn.add_objects(_car(45, xe, ye, 0.0, np.full(101, 8.0)))
    problems = []
    for pid, s0 in ((7, start_s), *more_problems):
        init = InitialState(time_step=0, position=np.array([-R, y0 + s0]),
                            orientation=np.pi / 2, velocity=start_v, acceleration=0.0,
                            yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
        area = Rectangle(20.0, W, np.array([40.0, -W / 2]), 0.0)
        goal = GoalRegion([CustomState(time_step=Interval(0, 500), position=area)], {0: [4]})
        problems.append(PlanningProblem(pid, init, goal))
    _write(path, scn, PlanningProblemSet(problems))
    return {"approach": 1, "turn": 2, "main_west": 3, "main_east": 4}


# ------------------------------------------------------------------------------ geometry


def test_the_built_in_junction_survives_the_round_trip(tmp_path):
    """Exported as CommonRoad lanelets (yield sign and stop line, priority and max-speed signs,
    the house as a static obstacle, the planning problem) and loaded back: the same yield
    line, merge point, PGA, route (within 2 mm), lanes, occluder and start."""
    path = tmp_path / "builtin.xml"
    export_commonroad(BUILT_IN, path)
    case = load_commonroad(path)
    assert_same_junction(case.junction, BUILT_IN)
    assert case.ego_s0 == pytest.approx(60.0, abs=1e-3) and case.ego_v0 == pytest.approx(8.33)
    assert case.vehicles == () and case.dt == pytest.approx(0.1)


def test_a_t_junction_built_here_matches_its_hand_geometry(tmp_path):
    """By hand: the merge point at s = 50 + πR/2, the yield line at the stop line (s = 57),
    the PGA 10 m past the merge point, the eastbound lane from x = −150; 30 km/h from the
    max-speed sign; occluders 25 × 22 m + 10 × 15 m; the CAV's centre at s = 5 m. Car A
    passes x = 0 at −X_A / V_A (beyond its 4 s trajectory: constant speed); B where
    X_B + V_B t − DEC_B t²/2 = 0; C (westbound) at X_C / V_C; D stands on the minor road: left
    out of the IDM's traffic (a note)."""
    path = tmp_path / "t.xml"
    t_junction(path)
    case = load_commonroad(path)
    j = case.junction
    s_exit = APPROACH + np.pi * R / 2
    assert j.s_exit == pytest.approx(s_exit, abs=0.05)
    assert j.s_stop == pytest.approx(57.0, abs=0.05)
    assert j.s_pga == pytest.approx(j.s_exit + 10.0)
    assert j.target_offset == pytest.approx(WEST - s_exit, abs=0.05)
    assert j.v_sl == pytest.approx(30 / 3.6, abs=1e-6)
    assert j.house.area == pytest.approx(25 * 22 + 10 * 15, rel=1e-6)
    assert j.params.turn_radius == pytest.approx(R, rel=0.05)
    assert j.s_curve_start == pytest.approx(APPROACH, abs=0.5)
    np.testing.assert_allclose(j.ego_route.point_at(np.array([j.s_exit]))[0], [0, -W / 2],
                               atol=0.02)  # fmt: skip
    assert case.route_ids == (1, 2, 4) and case.planning_problem_id == 7
    # the initial position is the CommonRoad vehicle's centre, B_VW ahead of cavplan's point
    assert case.ego_s0 == pytest.approx(5.0 - B_VW, abs=1e-3) and case.ego_v0 == pytest.approx(8.33)
    t_b = (V_B - np.sqrt(V_B**2 + 2 * DEC_B * X_B)) / DEC_B
    by_id = dict(zip(case.obstacle_ids, case.vehicles, strict=True))
    assert set(by_id) == {41, 42, 43}
    assert any("44" in n for n in case.notes)
    a, b, c = by_id[41], by_id[42], by_id[43]
    assert (a.lane, b.lane, c.lane) == ("target", "target", "opposite")
    assert a.t_merge == pytest.approx(-X_A / V_A, abs=1e-3) and a.v == pytest.approx(V_A)
    assert b.t_merge == pytest.approx(t_b, abs=1e-3) and b.v == pytest.approx(V_B)
    assert c.t_merge == pytest.approx(X_C / V_C, abs=1e-3) and c.v == pytest.approx(V_C)
    assert a.turn_off_x is None and b.turn_off_x is None


def test_a_car_leaving_the_main_road_before_the_merge_point_turns_off(tmp_path):
    """Car E leaves the eastbound lane at 45° from x = −40: its centre is last on the lane
    (|d| ≤ W/2) at x = −38.4 (samples every 0.8 m), so turn_off_x = −38.4; its trajectory ends
    off the lane at x = −20 (s = 130 m on the lane) at 10 s, 8 m/s: t_merge = 10 + 20/8."""
    path = tmp_path / "turn.xml"
    t_junction(path, turning=True)
    case = load_commonroad(path)
    e = case.vehicles[case.obstacle_ids.index(45)]
    assert e.lane == "target" and e.turn_off_x == pytest.approx(-38.4, abs=1e-3)
    assert e.t_merge == pytest.approx(12.5, abs=1e-3) and e.v == pytest.approx(8.0)


def test_the_start_is_clamped_into_the_scenario_bounds(tmp_path):
    """The CAV's centre 0.5 m into the route (its reference point before the route's start)
    at 15 m/s: ego_s0 = 0, ego_v0 = 12 m/s (Scenario's bounds), both noted."""
    path = tmp_path / "start.xml"
    t_junction(path, cars=False, start_s=0.5, start_v=15.0)
    case = load_commonroad(path)
    scn = case_scenario(case)
    assert scn.ego_s0 == 0.0 and scn.ego_v0 == 12.0
    assert sum("clamped" in n for n in scenario_start(case)[2]) == 2


def test_without_a_stop_line_the_yield_line_lies_1_m_before_the_priority_road(tmp_path):
    """By hand: the route's centre (−R cos θ, −W/2 − R + R sin θ) reaches the main road's edge
    y = −W where R sin θ = R − W/2, at s = 50 + Rθ; the yield line lies 1 m before it."""
    path = tmp_path / "nostop.xml"
    t_junction(path, stop_line=False, cars=False)
    j = load_commonroad(path).junction
    theta = np.arcsin((R - W / 2) / R)
    assert j.s_stop == pytest.approx(APPROACH + R * theta - 1.0, abs=0.05)


# ------------------------------------------------------------------------------ closed loop


def _run_and_check(d, problem, traffic) -> dict:
    """Planning problem ``problem`` of ``d/t.xml`` in closed loop (35 s, the paper's planner,
    ``traffic``), its executed trajectory written as a solution to ``d/out`` and checked."""
    case = load_commonroad(d / "t.xml", problem)
    junction, scn = commonroad_scenarios(d / "t.xml", problem, traffic=traffic)
    scn = scn.model_copy(update={"duration": 35.0})
    planner = make_planner("full", junction)
    ep = run_episode(scn, 0, planner, record_frames=True)
    files = write_solution(ep, case, d / "out")
    report = check_solution(files["scenario"], files["solution"])
    return {"case": case, "scn": scn, "ep": ep, "m": episode_metrics(ep, planner),
            "files": files, "report": report}  # fmt: skip


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory):
    """The T junction in closed loop (35 s) with the paper's planner, its cars re-created as
    IDM drivers (``traffic="idm"``, as before replay existed); the executed trajectory written
    as a solution and checked."""
    d = tmp_path_factory.mktemp("cr")
    t_junction(d / "t.xml")
    return {**_run_and_check(d, None, "idm"), "dir": d}


def test_closed_loop_on_the_commonroad_t_junction_yields_then_merges(closed_loop):
    """Cars A and B reach the merge point at 11.0 s and 13.9 s, when the CAV alone would (11.7 s
    on the empty road, measured): the CAV stands at the yield line, lets both pass and merges
    behind B; no collision. The cavplan scenario carries the file's vehicles and start."""
    scn, m, case = closed_loop["scn"], closed_loop["m"], closed_loop["case"]
    assert [{k: v.model_dump()[k] for k in asdict(o)} for v, o in zip(scn.vehicles,
            case.vehicles, strict=True)] == [asdict(o) for o in case.vehicles]  # fmt: skip
    assert all(v.change_x is None for v in scn.vehicles)
    assert scn.ego_s0 == case.ego_s0 and scn.traffic == "idm" and scn.recorded == ()
    assert m["outcome"] == "merged" and not m["collision"]
    t_b = max(v.t_merge for v in case.vehicles if v.lane == "target")
    assert m["t_merge"] > t_b + 1.0  # behind the second car
    assert m["stop_time"] > 0.5 and m["min_gap"] > 1.0


def test_the_drivability_checker_accepts_the_executed_trajectory(closed_loop):
    """The executed trajectory (KS, the closest vehicle type, dt 0.1 s) against the other
    vehicles as executed: collision-free and kinematically feasible."""
    r, ep = closed_loop["report"], closed_loop["ep"]
    assert r.collision_free and r.feasible and r.accepted, r
    assert (r.vehicle_model, r.vehicle_type) == ("KS", closest_vehicle_type()[0].name)
    assert r.vehicle_type == "VW_VANAGON" and r.box == (4.8, 1.9)
    assert r.steps == int(np.floor(ep.t[-1] / 0.1 + 1e-9)) + 1 and r.dt == pytest.approx(0.1)
    solution = CommonRoadSolutionReader.open(str(closed_loop["files"]["solution"]))
    states = solution.planning_problem_solutions[0].trajectory.state_list
    # the positions are the CommonRoad vehicle's centre, b ahead of cavplan's reference point
    x = ep.state[500]
    centre = x[:2] + B_VW * np.array([np.cos(x[2]), np.sin(x[2])])
    np.testing.assert_allclose(states[50].position, centre, atol=1e-6)


def _modified(closed_loop, name, edit, n):
    """The closed loop's solution cut to ``n`` states, with ``edit(k, state) -> state``."""
    solution = CommonRoadSolutionReader.open(str(closed_loop["files"]["solution"]))
    ps = solution.planning_problem_solutions[0]
    states = [edit(s.time_step, s) for s in ps.trajectory.state_list[:n]]
    ps.trajectory = Trajectory(0, states)
    out = closed_loop["dir"] / name
    out.mkdir(exist_ok=True)
    CommonRoadSolutionWriter(solution).write_to_file(str(out), "solution.xml", overwrite=True)
    return out / "solution.xml"


def _ks(s, dx=0.0, dy=0.0, dv=0.0):
    return KSState(time_step=s.time_step, position=np.asarray(s.position) + [dx, dy],
                   steering_angle=s.steering_angle, velocity=s.velocity + dv,
                   orientation=s.orientation)  # fmt: skip


def test_a_trajectory_shifted_onto_a_car_collides(closed_loop):
    """The first 60 states shifted so that at step 50 the CAV sits where car A is: the
    checker reports a collision with A at or just before 5.0 s; a rigid shift stays
    feasible."""
    scenario_xml = closed_loop["files"]["scenario"]
    scn, _ = CommonRoadFileReader(str(scenario_xml)).open()
    car_a = min(scn.dynamic_obstacles,
                key=lambda o: np.hypot(*(o.initial_state.position - [X_A, -W / 2])))  # fmt: skip
    solution = CommonRoadSolutionReader.open(str(closed_loop["files"]["solution"]))
    ego50 = solution.planning_problem_solutions[0].trajectory.state_list[50].position
    dx, dy = car_a.state_at_time(50).position - ego50
    path = _modified(closed_loop, "shifted", lambda k, s: _ks(s, dx, dy), 60)
    r = check_solution(scenario_xml, path)
    assert not r.collision_free and not r.accepted
    assert r.collision_obstacle == car_a.obstacle_id and 40 <= r.collision_step <= 50
    assert r.collision_time == pytest.approx(0.1 * r.collision_step)
    assert r.feasible


@pytest.mark.parametrize(("edit", "reason"), [
    (lambda k, s: _ks(s, dx=3.0) if k >= 15 else s, "position jump"),
    (lambda k, s: _ks(s, dv=4.0) if k >= 15 else s, "acceleration"),
])  # fmt: skip
def test_an_impossible_jump_is_infeasible(closed_loop, edit, reason):
    """A jump of 3 m in x, or of 4 m/s in speed, between steps 14 and 15: infeasible at step
    14, for that reason."""
    path = _modified(closed_loop, reason.replace(" ", "_"), edit, 25)
    r = check_solution(closed_loop["files"]["scenario"], path)
    assert not r.feasible and not r.accepted
    assert r.infeasible_step == 14 and reason in r.infeasible_reason, r.infeasible_reason


# ------------------------------------------------------------------------------ errors, CLI


def test_malformed_files_give_one_line_errors(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("not xml at all")
    no_yield = tmp_path / "noyield.xml"
    t_junction(no_yield, yield_sign=False, cars=False)
    bad_speed = tmp_path / "speed.xml"
    t_junction(bad_speed, speed="fast", cars=False)
    cases = [
        (lambda: load_commonroad(tmp_path / "missing.xml"), "no such scenario file"),
        (lambda: load_commonroad(bad), "not a valid CommonRoad scenario"),
        (lambda: load_commonroad(no_yield), "no yield or stop sign"),
        (lambda: load_commonroad(bad_speed), "max-speed sign"),
        (lambda: load_commonroad(no_yield, planning_problem_id=99), "no planning problem"),
        (lambda: check_solution(no_yield, tmp_path / "missing.xml"), "no such solution file"),
        (lambda: check_solution(no_yield, bad), "not a valid CommonRoad solution"),
    ]
    for call, text in cases:
        with pytest.raises(MapError) as err:
            call()
        assert text in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_the_check_command_exit_codes(closed_loop, tmp_path, capsys):
    """0 accepted (the first 40 states), 1 rejected (the position jump), 2 with one error line
    for a missing or malformed file; the scenario defaults to the one beside the solution."""
    app = typer.Typer()
    app.command()(check)
    app.command("other")(lambda: None)  # a group: `check` is a subcommand as in cavplan
    runner = CliRunner()
    scenario = closed_loop["files"]["scenario"]
    ok = _modified(closed_loop, "short", lambda k, s: s, 40)
    (ok.parent / "scenario.xml").write_bytes(scenario.read_bytes())
    jump = _modified(closed_loop, "jump_cli", lambda k, s: _ks(s, dx=3.0) if k >= 15 else s, 25)
    bad = tmp_path / "bad_solution.xml"
    bad.write_text("<nope")
    result = runner.invoke(app, ["check", str(ok)])
    assert result.exit_code == 0 and "accepted" in result.stdout, result.output
    result = runner.invoke(app, ["check", str(jump), "--scenario", str(scenario)])
    assert result.exit_code == 1 and "position jump" in result.stdout
    for argv, text in (
        (["check", str(tmp_path / "nope.xml"), "--scenario", str(scenario)], "no such solution"),
        (["check", str(bad), "--scenario", str(scenario)], "not a valid CommonRoad solution"),
        # no scenario beside it either: the file asked about is reported first
        (["check", str(bad)], "not a valid CommonRoad solution"),
        (["check", str(ok), "--scenario", str(tmp_path / "none.xml")], "no such scenario"),
    ):  # (a usage error is the entry point's to print: cavplan.cli.main)
        from test_cli import assert_one_line_error, run

        code, out, err = run(argv, capsys)
        assert_one_line_error(code, out, err)
        assert text in err, (argv, err)


# ------------------------------------------------------------------------------ problems, API


def test_the_problem_id_picks_the_planning_problem(tmp_path):
    """Problems 7 (the CAV's centre at s = 5 m) and 9 (at 20 m) in one file: the lowest id by
    default, the other by its id — each start b behind its centre on the same route."""
    path = tmp_path / "two.xml"
    t_junction(path, more_problems=((9, 20.0),))
    first, other = load_commonroad(path), load_commonroad(path, 9)
    assert (first.planning_problem_id, other.planning_problem_id) == (7, 9)
    assert first.ego_s0 == pytest.approx(5.0 - B_VW, abs=1e-3)
    assert other.ego_s0 == pytest.approx(20.0 - B_VW, abs=1e-3)
    assert other.route_ids == first.route_ids
    with pytest.raises(MapError, match=r"no planning problem with id 8 \(the ids: 7, 9\)"):
        load_commonroad(path, 8)


def test_the_commonroad_io_objects_give_the_same_case_as_the_path(tmp_path):
    """`case_from_scenario(scenario, planning problem)` of the objects the file reader gives
    == `load_commonroad(path, id)`: junction, vehicles, recordings, start, notes; the objects
    are not modified; `commonroad_scenarios` takes them too and gives the same Scenario."""
    path = tmp_path / "two.xml"
    t_junction(path, more_problems=((9, 20.0),))
    scenario, pps = CommonRoadFileReader(str(path)).open()
    pp = pps.find_planning_problem_by_id(9)
    n_obstacles = len(scenario.dynamic_obstacles)
    mem, disk = case_from_scenario(scenario, pp), load_commonroad(path, 9)
    a, b = mem.junction, disk.junction
    for name in ("s_stop", "s_exit", "s_pga", "target_offset", "v_sl"):
        assert getattr(a, name) == getattr(b, name), name
    for name in ("ego_lane", "target_lane", "opposite_lane"):
        np.testing.assert_array_equal(getattr(a, name).centre.xy, getattr(b, name).centre.xy)
    assert a.house.equals(b.house)
    for name in ("vehicles", "obstacle_ids", "ego_s0", "ego_v0", "dt", "scenario_id",
                 "planning_problem_id", "route_ids", "notes"):  # fmt: skip
        assert getattr(mem, name) == getattr(disk, name), name
    assert [r.obstacle_id for r in mem.recorded] == [r.obstacle_id for r in disk.recorded]
    for a, b in zip(mem.recorded, disk.recorded, strict=True):
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.v, b.v)
    assert mem.source is None and disk.source == path
    assert len(scenario.dynamic_obstacles) == n_obstacles and mem.scenario is scenario
    _, from_objects = commonroad_scenarios(scenario, pp)
    _, from_path = commonroad_scenarios(path, 9)
    skip = {"description"}
    assert from_objects.model_dump(exclude=skip) == from_path.model_dump(exclude=skip)


def test_replay_is_the_default_with_recorded_trajectories_only(tmp_path):
    """The T junction's cars have trajectories: replay, every car on the main road or the
    CAV's approach recorded (also ones the IDM leaves out: D, standing on the approach); with
    only initial states (the predictions dropped), or with no cars at all: idm."""
    path = tmp_path / "t.xml"
    t_junction(path)
    scenario, pps = CommonRoadFileReader(str(path)).open()
    pp = pps.find_planning_problem_by_id(7)
    scn = case_scenario(case_from_scenario(scenario, pp))
    assert scn.traffic == "replay" and [r.id for r in scn.recorded] == [41, 42, 43, 44]
    assert len(scn.recorded[1].x) == 201 and scn.recorded[1].dt == pytest.approx(0.1)
    for obs in scenario.dynamic_obstacles:
        obs.prediction = None
    assert default_traffic(case_from_scenario(scenario, pp)) == "idm"
    empty = tmp_path / "empty.xml"
    t_junction(empty, cars=False)
    assert case_scenario(load_commonroad(empty)).traffic == "idm"
    assert case_scenario(load_commonroad(path), "idm").recorded == ()


def test_a_car_on_the_cav_s_approach_is_replayed_on_the_minor_lane(tmp_path):
    """Car D stands on the approach (lanelet 1, heading along it, 2.5 m from its start): it is
    recorded on lane "minor" (the ego lane) and replayed — at t = 0.1 s at its recorded
    centre, in the "minor" LaneTraffic at its arc length s = 2.5 m on the ego route — while
    the IDM's traffic (re-created from the main road) leaves it out with a note; car E, which
    starts on the main road and turns off it, stays a main-road car."""
    from cavplan.sim import replay as rp
    from cavplan.sim.traffic import IDMParams

    path = tmp_path / "t.xml"
    t_junction(path, turning=True)
    case = load_commonroad(path)
    lane = {r.obstacle_id: r.lane for r in case.recorded}
    assert lane == {41: "target", 42: "target", 43: "opposite", 44: "minor", 45: "target"}
    assert 44 not in case.obstacle_ids
    assert any("obstacle 44 is on the CAV's approach" in n for n in case.notes)
    assert case_scenario(case, "idm").vehicles == case_scenario(case, "replay").vehicles
    scn, j = case_scenario(case, "replay"), case.junction
    lanes = {"target": j.target_lane, "opposite": j.opposite_lane, "minor": j.ego_lane}
    frame = rp.replay_frame(rp.replay_table(scn.recorded, lanes), lanes, 0.1)
    d = frame.names.index("minor44")
    np.testing.assert_allclose([frame.x[d], frame.y[d]], [-R, -W / 2 - R - APPROACH + 2.5],
                               atol=1e-9)  # fmt: skip
    minor = rp.lane_traffic(frame, lanes, IDMParams(), (j.s_exit, j.target_offset))["minor"]
    assert minor.ids.tolist() == [44] and minor.s[0] == pytest.approx(2.5, abs=1e-6)


def test_the_derived_salzwedel_problem_starts_behind_its_side_road_s_traffic():
    """derive_yield.py's rule, checked on cavplan's reading of the file: the 16 recorded
    vehicles on the CAV's approach (lane "minor") all exist at t = 0 (none enters later) and
    lie, along the ego route, at least 15 m ahead of the CAV's centre (the planning problem's
    position, B_VW ahead of cavplan's reference point); the start is 390 m before the turn,
    within the Scenario's bounds (not clamped)."""
    from pathlib import Path

    path = Path(__file__).parent / "data/maps/commonroad/derived/DEU_Salzwedel-107_1_T-7.xml"
    case = load_commonroad(path, 1)
    minor = [r for r in case.recorded if r.lane == "minor"]
    assert len(minor) == 16 and all(r.time_step0 == 0 for r in minor)
    s0, _ = case.junction.ego_route.to_frenet(np.array([r.xy[0] for r in minor]))
    assert np.min(s0) - (case.ego_s0 + B_VW) >= 15.0 - 1e-3
    assert case.junction.s_stop - case.ego_s0 > 390.0
    assert scenario_start(case)[2] == ()


def _circle_radius(route, lo: float, hi: float) -> float:
    """The smallest radius [m] of the circles through route points 1 m apart (s − 1, s, s + 1
    for s on a 0.25 m grid in [lo, hi]): the route's geometry, not its stored κ."""
    s = np.arange(max(lo, 1.0), min(hi, route.length - 1.0), 0.25)
    a, b, c = (route.point_at(s + k) for k in (-1.0, 0.0, 1.0))
    u, w = b - a, c - a
    cross = np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])  # twice the triangle's area
    sides = np.prod([np.hypot(*(q - p).T) for p, q in ((a, b), (b, c), (c, a))], axis=0)
    return float(np.min(sides / np.maximum(2.0 * cross, 1e-12)))


def test_every_shipped_derived_problem_starts_no_faster_than_its_curve_speed():
    """derive_yield.py's start rule on every planning problem of the shipped derived files, on
    cavplan's reading of each: the CAV starts with its wheels straight at ≤ 8 m/s and no faster
    than √(a⊥,max R) (eq. 2, a⊥,max = 1.45 m/s²), R the smallest radius of its route over the
    first 30 m from its reference point (circles through route points, 2 % for the 1 m
    chords); on a lanelet of its side road, not one its scenario's intersections list as a
    junction's interior; and where the episode starts too (the Scenario does not clamp it)."""
    from cavplan.bench.real import PACKAGE_MAPS

    derived = [p for p in sorted((PACKAGE_MAPS / "commonroad").glob("*.xml"))
               if b"derive_yield.py" in p.read_bytes()[:2000]]  # fmt: skip
    assert len(derived) >= 2
    checked = 0
    for path in derived:
        scenario, pps = CommonRoadFileReader(str(path)).open()
        interior = {i for inter in scenario.lanelet_network.intersections
                    for inc in inter.incomings
                    for i in (*inc.successors_right, *inc.successors_left,
                              *inc.successors_straight)}  # fmt: skip
        for pid in sorted(pps.planning_problem_dict):
            case = load_commonroad(path, pid)
            route = case.junction.ego_route
            r_min = _circle_radius(route, case.ego_s0, case.ego_s0 + 30.0)
            where = f"{path.name} problem {pid}: v0 {case.ego_v0} m/s, R {r_min:.1f} m"
            assert case.ego_v0 <= 8.0 + 1e-9, where
            assert case.ego_v0 <= 1.02 * np.sqrt(1.45 * r_min), where
            assert case.route_ids[0] not in interior, where
            assert scenario_start(case)[2] == (), where
            checked += 1
    assert checked >= 12


@pytest.mark.parametrize(("argv", "needle"), [
    (["--commonroad", "{f}", "--problem", "8"], "no planning problem with id 8 (the ids: 7, 9)"),
    (["--problem", "7"], "--problem needs --commonroad"),
    (["--traffic", "replay"], "--traffic replay needs recorded trajectories"),
    (["--commonroad", "{f}", "--traffic", "fast"], "--traffic must be"),
])  # fmt: skip
def test_simulate_commonroad_bad_problem_or_traffic(argv, needle, tmp_path, capsys):
    """One `error:` line, exit code 2, before an episode runs."""
    from test_cli import assert_one_line_error, run

    path = tmp_path / "two.xml"
    t_junction(path, cars=False, more_problems=((9, 20.0),))
    out = tmp_path / "out"
    code, stdout, err = run(["simulate", *[a.replace("{f}", str(path)) for a in argv],
                             "--out", str(out)], capsys)  # fmt: skip
    assert_one_line_error(code, stdout, err)
    assert needle in err, err
    assert not (out / "summary.json").exists()


# ------------------------------------------------------------------------------ replay


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """The T junction (without the car standing on the approach, which overlaps the CAV's
    start) with a second planning problem, 9 (the CAV's centre at s = 15 m); problem 9 run in
    closed loop (35 s) under the default traffic, replay; its solution written and checked."""
    d = tmp_path_factory.mktemp("replay")
    t_junction(d / "t.xml", standing=False, more_problems=((9, 15.0),))
    return {**_run_and_check(d, 9, None), "xml": d / "t.xml"}


def test_replay_drives_the_file_s_own_states(replayed):
    """At every planning tick (t = k dt) the cars are where the file's state lists put them
    (within 1e-6 m, read back with the commonroad-io reader); car A past its 4 s trajectory
    goes on along the lane at its last speed V_A."""
    ep = replayed["ep"]
    scenario, _ = CommonRoadFileReader(str(replayed["xml"])).open()
    recorded = {o.obstacle_id: o for o in scenario.dynamic_obstacles}
    lane = {41: "target", 42: "target", 43: "opposite"}
    checked = 0
    for f in ep.frames:
        k = round(f.t / 0.1)
        for oid, obs in recorded.items():
            name = f"{lane[oid]}{oid}"
            state = obs.state_at_time(k)
            if state is None:
                continue
            np.testing.assert_allclose(f.others[f.other_ids.index(name), :2], state.position,
                                       atol=1e-6)  # fmt: skip
            checked += 1
        if 40 < k and "target41" in f.other_ids:  # (the file's positions, as written)
            row = f.others[f.other_ids.index("target41")]
            x_end = recorded[41].state_at_time(40).position[0]
            assert row[0] == pytest.approx(x_end + V_A * (f.t - 4.0), abs=1e-6)
            assert row[1] == pytest.approx(-W / 2) and row[3] == V_A
    assert checked > 200


def test_the_replayed_episode_merges_without_a_collision_of_the_cav(replayed):
    """Problem 9's start: 10 m farther than problem 7's. The CAV waits for the recorded cars
    and merges; no collision (neither the CAV's nor a recorded driver's)."""
    m, scn, case = replayed["m"], replayed["scn"], replayed["case"]
    assert scn.traffic == "replay" and scn.ego_s0 == pytest.approx(15.0 - B_VW, abs=1e-3)
    assert case.planning_problem_id == 9
    assert m["outcome"] == "merged" and not m["collision"]
    assert not m["collision_cav"] and not m["collision_recorded_driver"]
    assert m["traffic"] == "replay"


def test_the_replayed_solution_is_for_its_problem_and_passes_the_checker(replayed):
    """The solution names planning problem 9; the scenario beside it holds the file's cars as
    recorded (CommonRoad's benchmark convention); the drivability checker accepts it."""
    files, report = replayed["files"], replayed["report"]
    solution = CommonRoadSolutionReader.open(str(files["solution"]))
    assert [p.planning_problem_id for p in solution.planning_problem_solutions] == [9]
    written, _ = CommonRoadFileReader(str(files["scenario"])).open()
    original, _ = CommonRoadFileReader(str(replayed["xml"])).open()
    for obs in original.dynamic_obstacles:
        again = written.obstacle_by_id(obs.obstacle_id)
        n = len(obs.prediction.trajectory.state_list)
        assert len(again.prediction.trajectory.state_list) == n
        np.testing.assert_allclose(again.state_at_time(20).position,
                                   obs.state_at_time(20).position)  # fmt: skip
    assert report.accepted, report


def test_the_check_command_accepts_the_replayed_solution(replayed, capsys):
    """`cavplan check SOLUTION` (the scenario beside it): accepted, exit code 0."""
    from test_cli import run

    code, out, err = run(["check", str(replayed["files"]["solution"])], capsys)
    assert code == 0 and "accepted" in out, (out, err)
