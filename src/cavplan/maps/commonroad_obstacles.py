"""The dynamic obstacles of a CommonRoad scenario on the main road and on the CAV's approach,
for :mod:`cavplan.maps.commonroad`: each as a :class:`RecordedObstacle` (its recorded states,
what ``--traffic replay`` replays) and, on the main road, as a :class:`MainRoadObstacle` (what
the IDM re-creates).

An obstacle is on a lane if its initial position lies on one of the lane's lanelets and it
heads along the lane (cos Δψ > 0): the target or the opposite lane (the main road), or
"minor", the ego route's lanelets before the merge lanelet (the CAV's approach, the ego lane);
where it is on both, the main road's lane counts. One on the approach is replayed only: the
IDM re-creates the main road's traffic (the simulator's one IDM vehicle ahead of the CAV is a
scenario's ``lead``, not made of a recording), so it is left out of the IDM's traffic with a
note. The others are left out, each with a note. SI units: positions [m] in the scenario's
frame, headings [rad], speeds [m/s], times [s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cavplan.road.junction import Junction

DEFAULT_SIZE = (4.5, 1.8)  # [m] length, width of an obstacle whose shape has no extent
MINOR = "minor"  # the lane of an obstacle on the CAV's approach


@dataclass(frozen=True)
class MainRoadObstacle:
    """A dynamic obstacle on the main road (module docstring): its ``lane`` ("target" or
    "opposite"), the time ``t_merge`` [s] it passes the merge point, its initial speed ``v``
    [m/s] and, for one leaving the target lane before the merge point, ``turn_off_x`` [m]
    (negative: upstream of the merge point along the lane)."""

    lane: str
    t_merge: float
    v: float
    turn_off_x: float | None = None

    def __post_init__(self):
        if not (np.isfinite(self.t_merge) and np.isfinite(self.v) and self.v >= 0.0):
            raise ValueError(f"obstacle t_merge = {self.t_merge}, v = {self.v}: not usable")
        if self.turn_off_x is not None and not self.turn_off_x < 0.0:
            raise ValueError(f"obstacle turn_off_x = {self.turn_off_x} is not negative")


@dataclass(frozen=True, eq=False)
class RecordedObstacle:
    """The recorded states of an obstacle on the main road or on the CAV's approach, one per
    time step from ``time_step0`` on (consecutive; a gap in the file is filled linearly):
    centre positions ``xy`` [m] (n, 2), ``yaw`` [rad] (n,), ``v`` [m/s] (n,) (a state without
    a velocity: the speed of the positions' central differences; without an orientation:
    their direction), the shape's ``length`` and ``width`` [m] and the ``lane`` its initial
    position lies on ("target", "opposite" or "minor")."""

    obstacle_id: int
    lane: str
    time_step0: int
    xy: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    length: float
    width: float


def _size(shape) -> tuple[float, float]:
    """(length, width) [m] of a CommonRoad shape in its local frame (heading along x)."""
    if hasattr(shape, "length") and hasattr(shape, "width"):
        return float(shape.length), float(shape.width)
    if hasattr(shape, "radius"):
        return 2.0 * float(shape.radius), 2.0 * float(shape.radius)
    vertices = getattr(shape, "vertices", None)
    if vertices is not None and len(vertices):
        ext = np.ptp(np.asarray(vertices, dtype=float), axis=0)
        if np.all(ext > 0.0):
            return float(ext[0]), float(ext[1])
    return DEFAULT_SIZE


def _position(state) -> np.ndarray:
    """The (x, y) [m] of a state (the centre of a position given as a shape)."""
    pos = state.position
    pos = getattr(pos, "center", pos)
    return np.asarray(pos, dtype=float)[:2]


def recorded_states(obs, dt: float) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(first time step, xy (n, 2), yaw (n,), v (n,)) of ``obs``: its initial state and its
    trajectory's (if its prediction has one) on consecutive time steps."""
    states = [obs.initial_state]
    traj = getattr(obs.prediction, "trajectory", None)
    if traj is not None:
        states += [s for s in traj.state_list if s.time_step > obs.initial_state.time_step]
    k = np.array([int(s.time_step) for s in states])
    xy = np.array([_position(s) for s in states])
    ks = np.arange(k[0], k[-1] + 1)
    step = np.gradient(xy, axis=0) / dt if len(k) > 1 else np.zeros_like(xy)
    speed, course = np.hypot(*step.T), np.arctan2(step[:, 1], step[:, 0])

    def value(name: str, fallback: np.ndarray) -> np.ndarray:
        got = [getattr(s, name, None) for s in states]
        return np.array([fallback[i] if g is None else float(g) for i, g in enumerate(got)])

    v, yaw = value("velocity", speed), np.unwrap(value("orientation", course))
    if len(ks) != len(k):  # a gap: linear in time
        xy = np.column_stack([np.interp(ks, k, xy[:, 0]), np.interp(ks, k, xy[:, 1])])
        yaw, v = np.interp(ks, k, yaw), np.interp(ks, k, v)
    return int(k[0]), xy, np.angle(np.exp(1j * yaw)), np.maximum(v, 0.0)


def main_road_obstacles(scenario, net, j: Junction, lanes: dict, notes: list[str]):
    """(MainRoadObstacle records, their ids, RecordedObstacle of every obstacle on a lane) of
    the scenario's dynamic obstacles; ``lanes``: name → (lanelet ids, Lane) of "target",
    "opposite" and (optional) "minor". The IDM record leaves out an obstacle that stops before
    the merge point and one on the approach (a note each); the recording keeps them."""
    merge_xy = j.ego_route.point_at(np.array([j.s_exit]))
    s_merge = {"target": float(j.s_exit + j.target_offset),
               "opposite": float(j.opposite_lane.centre.to_frenet(merge_xy)[0][0])}  # fmt: skip
    dt = float(scenario.dt)
    out, obs_ids, recorded = [], [], []
    for obs in sorted(scenario.dynamic_obstacles, key=lambda o: o.obstacle_id):
        st0 = obs.initial_state
        xy0 = _position(st0)
        on = set(net.find_lanelet_by_position([xy0])[0])
        yaw = float(getattr(st0, "orientation", 0.0) or 0.0)
        lane = None
        for name in sorted(lanes, key=lambda n: n != MINOR):  # the main road's last: it counts
            lane_ids, ln = lanes[name]
            s, _ = ln.centre.to_frenet(xy0[None, :])
            heading = float(np.interp(s[0], ln.centre.s, ln.centre.heading))
            if on & lane_ids and np.cos(heading - yaw) > 0.0:
                lane = name
        if lane is None:
            notes.append(f"obstacle {obs.obstacle_id} is not on the main road or the CAV's "
                         "approach: left out")  # fmt: skip
            continue
        k0, xy, yaws, vs = recorded_states(obs, dt)
        recorded.append(RecordedObstacle(int(obs.obstacle_id), lane, k0, xy, yaws, vs,
                                         *_size(obs.obstacle_shape)))  # fmt: skip
        if lane == MINOR:
            notes.append(f"obstacle {obs.obstacle_id} is on the CAV's approach: replayed only "
                         "(traffic replay), left out of the IDM's traffic")  # fmt: skip
            continue
        t = (k0 + np.arange(len(vs))) * dt
        record = _idm_record(obs.obstacle_id, lane, lanes[lane][1], xy, t, vs, s_merge[lane],
                             notes)  # fmt: skip
        if record is not None:
            out.append(record)
            obs_ids.append(int(obs.obstacle_id))
    return out, obs_ids, recorded


def _idm_record(oid, lane: str, ln, xy, t, vs, sm: float, notes) -> MainRoadObstacle | None:
    """The IDM's (lane, t_merge, v, turn_off_x) of a recorded track (None: left out)."""
    s, d = ln.centre.to_frenet(xy)
    v0, v_last = float(vs[0]), float(vs[-1])
    past = np.flatnonzero(s >= sm)
    if past.size and past[0] == 0:  # already past the merge point
        t_merge = t[0] - (s[0] - sm) / max(v0, 0.1)
    elif past.size:
        k = past[0]
        t_merge = float(np.interp(sm, s[k - 1 : k + 1], t[k - 1 : k + 1]))
    elif v_last > 0.1:
        t_merge = t[-1] + (sm - s[-1]) / v_last
    else:
        notes.append(f"obstacle {oid} stops before the merge point: left out of the IDM's "
                     "traffic")  # fmt: skip
        return None
    turn_off = None
    off = np.abs(d) > 0.5 * ln.width
    if lane == "target" and off[-1] and not past.size:
        k_off = int(np.flatnonzero(~off)[-1]) if (~off).any() else 0
        turn_off = min(float(s[k_off] - sm), -0.1)
    if v0 < 1.0:
        notes.append(f"obstacle {oid} starts at {v0:.2f} m/s: the IDM drives it at that speed "
                     "(at least 0.1 m/s)")  # fmt: skip
    return MainRoadObstacle(lane, float(t_merge), v0, turn_off)
