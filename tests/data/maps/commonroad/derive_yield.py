"""Derive yield-then-merge problems from the real CommonRoad scenarios beside this file.

The scenarios (OpenStreetMap road networks with recorded SUMO traffic, see ../SOURCES.md) carry
no yield or priority signs, so no route of them yields. For every T junction where a right
turn from a side road joins a straight road (the merge lanelet has two predecessors: one
turning right by 60°–120°, one within 15° of straight) this script puts a yield sign (205) on
the side road's lanelet before the turn, a priority sign (306) on the straight road's lanelet
before the junction, and a planning problem: the CAV on the side road's centre line, its goal
the merge lanelet; its id is the T junction's number in the file's lanelet order (counting
those left out). The road network and the recorded traffic stay as they are.

Where the CAV starts: on the side road, the lanelet before the turn and its chain of unique
predecessors (arc length s along their centre lines). The chain stops before a lanelet of
another junction: one listed as an intersection's turning or straight successor, one that
turns by more than TURNING (30°) over its length (a bend right after a junction, as Moelln's
54739, R ≈ 7 m), or one that forks (more than one successor) — so the CAV starts on a lanelet
of the side road itself, never inside the previous junction. On it:

* APPROACH (80 m) before the turn where the chain allows (else with the CAV's rear at the
  beginning of its first lanelet), at V0 (8 m/s) — as long as no recorded vehicle uses the
  side road;
* behind the side road's recorded traffic: the replay (:mod:`cavplan.sim.replay`) replays a
  recorded vehicle on the CAV's approach non-reactive, as a lead vehicle to the CAV, so the CAV
  starts behind all of them, its centre at least BEHIND (15 m) behind the rearmost one's at
  time 0, and no farther forward than APPROACH before the turn; its speed V0, or lower where
  the rearmost one is slower: at most √(v_r² + 2 B_START g) (g: the bumper gap, v_r its speed),
  so braking B_START (2 m/s²) matches its speed within the gap;
* its front at least ROOM (10 m) before the turn, and no faster than √(2 B_START d) (d: from
  its front to the turn), so braking B_START stops it before the turn;
* and never faster than the curve speed of the route ahead (eq. 2): √(a⊥,max R_min), a⊥,max =
  1.45 m/s² (PlannerConfig().limits.a_perp_max), R_min the smallest radius 1/|κ| of cavplan's
  ego route (:func:`cavplan.maps.commonroad.case_from_scenario`, its ``junction.ego_route``)
  over the first CURVE_WINDOW (30 m) from the CAV's reference point (``ego_s0``), rounded down
  to 0.1 m/s: the CAV starts with its wheels straight, and a start faster than that in a bend
  leaves the lane before the steering catches up.

The T junction is left out (saying why) if a lanelet would carry both signs (one T junction's
side road, another's priority road), if there is no such start on the map (the chain begins
less than BEHIND behind its rearmost vehicle, or ends less than ROOM ahead of the CAV's
front), if a recorded vehicle enters the side road after time 0 (from behind the CAV, or
beside it: a replayed driver would not see the CAV; the script does not predict where the CAV
is then, so any later entry counts), if a static obstacle stands on it, if an obstacle comes
within CLEAR (10 m) of the start at time 0 (the start inside or against it), if cavplan
does not build the junction of the route from the start (traffic lights, a too-tight bend, …),
or if cavplan's Scenario would start the CAV elsewhere (:func:`cavplan.sim.commonroad_traffic.
scenario_start` clamps ``ego_s0``, on a route that begins at the start's lanelet, to 110 m: a
start deeper into a long lanelet would be moved back).

A planning problem is then kept only where its closed-loop episode, as ``cavplan benchmark
real`` runs it (the recorded traffic replayed, seed 0, :func:`cavplan.bench.real.run_task`),
has no collision of the CAV's and a solution the drivability checker accepts; each one
dropped is printed with its reason. Writes ``derived/<scenario>.xml`` (none without a problem
left).

Run from the repository root: ``python tests/data/maps/commonroad/derive_yield.py [NAME …]``
(default: every scenario of SCENARIOS).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import Interval
    from commonroad.geometry.shape import Rectangle
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.scenario.scenario import Location, Tag
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.traffic_sign import (
        TrafficSign,
        TrafficSignElement,
        TrafficSignIDGermany,
    )
    from shapely.geometry import LineString, Point

HERE = Path(__file__).parent
SCENARIOS = ("DEU_Flensburg-10_1_T-1", "DEU_Salzwedel-107_1_T-7", "DEU_Goeppingen-37_1_T-4",
             "DEU_Moelln-4_4_T-1", "DEU_Ibbenbueren-16_5_T-1", "DEU_BadWaldsee-1_1_T-1",
             "DEU_Muehlhausen-4_1_T-1", "DEU_Guetersloh-32_3_T-1")  # fmt: skip
APPROACH = 80.0  # [m] the CAV starts this far before the turn where the map allows
V0 = 8.0  # [m/s] its start speed at most
CLEAR = 10.0  # [m] no obstacle this near the CAV's start at time 0 (centre distance)
BEHIND = 15.0  # [m] the CAV's centre this far behind the side road's rearmost vehicle at t = 0
B_START = 2.0  # [m/s²] the braking that matches a slower rearmost vehicle's speed in the gap
TURNING = 30.0  # [deg] a predecessor turning more than this belongs to another junction
ROOM = 10.0  # [m] the CAV's front at least this far before the turn
CURVE_WINDOW = 30.0  # [m] the route ahead of the start whose bends bound the start speed
MAX_CHAIN = 20  # lanelets of the side road followed upstream at most
TAGS = [Tag.URBAN, Tag.INTERSECTION]  # (a list: the file's order does not depend on hashing)


def _heading(xy: np.ndarray, end: bool) -> float:
    a, b = (xy[-2], xy[-1]) if end else (xy[0], xy[1])
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def _turn(ll) -> float:
    """Signed heading change over the lanelet [deg], negative to the right."""
    c = ll.center_vertices
    d = _heading(c, True) - _heading(c, False)
    return float(np.degrees(np.angle(np.exp(1j * d))))


def _interior(net) -> set[int]:
    """Ids of the lanelets the scenario's intersections list as an incoming's successors (the
    lanelets inside a junction)."""
    out: set[int] = set()
    for inter in net.intersections:
        for inc in inter.incomings:
            out |= set(inc.successors_right) | set(inc.successors_left)
            out |= set(inc.successors_straight)
    return out


def _side_road(net, approach, interior: set[int]) -> list:
    """The side road's lanelets: ``approach`` and its unique predecessors (upstream first), up
    to the first one of another junction (module docstring: listed in ``interior``, turning by
    more than TURNING, or forking), which is left out."""
    chain = [approach]
    while len(chain[0].predecessor or ()) == 1 and len(chain) < MAX_CHAIN:
        prev = net.find_lanelet_by_id(chain[0].predecessor[0])
        if (prev is None or prev in chain or prev.lanelet_id in interior
                or abs(_turn(prev)) > TURNING or len(prev.successor or ()) != 1):  # fmt: skip
            break
        chain.insert(0, prev)
    return chain


def _states(obs) -> list:
    """The obstacle's initial state and its trajectory's."""
    traj = getattr(getattr(obs, "prediction", None), "trajectory", None)
    return [obs.initial_state, *(traj.state_list if traj is not None else ())]


def _length(obs) -> float:
    return float(getattr(obs.obstacle_shape, "length", 4.5))


def _start(scenario, net, approach, interior: set[int], cav_length: float):
    """((position, heading, speed before the curve-speed bound, distance before the turn [m])
    of the CAV's start on the side road (module docstring), None) or (None, why) if the
    junction is left out."""
    chain = _side_road(net, approach, interior)
    ids = {ll.lanelet_id for ll in chain}
    centre = np.vstack([ll.center_vertices for ll in chain])
    line = LineString(centre)
    s_turn = line.length
    first = 0.5 * cav_length  # the earliest centre position: the CAV's rear at the chain's start
    rear = None  # (s, v, length) of the rearmost vehicle on the side road at t = 0
    for obs in scenario.static_obstacles:
        if set(net.find_lanelet_by_position([_xy(obs.initial_state)])[0]) & ids:
            return None, f"static obstacle {obs.obstacle_id} stands on the side road"
    for obs in scenario.dynamic_obstacles:
        for st in _states(obs):
            xy = _xy(st)
            if not set(net.find_lanelet_by_position([xy])[0]) & ids:
                continue
            if st.time_step > 0:
                return None, (f"recorded obstacle {obs.obstacle_id} enters the side road at "
                              f"{st.time_step * scenario.dt:.1f} s")  # fmt: skip
            s = line.project(Point(xy))
            if rear is None or s < rear[0]:
                rear = (s, float(getattr(st, "velocity", 0.0) or 0.0), _length(obs))
            break  # (on it at t = 0: it drives on ahead of the CAV)
    s0 = max(s_turn - APPROACH, first)
    v0 = V0
    if rear is not None:
        s0 = min(s0, rear[0] - BEHIND)
        if s0 < first:
            return None, (f"the side road begins {rear[0]:.1f} m behind its rearmost recorded "
                          f"vehicle at 0 s, less than {BEHIND:g} m + {first:g} m")  # fmt: skip
    if rear is not None:
        gap = rear[0] - s0 - 0.5 * (cav_length + rear[2])
        v0 = min(V0, float(np.sqrt(rear[1] ** 2 + 2.0 * B_START * gap)))
    room = s_turn - s0 - 0.5 * cav_length  # from the CAV's front to the turn
    if room < ROOM:
        return None, (f"the side road ({s_turn:.1f} m) leaves the CAV's front {room:.1f} m "
                      f"before the turn, less than {ROOM:g} m")  # fmt: skip
    v0 = min(v0, float(np.sqrt(2.0 * B_START * room)))
    xy, yaw = _at(centre, s0)
    for obs in (*scenario.dynamic_obstacles, *scenario.static_obstacles):
        if np.hypot(*(_xy(obs.initial_state) - xy)) < CLEAR:
            return None, f"obstacle {obs.obstacle_id} is within {CLEAR:g} m of the CAV's start"
    return (xy, yaw, v0, s_turn - s0), None


def _curve_speed(case, a_perp_max: float) -> tuple[float, float]:
    """(√(a_perp_max R_min) [m/s] rounded down to 0.1 m/s, R_min [m]) of the CommonRoadCase
    ``case`` (module docstring: R_min = min 1/|κ| of its ego route over CURVE_WINDOW from the
    CAV's reference point)."""
    route = case.junction.ego_route
    lo = min(max(case.ego_s0, 0.0), route.length)
    s = np.linspace(lo, min(case.ego_s0 + CURVE_WINDOW, route.length), 301)
    r_min = 1.0 / max(float(np.max(np.abs(route.kappa_at(s)))), 1e-9)
    return float(np.floor(10.0 * np.sqrt(a_perp_max * r_min)) / 10.0), r_min


def _problem(scenario, net, pid: int, merge, approach, interior: set[int], config):
    """((PlanningProblem, start before the turn [m], R_min [m]), None) of the T junction's
    problem ``pid`` (module docstring), or (None, why) if the junction is left out."""
    from cavplan.maps.commonroad import case_from_scenario
    from cavplan.maps.errors import MapError
    from cavplan.sim.commonroad_traffic import scenario_start

    c = merge.center_vertices
    goal_xy = c[min(len(c) - 1, max(len(c) // 2, 1))]
    area = Rectangle(6.0, 3.0, goal_xy, _heading(c, True))
    goal = GoalRegion([CustomState(time_step=Interval(0, 1000), position=area)],
                      {0: [merge.lanelet_id]})  # fmt: skip
    start, why = _start(scenario, net, approach, interior, config.vehicle.length)
    if start is None:
        return None, why
    xy, yaw, v0, before = start
    problem = PlanningProblem(pid, _initial(xy, yaw, v0), goal)
    try:
        case = case_from_scenario(scenario, problem)
    except MapError as exc:
        return None, f"cavplan does not build its junction: {exc}"
    clamped = scenario_start(case)[2]
    if clamped:
        return None, f"cavplan's Scenario would not start where the problem does: {clamped[0]}"
    v_curve, r_min = _curve_speed(case, config.limits.a_perp_max)
    if v_curve < v0:
        problem = PlanningProblem(pid, _initial(xy, yaw, v_curve), goal)
    return (problem, before, r_min), None


def _at(centre: np.ndarray, s0: float) -> tuple[np.ndarray, float]:
    """(position, heading) at arc length ``s0`` [m] along the polyline ``centre`` (N, 2): on
    the segment it falls on, that segment's direction."""
    seg = np.hypot(*np.diff(centre, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    k = min(max(int(np.searchsorted(s, s0)), 1), len(s) - 1)
    u = (s0 - s[k - 1]) / max(seg[k - 1], 1e-9)
    xy = centre[k - 1] + u * (centre[k] - centre[k - 1])
    return xy, float(np.arctan2(*(centre[k] - centre[k - 1])[::-1]))


def _xy(state) -> np.ndarray:
    pos = state.position
    return np.asarray(getattr(pos, "center", pos), dtype=float)[:2]


Found = tuple[int, int, int, float, float, float]


def derive(name: str, folder: Path = HERE, out_dir: Path | None = None,
           closed_loop: bool = True) -> list[Found]:  # fmt: skip
    """(problem id, yield lanelet, merge lanelet, start before the turn [m], start speed [m/s],
    R_min [m]) of every planning problem kept in ``<out_dir>/<name>.xml`` (default
    ``folder/derived``), ``folder/<name>.xml`` the source; ``closed_loop=False`` keeps every
    problem that has a start, without the episodes (for a first look at a file)."""
    from cavplan.config import PlannerConfig

    config = PlannerConfig()
    scenario, _ = CommonRoadFileReader(str(folder / f"{name}.xml")).open()
    net = scenario.lanelet_network
    interior = _interior(net)
    junctions, pid = [], 0  # (id, merge, approach, priority lanelet) of every T junction
    for merge in net.lanelets:
        preds = [net.find_lanelet_by_id(p) for p in (merge.predecessor or ())]
        preds = [p for p in preds if p is not None]
        right = [p for p in preds if -120.0 <= _turn(p) <= -60.0 and len(p.predecessor or ()) == 1]
        straight = [p for p in preds if abs(_turn(p)) <= 15.0 and p.predecessor]
        if len(right) != 1 or len(straight) != 1:
            continue
        pid += 1  # (every T junction's number, kept or not: ids stay when a rule changes)
        junctions.append((pid, merge, net.find_lanelet_by_id(right[0].predecessor[0]),
                          net.find_lanelet_by_id(straight[0].predecessor[0])))  # fmt: skip
    both = ({a.lanelet_id for _, _, a, _ in junctions}
            & {p.lanelet_id for _, _, _, p in junctions})  # fmt: skip
    signed, sid = [], 900000
    for pid, merge, approach, prio in junctions:
        clash = {approach.lanelet_id, prio.lanelet_id} & both
        if clash:
            print(f"{name}: the T junction at lanelet {merge.lanelet_id} left out: lanelet "
                  f"{min(clash)} is a side road and another junction's priority road")  # fmt: skip
            continue
        for element, on in ((TrafficSignIDGermany.YIELD, approach),
                            (TrafficSignIDGermany.PRIORITY, prio)):  # fmt: skip
            sid += 1
            pos = on.right_vertices[-1]
            sign = TrafficSign(sid, [TrafficSignElement(element)], {on.lanelet_id}, pos)
            scenario.add_objects(sign, lanelet_ids={on.lanelet_id})
        signed.append((pid, merge, approach))
    found, problems = [], []
    for pid, merge, approach in signed:  # (every sign in place: the routes as in the file)
        made, why = _problem(scenario, net, pid, merge, approach, interior, config)
        if made is None:
            print(f"{name}: the T junction at lanelet {merge.lanelet_id} left out: {why}")
            continue
        problem, before, r_min = made
        problems.append(problem)
        found.append((pid, approach.lanelet_id, merge.lanelet_id, before,
                      float(problem.initial_state.velocity), r_min))  # fmt: skip
    out = (folder / "derived" if out_dir is None else out_dir) / f"{name}.xml"
    out.parent.mkdir(exist_ok=True)
    _write(scenario, problems, name, out)
    if not closed_loop:
        return found
    kept = [pp for pp in problems if _qualifies(out, pp.planning_problem_id)]
    found = [f for f in found if f[0] in {pp.planning_problem_id for pp in kept}]
    if kept and len(kept) < len(problems):
        _write(scenario, kept, name, out)
    if not kept:
        out.unlink(missing_ok=True)
    return found


def _initial(xy: np.ndarray, yaw: float, v0: float) -> InitialState:
    return InitialState(time_step=0, position=xy, orientation=yaw, velocity=v0,
                        acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)  # fmt: skip


def _qualifies(path: Path, pid: int) -> bool:
    """Whether cavplan builds the junction of planning problem ``pid`` and its closed-loop
    episode (the benchmark's, seed 0) has no collision of the CAV's and a solution the
    drivability checker accepts (module docstring); prints why not."""
    from cavplan.bench.real import RouteTask, run_task

    row = run_task(RouteTask(str(path), "commonroad", problem=pid), seeds=1)
    if not row["loaded"]:
        why = f"cavplan does not build its junction: {row['error']}"
    elif row["collisions_cav"]:
        why = "the CAV collides in closed loop"
    elif row["drivability"] != "accepted":
        why = f"the drivability checker: {row['drivability']}"
    else:
        print(f"{path.name}: planning problem {pid} kept: traffic {row['traffic']}, merged "
              f"{row['merged']}/{row['episodes']}, recorded drivers' collisions "
              f"{row['collisions_recorded_driver']}, min d_Lane "
              f"{row['min_d_lane']:.2f} m")  # fmt: skip
        return True
    print(f"{path.name}: planning problem {pid} dropped: {why}")
    return False


def _write(scenario, problems, name: str, out: Path) -> None:
    if problems:
        writer = CommonRoadFileWriter(
            scenario, PlanningProblemSet(problems), author="cavplan (derived)",
            affiliation="cavplan", tags=TAGS,
            source=f"{name} (see SOURCES.md) with yield/priority signs and planning problems "
            "added by derive_yield.py", location=scenario.location or Location(),
        )  # fmt: skip
        writer.write_to_file(str(out), OverwriteExistingFile.ALWAYS)


if __name__ == "__main__":
    import sys

    for name in sys.argv[1:] or SCENARIOS:
        for pid, approach, merge, before, v0, r_min in derive(name):
            print(f"{name}: planning problem {pid}: yield on lanelet {approach}, merge {merge}, "
                  f"the CAV {before:.1f} m before the turn at {v0:.1f} m/s (R_min {r_min:.1f} m "
                  f"over the first {CURVE_WINDOW:g} m)")  # fmt: skip
