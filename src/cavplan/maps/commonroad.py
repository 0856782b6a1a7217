"""CommonRoad scenarios (XML files or commonroad-io objects) → the junction the planner plans
on, the main-road traffic and the CAV's start.

Entry points (the ``peers`` extra, ``commonroad-io``):

* :func:`load_commonroad` (``path``, ``planning_problem_id``; default the lowest id): reads the
  file, then :func:`case_from_scenario`;
* :func:`case_from_scenario` (``scenario``, ``planning_problem``): for a user who holds
  commonroad-io objects, as CommonRoad's own planners take them::

      scenario, pps = CommonRoadFileReader(f).open()
      case = case_from_scenario(scenario, pps.find_planning_problem_by_id(7))

  :func:`cavplan.sim.commonroad_traffic.commonroad_scenarios` goes on to the (Junction,
  Scenario) that :func:`cavplan.sim.episode.run_episode` runs.

CommonRoad's frame is Cartesian (x, y [m], headings [rad] counter-clockwise from x) and is used
as it is. From the planning problem:

* the ego route: the shortest chain over ``lanelet.successor`` (no lane changes) from the
  initial state's lanelet to a goal lanelet, continued along unique successors for up to
  ``EXTEND`` [m]; the chain of the lanelets' centre lines;
* the junction of that route, found on the scenario's lane graph
  (:mod:`cavplan.maps.commonroad_graph`, :func:`cavplan.maps.yield_junctions.find_merge`: the
  yield or stop sign, any junction-interior lanelets, the merge, the priority road's chain, the
  opposite lane) and built by :func:`cavplan.maps.build.junction_of` on the route as the file
  has it (the yield line at a stop line of the junction's first lanelets, else 1 m before the
  route enters the priority road; occluders: static obstacles with a rectangle or polygon
  shape and buildings; the speed limit a max-speed sign's, in m/s as CommonRoad has it, else
  30 km/h; the PGA ``pga_after_exit`` [m] past the merge point; the infrastructure's view from
  ``infra_fov_length`` [m] upstream of it to 10 m past).

The dynamic obstacles on the main road and on the CAV's approach
(:mod:`cavplan.maps.commonroad_obstacles`: those whose initial position lies on a lanelet of
the target or opposite lane, or of the route before the merge lanelet; others are left out,
listed in ``CommonRoadCase.notes``) are kept as their recorded states,
:class:`RecordedObstacle` (what ``--traffic replay`` replays, :mod:`cavplan.sim.replay`), and
those on the main road also as :class:`MainRoadObstacle` records for the IDM: their lane,
``v`` their initial speed [m/s], ``t_merge`` [s] the time their trajectory (beyond its end:
at its last speed) passes the merge point, and for a target-lane vehicle whose trajectory
leaves the lane before it a ``turn_off_x`` [m]. The CAV's start: the planning problem's
initial state, whose position is CommonRoad's vehicle centre, b [m] (of
:func:`closest_vehicle_type`) ahead of the rear axle that cavplan's reference point
corresponds to, as ``ego_s0`` [m] on the route and ``ego_v0`` [m/s].
:mod:`cavplan.sim.commonroad_traffic` turns a case into a cavplan Scenario (the recorded
vehicles replayed, or re-created and driven by the IDM; the start clamped into the Scenario's
bounds).

Ignored: intersections' right-of-way tables, user restrictions, obstacle shapes beyond
length and width, the goal's time and speed intervals.
Every problem raises :class:`MapError` with a one-line message.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cavplan.io.errors import first_line
from cavplan.maps import commonroad_lanelets as lanelets
from cavplan.maps import commonroad_obstacles as obstacles
from cavplan.maps.commonroad_obstacles import MainRoadObstacle, RecordedObstacle
from cavplan.maps.errors import MapError, read_map_file
from cavplan.road.junction import Junction

EXTEND = 100.0  # [m] the route continues this far past the goal along unique successors
PEERS_HINT = "CommonRoad needs the 'peers' extra: pip install 'cavplan[peers]'"


@dataclass(frozen=True, eq=False)
class CommonRoadCase:
    """A loaded CommonRoad scenario: the junction, the main-road traffic and the CAV's start
    (module docstring). ``dt`` [s] is the scenario's time step, ``ego_s0`` [m] / ``ego_v0``
    [m/s] the start on the route as in the file (not clamped), ``obstacle_ids`` the CommonRoad
    ids of ``vehicles``, ``recorded`` the states of every obstacle on the main road or the
    CAV's approach (also those the IDM leaves out), ``scenario`` / ``planning_problem`` the
    commonroad-io objects the case was made of (not modified), ``source`` their file (None:
    made in memory)."""

    junction: Junction
    vehicles: tuple[MainRoadObstacle, ...]
    obstacle_ids: tuple[int, ...]
    ego_s0: float
    ego_v0: float
    dt: float
    scenario_id: str
    planning_problem_id: int
    route_ids: tuple[int, ...]
    source: Path | None
    notes: tuple[str, ...] = ()
    recorded: tuple[RecordedObstacle, ...] = ()
    scenario: Any = None
    planning_problem: Any = None

    @property
    def recorded_traffic(self) -> bool:
        """Whether an obstacle of ``recorded`` (main road or the CAV's approach) has a
        recorded trajectory (more than its initial state): then ``--traffic replay`` is the
        default."""
        return any(r.v.shape[0] > 1 for r in self.recorded)


def commonroad_io():
    """The commonroad-io modules cavplan uses (or MapError naming the extra)."""
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
        from commonroad.scenario.obstacle import ObstacleType
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MapError(PEERS_HINT) from exc
    return CommonRoadFileReader, ObstacleType


def vehicle_parameters(vehicle_type):
    """The vehiclemodels parameters of a CommonRoad VehicleType (lengths [m], limits SI), as
    commonroad_dc maps them."""
    try:
        from commonroad_dc.feasibility.vehicle_dynamics import VehicleParameterMapping
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MapError(PEERS_HINT) from exc
    return VehicleParameterMapping.from_vehicle_type(vehicle_type)


def closest_vehicle_type(vehicle=None):
    """The CommonRoad passenger-car type (FORD_ESCORT, BMW_320i, VW_VANAGON) closest to
    ``vehicle`` (default ``PlannerConfig().vehicle``): the least sum of squared relative
    differences in length, width and wheel base. For cavplan's car (4.8 m × 1.9 m, l = 2.8 m)
    it is VW_VANAGON (4.57 m × 1.84 m, l = 2.47 m). Returns (VehicleType, its parameters)."""
    from commonroad.common.solution import VehicleType

    from cavplan.config import PlannerConfig

    v = vehicle or PlannerConfig().vehicle
    types = (VehicleType.FORD_ESCORT, VehicleType.BMW_320i, VehicleType.VW_VANAGON)
    cars = [(t, vehicle_parameters(t)) for t in types]
    return min(cars, key=lambda c: sum(((a - b) / b) ** 2 for a, b in (
        (c[1].l, v.length), (c[1].w, v.width), (c[1].a + c[1].b, v.wheelbase))))  # fmt: skip


MAX_XML_BYTES = 64 << 20  # a CommonRoad scenario or solution file


def read_xml(path: Path, what: str, max_bytes: int = MAX_XML_BYTES) -> bytes:
    """The content of the CommonRoad XML file ``path`` (a ``what`` file): MapError if it is
    missing, no regular file (a FIFO would block), larger than ``max_bytes`` or declares a
    DOCTYPE (:func:`cavplan.io.safe_open.dtd_error`)."""
    from cavplan.io.safe_open import dtd_error

    data = read_map_file(path, what, max_bytes)
    if (why := dtd_error(data)) is not None:
        raise MapError(f"{path}: not a valid CommonRoad {what} ({why})")
    return data


def read_scenario(path: str | Path):
    """(scenario, planning problem set) of a CommonRoad XML file; MapError if it is missing
    or not a CommonRoad scenario."""
    reader, _ = commonroad_io()
    path = Path(path)
    data = read_xml(path, "scenario")
    try:
        from commonroad.common.file_reader import FileFormat

        return reader(data, FileFormat.XML).open()  # (the bytes checked, not the path again)
    except Exception as exc:  # lxml / the reader's own errors
        raise MapError(f"{path}: not a valid CommonRoad scenario ({first_line(exc)})") from exc


def load_commonroad(
    path: str | Path,
    planning_problem_id: int | None = None,
    pga_after_exit: float = 10.0,
    infra_fov_length: float | None = None,
    target_upstream: float = 200.0,
) -> CommonRoadCase:
    """The case of the CommonRoad scenario at ``path`` for its planning problem
    ``planning_problem_id`` (default: the lowest id): the file read, then
    :func:`case_from_scenario`. Raises :class:`MapError` — for an unknown id with the ids the
    file has, and for geometry the junction cannot be built from."""
    path = Path(path)
    scenario, pps = read_scenario(path)
    pp = find_planning_problem(pps, planning_problem_id, path)
    return case_from_scenario(scenario, pp, source=path, pga_after_exit=pga_after_exit,
                              infra_fov_length=infra_fov_length,
                              target_upstream=target_upstream)  # fmt: skip


def find_planning_problem(pps, planning_problem_id: int | None, where: str | Path = "the scenario"):
    """The planning problem ``planning_problem_id`` of the commonroad-io PlanningProblemSet
    ``pps`` (None: the lowest id); MapError naming the ids there are if it has no such one."""
    problems = pps.planning_problem_dict
    if not problems:
        raise MapError(f"{where}: no planning problem (the CAV's start and goal)")
    pp_id = min(problems) if planning_problem_id is None else planning_problem_id
    if pp_id not in problems:
        have = ", ".join(str(i) for i in sorted(problems))
        raise MapError(f"{where}: no planning problem with id {pp_id} (the ids: {have})")
    return problems[pp_id]


def case_from_scenario(
    scenario,
    planning_problem,
    *,
    source: str | Path | None = None,
    pga_after_exit: float = 10.0,
    infra_fov_length: float | None = None,
    target_upstream: float = 200.0,
) -> CommonRoadCase:
    """The case of a commonroad-io ``Scenario`` and one of its ``PlanningProblem`` objects
    (module docstring), as CommonRoad's own planners take them; ``source``: the file they came
    from (None: held in memory; it names them in messages). Neither object is modified.
    Raises :class:`MapError`, also for geometry the junction cannot be built from."""
    where = source if source is not None else f"scenario {scenario.scenario_id}"
    try:
        return _case(where, source, scenario, planning_problem, pga_after_exit,
                     infra_fov_length, target_upstream)  # fmt: skip
    except MapError:
        raise
    except Exception as exc:  # degenerate geometry, bad values
        raise MapError(f"{where}: cannot build the junction: {first_line(exc)}") from exc


# ------------------------------------------------------------------------------ the case


def _case(where, source, scenario, pp, pga_after_exit, infra_fov_length,
          target_upstream) -> CommonRoadCase:  # fmt: skip
    """`case_from_scenario` without the wrapping of unexpected errors."""
    net = scenario.lanelet_network
    if not net.lanelets:
        raise MapError(f"{where}: no lanelets in the scenario")
    route = _ego_route(where, net, pp)
    ids = [ll.lanelet_id for ll in route]
    j, lanes = _junction(where, scenario, net, route, pga_after_exit, infra_fov_length,
                         target_upstream)  # fmt: skip
    ego_s0, ego_v0 = _start(where, j, pp.initial_state)
    notes: list[str] = []
    vehicles, obs_ids, recorded = obstacles.main_road_obstacles(scenario, net, j, lanes, notes)
    return CommonRoadCase(
        junction=j, vehicles=tuple(vehicles), obstacle_ids=tuple(obs_ids), ego_s0=ego_s0,
        ego_v0=ego_v0, dt=float(scenario.dt), scenario_id=str(scenario.scenario_id),
        planning_problem_id=int(pp.planning_problem_id), route_ids=tuple(ids),
        source=None if source is None else Path(source), notes=tuple(notes),
        recorded=tuple(recorded), scenario=scenario, planning_problem=pp,
    )  # fmt: skip


def _junction(path, scenario, net, route, pga_after_exit, infra_fov_length, target_upstream):
    """(Junction, main-road lanes) of the ego ``route`` (its lanelets) in ``scenario``: the
    scenario's lane graph (:mod:`cavplan.maps.commonroad_graph`), the yield-then-merge junction
    of the route in it (:func:`cavplan.maps.yield_junctions.find_merge`: the yield sign, any
    junction-interior lanelets, the merge lanelet, the feeder, the target and opposite chains)
    and its geometry (:func:`cavplan.maps.build.junction_of`, the route as the file has it). The
    lanes: "target" / "opposite" / "minor" (the route's lanelets before the merge lanelet, on
    the ego lane) → (their lanelet ids, the Junction's Lane)."""
    from cavplan.maps.build import junction_of
    from cavplan.maps.commonroad_graph import commonroad_lane_graph
    from cavplan.maps.yield_junctions import find_merge

    graph = commonroad_lane_graph(scenario, str(path))
    ids = [ll.lanelet_id for ll in route]
    off = [i for i in ids if i not in graph.lanelets]
    if off:
        raise MapError(f"{path}: the route passes lanelet {off[0]}, which is no lane for cars")
    merge = find_merge(graph, ids, target_upstream)
    j, _ = junction_of(graph, merge, pga_after_exit, infra_fov_length, approach=None)
    lanes = {"target": (set(merge.target_chain) | set(ids[merge.i_merge :]), j.target_lane),
             "opposite": (set(merge.opposite_chain), j.opposite_lane),
             "minor": (set(ids[: merge.i_merge]), j.ego_lane)}  # fmt: skip
    return j, lanes


def _ego_route(path, net, pp) -> list:
    """The route's lanelets: initial lanelet → goal, then unique successors up to EXTEND."""
    x0 = np.asarray(pp.initial_state.position, dtype=float)[:2]
    yaw0 = float(pp.initial_state.orientation)
    starts = net.find_lanelet_by_position([x0])[0]
    if not starts:
        raise MapError(f"{path}: the CAV's initial position {x0.round(2).tolist()} is on no "
                       "lanelet")  # fmt: skip
    starts = sorted(
        starts, key=lambda i: lanelets.heading_error(net.find_lanelet_by_id(i), x0, yaw0)
    )
    goals = {i for ids in (pp.goal.lanelets_of_goal_position or {}).values() for i in ids}
    for st in pp.goal.state_list:
        if getattr(st, "position", None) is not None and not goals:
            goals |= set(net.find_lanelet_by_shape(st.position))
    if not goals:
        raise MapError(f"{path}: the goal of planning problem {pp.planning_problem_id} is on no "
                       "lanelet")  # fmt: skip
    ids = lanelets.route(net, starts, goals)
    if ids is None:
        raise MapError(f"{path}: no route along successors from lanelet {starts[0]} to the "
                       f"goal lanelets {sorted(goals)}")  # fmt: skip
    route = [net.find_lanelet_by_id(i) for i in ids]
    return route[:-1] + lanelets.chain(net, route[-1], 0.0, EXTEND)


def _start(path, j: Junction, state) -> tuple[float, float]:
    """(s0 [m], v0 [m/s]) of the initial ``state`` on the route (its position is the CommonRoad
    vehicle's centre, b ahead of cavplan's reference point); MapError off the route or past
    the yield line."""
    yaw, b = float(state.orientation), closest_vehicle_type()[1].b
    ref = np.asarray(state.position, float)[:2] - b * np.array([np.cos(yaw), np.sin(yaw)])
    s0, d0 = (float(v[0]) for v in j.ego_route.to_frenet(ref[None, :]))
    if not (-b <= s0 <= j.ego_route.length and abs(d0) <= 0.5 * j.ego_lane.width):
        raise MapError(f"{path}: the CAV's initial position is off its route (s = {s0:.1f} m, "
                       f"d = {d0:.2f} m)")  # fmt: skip
    if s0 >= j.s_stop:
        raise MapError(f"{path}: the CAV starts past the yield line (s = {s0:.1f} m ≥ "
                       f"{j.s_stop:.1f} m)")  # fmt: skip
    return s0, float(getattr(state, "velocity", 0.0) or 0.0)
