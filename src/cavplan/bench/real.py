"""The real-junction benchmark: every qualifying yield-then-merge route of every map of a folder,
driven in closed loop.

The simulated infrastructure sees as far up the priority road as the junction needs
(:mod:`cavplan.sim.infrastructure_view`, at least the paper's 85 m), the planning horizon
covers the merge from a stop (:mod:`cavplan.context.horizon`).

* **Lanelet2 maps** (``.osm``): each route :func:`cavplan.maps.yield_junctions.yield_routes`
  finds that qualifies, its junction built as ``cavplan simulate --map`` builds it (the route
  cut or continued to the built-in approach), driven through the built-in scenarios
  ``SCENARIOS`` (IDM traffic timed to the junction, :mod:`cavplan.sim.timing`: shifted by
  the CAV's free-merge time there less the built-in junction's; ``timing_shift`` in the row)
  — and, where the priority road has more lanes in the target lane's direction, also through
  :data:`cavplan.sim.scenario.PARALLEL` ("beside", "cut_in") — × ``seeds``.
* **CommonRoad scenarios** (``.xml``): each planning problem, as ``cavplan simulate
  --commonroad FILE --problem ID`` runs it: the recorded traffic replayed (non-reactive) where
  the file has trajectories, else re-created as IDM drivers; × ``seeds`` (the CAV's start
  jitter differs per seed) — and each qualifying route of its road network whose merge
  lanelet no planning problem has as its goal, like a Lanelet2 route (IDM traffic).

Per route: loaded (or why not), the scenarios run, episodes, merged, collisions by
attribution (the CAV's; a recorded driver's who could not react,
:mod:`cavplan.sim.attribution`), mean t_PGA, the smallest d_Lane, the largest |jerk|, and the
drivability checker's verdict on the first episode's executed trajectory written as a
CommonRoad solution (for a Lanelet2 route against the junction written as a CommonRoad
scenario, :mod:`cavplan.maps.commonroad_junction`).

Routes run in worker processes (one route per task); results are rows of plain values.
"""

from __future__ import annotations

import os
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCENARIOS = ("no_traffic", "gap", "behind", "stop")
MAP_SUFFIXES = (".osm", ".xml")
PACKAGE_MAPS = Path(__file__).resolve().parents[1] / "data" / "maps"


@dataclass(frozen=True)
class RouteTask:
    """One route to drive: the ``path`` of its map, its ``kind`` ("lanelet2" or "commonroad"),
    ``route`` (from, to) lanelet ids (a route of the map's lane graph, IDM traffic) or
    ``problem`` (a CommonRoad planning problem's id)."""

    path: str
    kind: str
    route: tuple[int, int] | None = None
    problem: int | None = None


def map_files(folder: Path) -> list[Path]:
    """The map files under ``folder`` (recursively, sorted), by suffix."""
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix in MAP_SUFFIXES)


def route_tasks(paths: list[Path]) -> tuple[list[RouteTask], list[dict]]:
    """(tasks, rows of maps or routes that did not load): every qualifying route and every
    CommonRoad planning problem of ``paths`` (a CommonRoad route only where no problem's goal
    lies on its merge lanelet)."""
    from cavplan.maps.any_map import map_format, read_lane_graph
    from cavplan.maps.errors import MapError
    from cavplan.maps.yield_junctions import yield_routes

    tasks, failed = [], []
    for path in paths:
        try:
            kind = map_format(path)
            if kind == "lanelet2":
                graph = read_lane_graph(path)
                for r in yield_routes(graph):
                    if r.merge is not None:
                        tasks.append(RouteTask(str(path), kind, (r.route[0], r.route[-1])))
            else:
                from cavplan.maps.commonroad import read_scenario

                _, pps = read_scenario(path)
                goals: set[int] = set()
                for pid in sorted(pps.planning_problem_dict):
                    tasks.append(RouteTask(str(path), kind, problem=int(pid)))
                    lanelets = pps.planning_problem_dict[pid].goal.lanelets_of_goal_position
                    goals |= {int(lid) for ids in (lanelets or {}).values() for lid in ids}
                for r in yield_routes(read_lane_graph(path)):
                    if r.merge is not None and r.route[r.merge.i_merge] not in goals:
                        tasks.append(RouteTask(str(path), kind, (r.route[0], r.route[-1])))
        except MapError as e:
            failed.append({"file": str(path), "route": "", "loaded": False, "error": str(e)})
    return tasks, failed


def _verdict(episode, junction_or_case, kind: str) -> str:
    """The drivability checker's verdict on ``episode``'s executed trajectory (``kind``
    "junction": against the junction written as a CommonRoad scenario)."""
    from cavplan.maps.commonroad_check import check_solution
    from cavplan.maps.commonroad_export import write_solution

    with tempfile.TemporaryDirectory(prefix="cavplan-bench-") as tmp:
        if kind == "junction":
            from cavplan.maps.commonroad_junction import junction_scenario

            scenario = Path(tmp) / "junction.xml"
            junction_scenario(junction_or_case, scenario)
            files = write_solution(episode, scenario, tmp)
        else:
            files = write_solution(episode, junction_or_case, tmp)
        r = check_solution(files["scenario"], files["solution"])
    if r.feasible and r.collision_free:
        return "accepted"
    if not r.feasible:
        return f"rejected: infeasible at step {r.infeasible_step} ({r.infeasible_reason})"
    return f"rejected: collision with obstacle {r.collision_obstacle} at {r.collision_time} s"


def run_task(task: RouteTask, seeds: int, scenarios: tuple[str, ...] = SCENARIOS) -> dict:
    """The row of one route (module docstring)."""
    from cavplan.io.errors import first_line
    from cavplan.maps.errors import MapError
    from cavplan.metrics.episode import episode_metrics
    from cavplan.planning.planner import Planner
    from cavplan.sim.episode import run_episode
    from cavplan.sim.infrastructure_view import with_needed_view
    from cavplan.sim.scenario import PARALLEL, suite
    from cavplan.sim.timing import timed_to_junction

    label = f"{task.route[0]} {task.route[1]}" if task.route else f"problem {task.problem}"
    row: dict = {"file": task.path, "route": label, "kind": task.kind}
    try:
        if task.route is not None:
            from cavplan.maps.any_map import read_lane_graph, route_junction

            graph = read_lane_graph(task.path)
            junction = with_needed_view(
                lambda fov: route_junction(graph, *task.route, infra_fov_length=fov)[0]
            )
            names = (*scenarios, *(PARALLEL if junction.parallel_lanes else ()))
            known = suite(len(junction.parallel_lanes))
            timed, shift = timed_to_junction([known[name] for name in names], Planner(junction))
            runs = [(scn, seed) for scn in timed for seed in range(seeds)]
            traffic, target, checked_as = "idm", junction, "junction"
        else:
            from cavplan.maps.commonroad import (
                case_from_scenario,
                find_planning_problem,
                read_scenario,
            )
            from cavplan.sim.commonroad_traffic import case_scenario, default_traffic

            scenario, pps = read_scenario(task.path)
            pp = find_planning_problem(pps, task.problem, task.path)
            case = with_needed_view(lambda fov: case_from_scenario(
                scenario, pp, source=task.path, infra_fov_length=fov))  # fmt: skip
            traffic, target, junction = default_traffic(case), case, case.junction
            checked_as = task.kind
            scn = case_scenario(case, traffic)
            runs = [(scn, seed) for seed in range(seeds)]
            names, shift = (scn.name,), 0.0
        planner = Planner(junction)
    except (MapError, ValueError) as e:
        row.update(loaded=False, error=first_line(e))
        return row
    rows, verdict = [], "n/a"
    for k, (scn, seed) in enumerate(runs):
        ep = run_episode(scn, seed, planner, record_frames=k == 0)
        rows.append(episode_metrics(ep, planner))
        if k == 0:
            try:
                verdict = _verdict(ep, target, checked_as)
            except Exception as e:  # a solution that cannot be written or checked: say why
                verdict = f"not checked: {first_line(e)}"
    t_pga = [r["t_pga"] for r in rows if r.get("t_pga") is not None]
    row.update(
        loaded=True, traffic=traffic, scenarios=",".join(names), timing_shift=shift,
        episodes=len(rows),
        merged=sum(r["outcome"] == "merged" for r in rows),
        collisions_cav=sum(bool(r.get("collision_cav", r["collision"])) for r in rows),
        collisions_recorded_driver=sum(bool(r.get("collision_recorded_driver")) for r in rows),
        t_pga_mean=float(np.mean(t_pga)) if t_pga else None,
        min_d_lane=float(min(r["min_d_lane"] for r in rows)),
        max_abs_jerk=float(max(r["max_abs_jerk"] for r in rows)),
        yield_to_merge=float(junction.s_exit - junction.s_stop),
        horizon=float(planner.config.sampling.T_pred),
        infra_fov=float(junction.params.infra_fov_length), drivability=verdict,
    )  # fmt: skip
    return row


def run_benchmark(tasks: list[RouteTask], seeds: int, scenarios=SCENARIOS, workers=None,
                  progress=None) -> list[dict]:  # fmt: skip
    """The rows of ``tasks`` run in ``workers`` processes (None: one per core), in task
    order; ``progress(done, total, row)`` is called as each finishes."""
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        out = []
        for i, t in enumerate(tasks):
            out.append(run_task(t, seeds, scenarios))
            if progress:
                progress(i + 1, len(tasks), out[-1])
        return out
    rows: list[dict | None] = [None] * len(tasks)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_task, t, seeds, scenarios): i for i, t in enumerate(tasks)}
        for done, fut in enumerate(as_completed(futures), 1):
            rows[futures[fut]] = fut.result()
            if progress:
                progress(done, len(tasks), rows[futures[fut]])
    return [r for r in rows if r is not None]
