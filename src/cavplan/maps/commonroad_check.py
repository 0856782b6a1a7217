"""The CommonRoad drivability checker's verdict on a solution (``cavplan check``): a
planning-problem solution (e.g. by :func:`cavplan.maps.commonroad_export.write_solution`) against
its scenario.

Needs the ``peers`` extra (``commonroad-io``, ``commonroad-drivability-checker``).

* Collisions: ``create_collision_checker`` of the scenario plus its environment obstacles
  (buildings, which that leaves out), the ego as a time-variant object of oriented boxes,
  discrete at the time steps as CommonRoad checks; the box is the solution's vehicle type's,
  enlarged to cavplan's car (4.8 m × 1.9 m) where that is larger.
* Feasibility: ``state_transition_feasibility`` of every step with the dynamics of the
  solution's model and type, at commonroad_dc's default tolerance (0.02 m in x and y, 0.03 rad
  in heading; nothing loosened); :func:`check_solution` names the first limit an infeasible
  step exceeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cavplan.io.errors import first_line
from cavplan.maps.commonroad import PEERS_HINT, MapError, read_scenario, read_xml

FEAS_TOL = (0.02, 0.02, 0.03)  # [m, m, rad] commonroad_dc's defaults, kept


class SolutionError(MapError):
    """A scenario or solution file that cannot be checked (one-line message)."""


@dataclass(frozen=True)
class CheckReport:
    """The drivability checker's verdict on a solution (SI units). ``collision_time`` [s] and
    ``collision_step`` of the first time step at which the ego box overlaps
    ``collision_obstacle`` (a CommonRoad obstacle id); ``infeasible_step`` is the time step k
    of the first transition k → k+1 the vehicle model cannot drive, ``infeasible_reason`` why.
    ``box`` [m] (length, width) of the ego box checked, ``steps`` the trajectory's states."""

    collision_free: bool
    feasible: bool
    collision_obstacle: int | None = None
    collision_step: int | None = None
    collision_time: float | None = None
    infeasible_step: int | None = None
    infeasible_reason: str | None = None
    vehicle_model: str = ""
    vehicle_type: str = ""
    box: tuple[float, float] = (0.0, 0.0)
    dt: float = 0.0
    steps: int = 0

    @property
    def accepted(self) -> bool:
        """Collision-free and kinematically feasible."""
        return self.collision_free and self.feasible


def read_solution(path: str | Path):
    """The CommonRoad solution at ``path``; SolutionError if missing or malformed."""
    path = Path(path)
    try:
        data = read_xml(path, "solution")
    except MapError as exc:
        raise SolutionError(str(exc)) from None
    try:
        from commonroad.common.solution import CommonRoadSolutionReader

        solution = CommonRoadSolutionReader.fromstring(data)
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise SolutionError(PEERS_HINT) from exc
    except Exception as exc:  # the reader's parse errors
        raise SolutionError(f"{path}: not a valid CommonRoad solution ({first_line(exc)})") from exc
    if not solution.planning_problem_solutions:
        raise SolutionError(f"{path}: the solution has no planning-problem solution")
    return solution


def check_solution(
    scenario_xml: str | Path, solution_xml: str | Path, box: tuple[float, float] | None = None
) -> CheckReport:
    """Check the (first) planning-problem solution in ``solution_xml`` against the scenario
    ``scenario_xml`` with commonroad_dc (module docstring); ``box`` [m] overrides the ego box.
    Raises :class:`SolutionError` (a MapError) for files that cannot be checked."""
    from cavplan.config import PlannerConfig

    try:
        from commonroad.common.solution import TrajectoryType
        from commonroad_dc import pycrcc
        from commonroad_dc.collision.collision_detection.pycrcc_collision_dispatch import (
            create_collision_checker,
            create_collision_object,
        )
        from commonroad_dc.feasibility.vehicle_dynamics import VehicleDynamics
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise SolutionError(PEERS_HINT) from exc

    ps = read_solution(solution_xml).planning_problem_solutions[0]  # the file asked about first
    scenario, pps = read_scenario(scenario_xml)
    if ps.planning_problem_id not in pps.planning_problem_dict:
        raise SolutionError(f"{solution_xml}: planning problem {ps.planning_problem_id} is not "
                            f"in {scenario_xml}")  # fmt: skip
    if ps.trajectory_type in (TrajectoryType.Input, TrajectoryType.PMInput):
        raise SolutionError(f"{solution_xml}: input-vector solutions are not supported")
    dyn = VehicleDynamics.from_model(ps.vehicle_model, ps.vehicle_type)
    if box is None:
        car = PlannerConfig().vehicle
        box = (max(dyn.parameters.l, car.length), max(dyn.parameters.w, car.width))
    states = list(ps.trajectory.state_list)
    if len(states) < 2:  # no transition to check: nothing would be checked for feasibility
        raise SolutionError(f"{solution_xml}: the trajectory of planning problem "
                            f"{ps.planning_problem_id} has {len(states)} state(s); a solution "
                            "needs at least 2")  # fmt: skip
    if (why := _state_error(states)) is not None:
        raise SolutionError(f"{solution_xml}: the trajectory of planning problem "
                            f"{ps.planning_problem_id}: {why}")  # fmt: skip
    dt = float(scenario.dt)

    # collision: the scenario's checker against the ego's boxes over time
    cc = create_collision_checker(scenario)
    objects = [(o.obstacle_id, create_collision_object(o))
               for o in scenario.static_obstacles + scenario.dynamic_obstacles]  # fmt: skip
    for o in scenario.environment_obstacle:  # buildings: left out by the scenario's checker
        objects.append((o.obstacle_id, create_collision_object(o.obstacle_shape)))
        cc.add_collision_object(objects[-1][1])
    obbs = [pycrcc.RectOBB(0.5 * box[0], 0.5 * box[1], float(s.orientation),
                           float(s.position[0]), float(s.position[1])) for s in states]  # fmt: skip
    ego = pycrcc.TimeVariantCollisionObject(int(states[0].time_step))
    for obb in obbs:
        ego.append_obstacle(obb)
    hit = None
    if cc.collide(ego):
        for s, obb in zip(states, obbs, strict=True):
            k = int(s.time_step)
            if cc.time_slice(k).collide(obb):
                hit = (next((oid for oid, co in objects if _collides_at(co, k, obb)), None), k)
                break
        hit = hit or (None, int(states[0].time_step))
    # feasibility: every transition with the solution's vehicle dynamics
    bad = _first_infeasible(states, dyn, dt)
    return CheckReport(
        collision_free=hit is None, feasible=bad is None,
        collision_obstacle=None if hit is None else hit[0],
        collision_step=None if hit is None else hit[1],
        collision_time=None if hit is None else hit[1] * dt,
        infeasible_step=None if bad is None else bad[0],
        infeasible_reason=None if bad is None else bad[1],
        vehicle_model=ps.vehicle_model.name, vehicle_type=ps.vehicle_type.name,
        box=(float(box[0]), float(box[1])), dt=dt, steps=len(states),
    )  # fmt: skip


def _state_error(states) -> str | None:
    """Which value of which state is NaN or infinite, or which time step is out of the range
    the checker takes, [0, 2^31) (None if all are fine)."""
    for i, s in enumerate(states):
        if not 0 <= int(s.time_step) < 2**31:
            return f"state {i}: time step {s.time_step} is outside [0, 2^31)"
        for name in s.attributes:
            value = getattr(s, name, None)
            try:
                finite = np.all(np.isfinite(np.asarray(value, dtype=float)))
            except (TypeError, ValueError):  # (an interval or a shape: not of a solution)
                continue
            if not finite:
                shown = value.tolist() if isinstance(value, np.ndarray) else value
                return f"state {i} (time step {s.time_step}): {name} is {shown}"
    return None


def _collides_at(co, k: int, obb) -> bool:
    from commonroad_dc import pycrcc

    if isinstance(co, pycrcc.TimeVariantCollisionObject):
        if not co.time_start_idx() <= k <= co.time_end_idx():
            return False
        co = co.obstacle_at_time(k)
    return bool(co.collide(obb))


def _first_infeasible(states, dyn, dt: float) -> tuple[int, str] | None:
    """(time step, reason) of the first transition ``dyn`` cannot drive, or None."""
    from commonroad_dc.feasibility.feasibility_checker import state_transition_feasibility

    for x0, x1 in zip(states[:-1], states[1:], strict=True):
        k = int(x0.time_step)
        if int(x1.time_step) != k + 1:
            return k, f"time steps {k} and {int(x1.time_step)} are not consecutive"
        ok, u = state_transition_feasibility(x0, x1, dyn, dt)
        if not ok:
            return k, _why(x0, x1, u, dyn, dt)
    return None


def _why(x0, x1, u, dyn, dt: float) -> str:
    """The first limit of ``dyn`` the transition x0 → x1 exceeds (finite differences), else
    what the best input the checker found leaves."""
    p = dyn.parameters
    lon = p.longitudinal
    v0, v1 = float(x0.velocity), float(x1.velocity)
    moved = float(np.hypot(*(np.asarray(x1.position) - np.asarray(x0.position))))
    reach = max(abs(v0), abs(v1)) * dt + 0.5 * lon.a_max * dt**2 + FEAS_TOL[0]
    if moved > reach:
        return f"position jump: {moved:.2f} m in {dt:g} s at {v0:.2f} m/s (at most {reach:.2f} m)"
    acc = (v1 - v0) / dt
    a_up = lon.a_max * lon.v_switch / v0 if v0 > lon.v_switch else lon.a_max
    if acc > a_up + 1e-6 or acc < -lon.a_max - 1e-6:
        return f"acceleration {acc:.2f} m/s² outside [{-lon.a_max:g}, {a_up:.2f}] m/s²"
    if not lon.v_min <= v1 <= lon.v_max:
        return f"speed {v1:.2f} m/s outside [{lon.v_min:g}, {lon.v_max:g}] m/s"
    d0, d1 = getattr(x0, "steering_angle", None), getattr(x1, "steering_angle", None)
    if d0 is not None and d1 is not None:
        rate = (float(d1) - float(d0)) / dt
        if not p.steering.v_min - 1e-6 <= rate <= p.steering.v_max + 1e-6:
            return (f"steering rate {rate:.3f} rad/s outside [{p.steering.v_min:g}, "
                    f"{p.steering.v_max:g}] rad/s")  # fmt: skip
        if not p.steering.min <= float(d1) <= p.steering.max:
            return (f"steering angle {float(d1):.3f} rad outside [{p.steering.min:g}, "
                    f"{p.steering.max:g}] rad")  # fmt: skip
    a0, _ = dyn.state_to_array(x0)
    a1, _ = dyn.state_to_array(x1)
    ua, _ = dyn.input_to_array(u)
    sim = dyn.forward_simulation(a0, ua, dt, throw=False)
    if sim is None:
        return "no input within the bounds and the friction circle drives this step"
    dpos = float(np.hypot(*(a1[:2] - sim[:2])))
    dyaw = abs(float(np.angle(np.exp(1j * (a1[4] - sim[4]))))) if a1.size > 4 else 0.0
    return (f"no admissible input reaches the next state: best off by {dpos:.3f} m and "
            f"{dyaw:.3f} rad (tolerance {FEAS_TOL[0]:g} m, {FEAS_TOL[2]:g} rad)")  # fmt: skip
