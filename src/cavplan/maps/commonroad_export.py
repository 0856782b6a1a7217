"""CommonRoad files out: the built-in junction as a scenario, and an episode's executed
trajectory as a planning-problem solution (checked by :mod:`cavplan.maps.commonroad_check`).

Needs the ``peers`` extra (``commonroad-io``, ``commonroad-drivability-checker``).

* :func:`export_commonroad`: the built-in junction (:func:`~cavplan.road.junction.build_junction`)
  as a CommonRoad scenario: the minor road as two lanelets (up to the yield line, with the yield
  sign 205 and the stop line at its end; the turn up to the merge point), the target lane west
  (priority sign 306, max-speed sign 274 in m/s) and east of the merge point, the opposite lane
  east and west of it, the house as a static obstacle (building), a planning problem (start, a
  goal on the target lane past the PGA).
* :func:`write_solution`: the CAV's executed states, resampled (linearly) to the scenario's
  ``dt``, as a KS trajectory of the vehicle type
  :func:`~cavplan.maps.commonroad.closest_vehicle_type` (``solution.xml``, for the planning
  problem the episode ran), and beside it the scenario (``scenario.xml``) with the executed
  start in that planning problem and as its dynamic obstacles: after a replay
  (``traffic="replay"``) the file's own, every one as recorded (CommonRoad's benchmark
  convention; also those the simulation left out, off the main road; not the replay's
  continuation past a recording's end), else the other vehicles as executed (the frames'
  ground truth).
  Reference point: cavplan's (x, y) is the point whose velocity points along the heading, the
  rear axle of a kinematic single-track model, and cavplan centres its box on it; CommonRoad's
  KS position is the vehicle's centre, b [m] ahead of the rear axle (commonroad_dc converts with
  the type's b). So the written position is (x, y) + b (cos ψ, sin ψ), which keeps the KS
  kinematics exact but puts the checked box b (1.32 m) ahead of cavplan's own. The KS steering
  angle is that of the type's wheel base l_cr for the curvature driven: δ_cr = atan(l_cr κ),
  κ = δ / (l (1 + (v/v_char)²)) of cavplan's model; positions, headings, speeds are executed.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from cavplan.maps.commonroad import (
    PEERS_HINT,
    MapError,
    closest_vehicle_type,
    read_scenario,
    vehicle_parameters,
)

GOAL_AFTER_PGA = 20.0  # [m] centre of the goal area past the PGA (length 20 m)


def _cr() -> SimpleNamespace:
    """The commonroad-io modules and classes used here (or MapError naming the extra)."""
    try:
        import commonroad.common.solution as sol
        import commonroad.geometry.shape as shape
        import commonroad.scenario.lanelet as lanelet
        import commonroad.scenario.obstacle as obstacle
        import commonroad.scenario.state as state
        import commonroad.scenario.traffic_sign as sign
        from commonroad.common import file_writer, util
        from commonroad.planning import goal, planning_problem
        from commonroad.prediction import prediction
        from commonroad.scenario import scenario, trajectory
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MapError(PEERS_HINT) from exc
    return SimpleNamespace(
        sol=sol, shape=shape, lanelet=lanelet, obstacle=obstacle, state=state, sign=sign,
        file_writer=file_writer, util=util, goal=goal, pp=planning_problem,
        prediction=prediction, scenario=scenario, trajectory=trajectory,
    )  # fmt: skip


# ------------------------------------------------------------------------------ export


def export_commonroad(junction, path: str | Path, ego_s0: float = 60.0, ego_v0: float = 8.33):
    """Write the built-in ``junction`` as a CommonRoad scenario XML at ``path`` (module
    docstring); the CAV starts at route s = ``ego_s0`` [m] (its reference point; the initial
    state holds the CommonRoad vehicle's centre, b ahead) with ``ego_v0`` [m/s]; the goal is a
    20 m stretch of the target lane past the PGA within 60 s. Returns the lanelet ids
    {"approach", "turn", "main_west", "main_east", "opp_east", "opp_west"}."""
    m = _cr()
    ll_mod, sg, sh, st = m.lanelet, m.sign, m.shape, m.state
    j, w = junction, junction.params.lane_width
    west, east = -j.params.main_road_west, j.params.main_road_east
    sid = m.scenario.ScenarioID(country_id="DEU", map_name="CavplanYield", map_id=1)
    scn = m.scenario.Scenario(dt=0.1, scenario_id=sid)
    solid, dashed = ll_mod.LineMarking.SOLID, ll_mod.LineMarking.DASHED
    s = j.ego_route.s
    i_stop = int(np.argmin(np.abs(s - j.s_stop)))
    i_exit = int(np.flatnonzero(s <= j.s_exit + 1e-9)[-1])
    ids = dict(zip(("approach", "turn", "main_west", "main_east", "opp_east", "opp_west"),
                   range(1, 7), strict=True))  # fmt: skip

    def lane(name, left, right, **kw):
        left, right = np.asarray(left, float), np.asarray(right, float)
        return ll_mod.Lanelet(left, 0.5 * (left + right), right, ids[name],
                              line_marking_right_vertices=solid,
                              lanelet_type={ll_mod.LaneletType.URBAN}, **kw)  # fmt: skip

    def straight(x0, x1, y, n=2):
        return np.column_stack([np.linspace(x0, x1, n), np.full(n, y)])

    ego = j.ego_lane
    yield_id, prio_id, speed_id = 11, 12, 13
    stop = ll_mod.StopLine(ego.left.xy[i_stop], ego.right.xy[i_stop], solid, {yield_id})
    approach = lane("approach", ego.left.xy[: i_stop + 1], ego.right.xy[: i_stop + 1],
                    successor=[ids["turn"]], stop_line=stop)  # fmt: skip
    turn = lane("turn", ego.left.xy[i_stop : i_exit + 1], ego.right.xy[i_stop : i_exit + 1],
                predecessor=[ids["approach"]], successor=[ids["main_east"]])  # fmt: skip
    opp = {"adjacent_left_same_direction": False, "line_marking_left_vertices": dashed}
    main_west = lane("main_west", straight(west, 0, 0), straight(west, 0, -w),
                     successor=[ids["main_east"]], adjacent_left=ids["opp_west"],
                     **opp)  # fmt: skip
    main_east = lane("main_east", straight(0, east, 0), straight(0, east, -w),
                     predecessor=[ids["main_west"], ids["turn"]], adjacent_left=ids["opp_east"],
                     **opp)  # fmt: skip
    opp_east = lane("opp_east", straight(east, 0, 0), straight(east, 0, w),
                    successor=[ids["opp_west"]], adjacent_left=ids["main_east"], **opp)  # fmt: skip
    opp_west = lane("opp_west", straight(0, west, 0), straight(0, west, w),
                    predecessor=[ids["opp_east"]], adjacent_left=ids["main_west"],
                    **opp)  # fmt: skip
    for ll in (approach, turn, main_west, main_east, opp_east, opp_west):
        scn.add_objects(ll)
    de = sg.TrafficSignIDGermany
    signs = (
        (yield_id, [sg.TrafficSignElement(de.YIELD)], "approach", ego.right.xy[i_stop]),
        (prio_id, [sg.TrafficSignElement(de.PRIORITY)], "main_west", (west + 1.0, -w - 1.0)),
        (speed_id, [sg.TrafficSignElement(de.MAX_SPEED, [f"{j.v_sl:.12g}"])], "main_west",
         (west + 2.0, -w - 1.0)),
    )  # fmt: skip
    for sign_id, elements, on, pos in signs:
        sign = sg.TrafficSign(sign_id, elements, {ids[on]}, np.asarray(pos, float))
        scn.add_objects(sign, lanelet_ids={ids[on]})
    origin = st.InitialState(time_step=0, position=np.zeros(2), orientation=0.0, velocity=0.0,
                             acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    for k, poly in enumerate(getattr(j.house, "geoms", [j.house])):
        if poly.is_empty:
            continue
        vertices = np.asarray(poly.exterior.coords)
        scn.add_objects(m.obstacle.StaticObstacle(100 + k, m.obstacle.ObstacleType.BUILDING,
                                                  sh.Polygon(vertices), origin))  # fmt: skip
    yaw0 = float(j.ego_route.heading_at(np.array([ego_s0]))[0])
    b = closest_vehicle_type()[1].b  # the initial state holds the CommonRoad vehicle's centre
    xy0 = j.ego_route.point_at(np.array([ego_s0]))[0] + b * np.array([np.cos(yaw0), np.sin(yaw0)])
    init = st.InitialState(time_step=0, position=xy0, orientation=yaw0, velocity=ego_v0,
                           acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip
    s_goal = min(j.s_pga + GOAL_AFTER_PGA, j.ego_route.length - 10.0)
    centre = j.ego_route.point_at(np.array([s_goal]))[0]
    area = sh.Rectangle(20.0, w, centre, float(j.ego_route.heading_at(np.array([s_goal]))[0]))
    goal = m.goal.GoalRegion([st.CustomState(time_step=m.util.Interval(0, 600), position=area)],
                           {0: [ids["main_east"]]})  # fmt: skip
    pps = m.pp.PlanningProblemSet([m.pp.PlanningProblem(1, init, goal)])
    _write(m, scn, pps, path, "cavplan built-in occluded yield junction")
    return ids


def _write(m, scn, pps, path, source: str) -> None:
    tags = {m.scenario.Tag.URBAN, m.scenario.Tag.INTERSECTION, m.scenario.Tag.MERGING_LANES}
    writer = m.file_writer.CommonRoadFileWriter(scn, pps, author="cavplan", affiliation="cavplan",
                                                source=source, tags=tags,
                                                location=m.scenario.Location())  # fmt: skip
    Path(path).unlink(missing_ok=True)  # (the writer would print that it replaces it)
    writer.write_to_file(str(path), m.file_writer.OverwriteExistingFile.ALWAYS)


# ------------------------------------------------------------------------------ solution


def _resample(t: np.ndarray, values: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Columns of ``values`` (T, K) interpolated linearly at ``times``."""
    return np.column_stack([np.interp(times, t, values[:, k]) for k in range(values.shape[1])])


def write_solution(episode, case_or_scenario, out_dir: str | Path, vehicle_type=None, model=None):
    """Write ``episode``'s executed CAV trajectory as a CommonRoad solution and the scenario as
    executed (module docstring) to ``out_dir``; ``case_or_scenario`` is the
    :class:`~cavplan.maps.commonroad.CommonRoadCase` the episode ran on or the path of its
    CommonRoad file (same frame; its lowest planning problem). A case made of commonroad-io
    objects without a file writes a copy of them (they are not modified).
    ``vehicle_type``: a CommonRoad VehicleType (default: the closest); ``model``: cavplan's
    VehicleModel of the CAV (default: the wheel base of ``PlannerConfig().vehicle``).
    Returns {"solution": Path, "scenario": Path}."""
    import copy

    from cavplan.config import PlannerConfig
    from cavplan.vehicle.model import VehicleModel

    m = _cr()
    source = getattr(case_or_scenario, "source", case_or_scenario)
    pp_id = getattr(case_or_scenario, "planning_problem_id", None)
    if source is None:  # made in memory: the case's own objects, copied
        scn = copy.deepcopy(case_or_scenario.scenario)
        pps = m.pp.PlanningProblemSet([copy.deepcopy(case_or_scenario.planning_problem)])
    else:
        scn, pps = read_scenario(source)
    pp = pps.planning_problem_dict[pp_id if pp_id is not None else min(pps.planning_problem_dict)]
    if not episode.frames:
        raise ValueError("the episode has no frames: run it with record_frames=True")
    vtype = vehicle_type or closest_vehicle_type()[0]
    p = vehicle_parameters(vtype)
    model = model or VehicleModel(wheelbase=PlannerConfig().vehicle.wheelbase)
    dt = float(scn.dt)
    states = _ego_states(m, episode, dt, p, model)
    trajectory = m.trajectory.Trajectory(0, states)
    pp_sol = m.sol.PlanningProblemSolution(pp.planning_problem_id, m.sol.VehicleModel.KS, vtype,
                                           m.sol.CostFunction.JB1, trajectory)  # fmt: skip
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writer = m.sol.CommonRoadSolutionWriter(m.sol.Solution(scn.scenario_id, [pp_sol]))
    writer.write_to_file(str(out), "solution.xml", overwrite=True)
    if episode.scenario.traffic != "replay":  # the scenario as executed
        for obs in list(scn.dynamic_obstacles):
            scn.remove_obstacle(obs)
        for obs in _executed_traffic(m, scn, episode, dt):
            scn.add_objects(obs)
    s0 = states[0]
    pp.initial_state = m.state.InitialState(
        time_step=0, position=s0.position, orientation=s0.orientation, velocity=s0.velocity,
        acceleration=float(episode.state[0, 5]), yaw_rate=0.0, slip_angle=0.0,
    )  # fmt: skip
    _write(m, scn, pps, out / "scenario.xml", "cavplan episode as executed")
    return {"solution": out / "solution.xml", "scenario": out / "scenario.xml"}


def _ego_states(m, episode, dt: float, p, model) -> list:
    """KS states of the CAV every ``dt`` [s]: the CommonRoad type's (parameters ``p``) centre,
    steering angle for the curvature driven, speed and heading (module docstring)."""
    times = np.arange(int(np.floor(episode.t[-1] / dt + 1e-9)) + 1) * dt
    x = episode.state
    ego = _resample(episode.t, np.column_stack([x[:, :2], np.unwrap(x[:, 2]), x[:, 3:5]]), times)
    v = np.maximum(ego[:, 3], 0.0)
    kappa = ego[:, 4] / (model.wheelbase * (1.0 + (v / model.v_char) ** 2))
    delta = np.arctan((p.a + p.b) * kappa)
    yaw = np.angle(np.exp(1j * ego[:, 2]))
    centre = ego[:, :2] + p.b * np.column_stack([np.cos(yaw), np.sin(yaw)])
    return [m.state.KSState(time_step=k, position=centre[k].copy(), steering_angle=float(delta[k]),
                            velocity=float(v[k]), orientation=float(yaw[k]))
            for k in range(times.size)]  # fmt: skip


def _executed_traffic(m, scn, episode, dt: float) -> list:
    """The other vehicles of the episode's frames (ground truth) as CommonRoad dynamic
    obstacles, resampled to ``dt`` [s] over the time each was on the road."""
    tracks: dict[str, list] = {}
    for f in episode.frames:
        for row, oid in zip(f.others, f.other_ids, strict=True):
            tracks.setdefault(oid, []).append((f.t, *row))
    out = []
    for rows in tracks.values():
        a = np.array(rows)  # t, x, y, yaw, v, length, width
        k0, k1 = int(np.ceil(a[0, 0] / dt - 1e-6)), int(np.floor(a[-1, 0] / dt + 1e-6))
        if k1 < k0:
            continue
        ks = np.arange(k0, k1 + 1)
        r = _resample(a[:, 0], np.column_stack([a[:, 1:3], np.unwrap(a[:, 3]), a[:, 4]]), ks * dt)
        yaw = np.angle(np.exp(1j * r[:, 2]))
        states = [m.state.CustomState(time_step=int(k), position=r[i, :2].copy(),
                                      orientation=float(yaw[i]), velocity=float(r[i, 3]))
                  for i, k in enumerate(ks)]  # fmt: skip
        shape = m.shape.Rectangle(float(a[0, 5]), float(a[0, 6]))
        init = m.state.InitialState(time_step=k0, position=states[0].position,
                                    orientation=states[0].orientation,
                                    velocity=states[0].velocity, acceleration=0.0, yaw_rate=0.0,
                                    slip_angle=0.0)  # fmt: skip
        pred = None if len(states) < 2 else m.prediction.TrajectoryPrediction(
            m.trajectory.Trajectory(k0 + 1, states[1:]), shape)  # fmt: skip
        car = m.obstacle.ObstacleType.CAR
        out.append(m.obstacle.DynamicObstacle(scn.generate_object_id(), car, shape, init, pred))
    return out
