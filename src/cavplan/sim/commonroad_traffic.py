"""A CommonRoad case (:mod:`cavplan.maps.commonroad`) → the cavplan
:class:`~cavplan.sim.scenario.Scenario` that ``cavplan simulate --commonroad FILE`` runs.

Library entry point for commonroad-io objects, as CommonRoad's own planners take them::

    scenario, pps = CommonRoadFileReader(f).open()
    junction, scn = commonroad_scenarios(scenario, pps.find_planning_problem_by_id(7))
    episode = run_episode(scn, 0, make_planner("full", junction))

Who drives the main-road vehicles (``traffic``, :func:`default_traffic`):

* ``"replay"`` (the default when an obstacle has a recorded trajectory, CommonRoad's
  benchmark convention): the recorded states of every obstacle on the main road or on the
  CAV's approach (:class:`~cavplan.maps.commonroad.RecordedObstacle`) become a
  :class:`~cavplan.sim.scenario.RecordedVehicle`, replayed as recorded, non-reactive
  (:mod:`cavplan.sim.replay`; a collision is attributed by :mod:`cavplan.sim.attribution`);
* ``"idm"`` (the default with initial states only): the case's
  :class:`~cavplan.maps.commonroad.MainRoadObstacle` records (lane, initial speed ``v``
  [m/s], ``t_merge`` [s], ``turn_off_x`` [m]) become
  :class:`~cavplan.sim.scenario.MainRoadVehicle` objects that the simulator re-creates and
  drives reactively with the IDM (they brake for the CAV), so the executed traffic differs
  where the file's vehicles change speed;
* ``"sumo"``: those records driven by SUMO.

Obstacles off the main road and the CAV's approach are left out either way, those on the
approach by all but ``"replay"`` (the case's notes). The CAV's start
(``ego_s0`` [m], ``ego_v0`` [m/s] of the case) is clamped into the Scenario's bounds
(:func:`scenario_start`, which notes each clamp). Everything else (clock, sensors, jitter) is
the built-in ``no_traffic`` scenario's.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from cavplan.maps.commonroad import CommonRoadCase, case_from_scenario, load_commonroad
from cavplan.road.junction import Junction
from cavplan.sim.scenario import BUILTIN, RecordedVehicle, Scenario

TRAFFIC = ("replay", "idm", "sumo")


def _upper(name: str) -> float:
    """The upper bound (``le``) of the Scenario field ``name``."""
    return next(m.le for m in Scenario.model_fields[name].metadata if hasattr(m, "le"))


def scenario_start(case: CommonRoadCase) -> tuple[float, float, tuple[str, ...]]:
    """(ego_s0 [m], ego_v0 [m/s], notes): the case's CAV start clamped into the Scenario's
    bounds (s0 to [0, le], v0 to [0, le]); one note for each value clamped."""
    s0, v0 = case.ego_s0, case.ego_v0
    ego_s0 = float(np.clip(s0, 0.0, _upper("ego_s0")))
    ego_v0 = float(np.clip(v0, 0.0, _upper("ego_v0")))
    notes = []
    if ego_s0 != s0:
        notes.append(f"CAV start s = {s0:.2f} m clamped to {ego_s0:g} m")
    if ego_v0 != v0:
        notes.append(f"CAV speed {v0:.2f} m/s clamped to {ego_v0:g} m/s")
    return ego_s0, ego_v0, tuple(notes)


def default_traffic(case: CommonRoadCase) -> str:
    """The traffic of ``case`` by default: "replay" if an obstacle it keeps has a recorded
    trajectory, else "idm"."""
    return "replay" if case.recorded_traffic else "idm"


def recorded_vehicles(case: CommonRoadCase) -> tuple[RecordedVehicle, ...]:
    """The case's recorded obstacles (main road, CAV's approach) as the Scenario's
    RecordedVehicle objects."""
    return tuple(
        RecordedVehicle(id=r.obstacle_id, lane=r.lane, t0=r.time_step0 * case.dt, dt=case.dt,
                        x=r.xy[:, 0].tolist(), y=r.xy[:, 1].tolist(), yaw=r.yaw.tolist(),
                        v=r.v.tolist(), length=r.length, width=r.width)
        for r in case.recorded
    )  # fmt: skip


def case_scenario(case: CommonRoadCase, traffic: str | None = None) -> Scenario:
    """The cavplan Scenario of ``case``: the built-in ``no_traffic`` one (its clock, sensors,
    jitter) with the case's main-road vehicles and CAV start, the traffic ``traffic`` (one of
    TRAFFIC; default :func:`default_traffic`) drives (module docstring)."""
    traffic = default_traffic(case) if traffic is None else traffic
    if traffic not in TRAFFIC:
        raise ValueError(f"traffic must be one of {', '.join(TRAFFIC)}, not {traffic!r}")
    ego_s0, ego_v0, _ = scenario_start(case)
    data = BUILTIN["no_traffic"].model_dump()
    where = case.source.name if case.source is not None else "in memory"
    data.update(
        name=f"commonroad:{case.scenario_id}", category="custom",
        description=f"CommonRoad scenario {case.scenario_id} ({where}), planning problem "
        f"{case.planning_problem_id}, traffic {traffic}",
        vehicles=[asdict(v) for v in case.vehicles], ego_s0=ego_s0, ego_v0=ego_v0,
        traffic=traffic, recorded=recorded_vehicles(case) if traffic == "replay" else (),
    )  # fmt: skip
    return Scenario.model_validate(data)


def commonroad_scenarios(
    source, planning_problem=None, *, traffic: str | None = None, **kwargs
) -> tuple[Junction, Scenario]:
    """(junction, Scenario) of a CommonRoad scenario: ``source`` a commonroad-io ``Scenario``
    with ``planning_problem`` one of its ``PlanningProblem`` objects
    (:func:`~cavplan.maps.commonroad.case_from_scenario`), or the path of a CommonRoad XML
    file with ``planning_problem`` a planning-problem id or None for the lowest
    (:func:`~cavplan.maps.commonroad.load_commonroad`); ``kwargs`` go to those;
    ``traffic``: see :func:`case_scenario`."""
    if isinstance(source, str | Path):
        case = load_commonroad(source, planning_problem, **kwargs)
    else:
        if planning_problem is None or isinstance(planning_problem, int):
            raise ValueError("a commonroad-io Scenario needs its PlanningProblem object")
        case = case_from_scenario(source, planning_problem, **kwargs)
    return case.junction, case_scenario(case, traffic)
