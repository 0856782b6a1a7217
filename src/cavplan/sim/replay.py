"""Recorded traffic replayed, non-reactive (CommonRoad's benchmark convention): each
:class:`~cavplan.sim.scenario.RecordedVehicle` goes where it was recorded, whatever the CAV
does (it does not brake for it). Its lane (one of :data:`LANES`) is the one its first state
lies on: the main road's "target" or "opposite" lane, or "minor", the CAV's own approach (the
ego lane, along the ego route: a vehicle there ahead of the CAV is a lead vehicle to it, one
behind it follows it blindly).

A vehicle recorded at times t0 + k dt, k = 0 … n − 1, at the simulation's time t [s] (its
clock may differ from the recording's):

* t < t0: it does not exist;
* t0 ≤ t ≤ t_end = t0 + (n − 1) dt: x, y [m], yaw [rad] (unwrapped) and v [m/s] linear in
  time between the recorded states (the recorded ones at t = t0 + k dt);
* t > t_end: it continues along its lane at its last speed, s = s_end + v_end (t − t_end), its
  lateral offset d_end and its heading relative to the lane kept — unless its last position
  is off the lane (|d_end| > w/2: it had turned off), then it vanishes; so it does once s
  reaches the lane's end. (CommonRoad's own checker drops an obstacle after its last state;
  continuing keeps a vehicle that the recording's end cut off on the road the CAV waits at,
  as the IDM records' t_merge does, :mod:`cavplan.maps.commonroad_obstacles`.)

(s, d) [m] are the position's Frenet coordinates on its lane's centre line
(:meth:`~cavplan.road.path.ReferencePath.to_frenet` of the recorded positions, linear in time
likewise). While |d| ≤ w/2 (its centre on the lane) the vehicle is in that lane's
:class:`~cavplan.sim.traffic.LaneTraffic` (what the TTC sees); its box is in the ground truth
(sensors, MEC, collision check) whenever it exists. A "minor" vehicle past the merge point
(s ≥ s_exit on the ego lane, where the route runs on the target lane) counts in the target
lane's LaneTraffic at s + target_offset (:func:`lane_traffic` ``merge``), as the simulator's
own minor-road vehicle moves over.

Vectorised: the tracks are stacked into (N, K) arrays (each padded with its last state); a
time is one gather, no loop over vehicles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cavplan.road.junction import Lane
from cavplan.road.path import wrap_angle
from cavplan.sim.scenario import RecordedVehicle
from cavplan.sim.traffic import IDMParams, LaneTraffic

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

LANES = ("target", "opposite", "minor")  # the lane index of a replayed vehicle
_TARGET, _MINOR = LANES.index("target"), LANES.index("minor")
_EPS = 1e-9  # [-] of a state index: t within this of a recorded time counts as at it
_V0_MIN = 0.1  # [m/s] desired speed put into a LaneTraffic (which needs v0 > 0; unused)


@dataclass(frozen=True, eq=False)
class ReplayTable:
    """The recorded vehicles stacked (N vehicles, K ≥ 2 states, padded with the last): ``ids``,
    ``lane`` (index into LANES), ``t0`` [s], ``dt`` [s], ``n`` states of each (N,);
    ``states`` (6, N, K): x, y [m], yaw [rad] (unwrapped), v [m/s], s, d [m] on the lane;
    ``length``, ``width`` [m]; ``continues``: it drives on past its last state (on its lane
    there); ``dyaw_end`` [rad]: its last heading relative to the lane's (N,); ``names`` the
    simulator's ids ("target41")."""

    ids: IntArray
    lane: IntArray
    t0: FloatArray
    dt: FloatArray
    n: IntArray
    states: FloatArray
    length: FloatArray
    width: FloatArray
    continues: NDArray[np.bool_]
    dyaw_end: FloatArray
    names: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class ReplayFrame:
    """The recorded vehicles that exist at one time t [s], (M,) each: ``ids``, ``lane`` (index
    into LANES), centre ``x``, ``y`` [m], ``yaw`` [rad], ``v`` [m/s], ``s``, ``d`` [m] on
    their lane, ``length``, ``width`` [m], ``on_lane`` (|d| ≤ lane width / 2), ``names`` the
    simulator's ids."""

    t: float
    ids: IntArray
    lane: IntArray
    x: FloatArray
    y: FloatArray
    yaw: FloatArray
    v: FloatArray
    s: FloatArray
    d: FloatArray
    length: FloatArray
    width: FloatArray
    on_lane: NDArray[np.bool_]
    names: list[str]


def _padded(rows: list[np.ndarray], k: int) -> FloatArray:
    return np.array([np.pad(r, (0, k - r.size), mode="edge") for r in rows]).reshape(-1, k)


def replay_table(recorded: Sequence[RecordedVehicle], lanes: dict[str, Lane]) -> ReplayTable:
    """Stack ``recorded`` and project their positions onto their ``lanes`` (name → Lane, for
    every lane of LANES a vehicle is on; ValueError naming a lane that is missing)."""
    k = max([2, *(len(r.x) for r in recorded)])
    cols: dict[str, list] = {c: [] for c in ("x", "y", "yaw", "v", "s", "d")}
    continues, dyaw = [], []
    for r in recorded:
        if r.lane not in lanes:
            raise ValueError(f"recorded vehicle {r.id} is on lane {r.lane!r}, which the replay "
                             f"was not given (lanes: {', '.join(lanes)})")  # fmt: skip
        lane = lanes[r.lane]
        xy = np.column_stack([r.x, r.y])
        s, d = lane.centre.to_frenet(xy)
        yaw = np.unwrap(np.asarray(r.yaw, dtype=float))
        for name, val in zip(cols, (xy[:, 0], xy[:, 1], yaw, np.asarray(r.v, float), s, d),
                             strict=True):  # fmt: skip
            cols[name].append(val)
        continues.append(abs(d[-1]) <= 0.5 * lane.width)
        dyaw.append(float(wrap_angle(yaw[-1] - lane.centre.heading_at(s[-1:])[0])))
    return ReplayTable(
        ids=np.array([r.id for r in recorded], dtype=np.int64),
        lane=np.array([LANES.index(r.lane) for r in recorded], dtype=np.int64),
        t0=np.array([r.t0 for r in recorded], dtype=float),
        dt=np.array([r.dt for r in recorded], dtype=float),
        n=np.array([len(r.x) for r in recorded], dtype=np.int64),
        states=np.stack([_padded(rows, k) for rows in cols.values()]),
        length=np.array([r.length for r in recorded], dtype=float),
        width=np.array([r.width for r in recorded], dtype=float),
        continues=np.array(continues, dtype=bool),
        dyaw_end=np.array(dyaw, dtype=float),
        names=tuple(f"{r.lane}{r.id}" for r in recorded),
    )  # fmt: skip


def replay_frame(table: ReplayTable, lanes: dict[str, Lane], t: float) -> ReplayFrame:
    """The vehicles of ``table`` at time ``t`` [s] (module docstring)."""
    tb = table
    rows = np.arange(tb.ids.size)
    last = tb.n - 1
    u = (t - tb.t0) / tb.dt  # fractional state index
    i0 = np.clip(np.floor(u + _EPS), 0, np.maximum(last - 1, 0)).astype(np.int64)
    w = np.clip(u - i0, 0.0, 1.0)
    x, y, yaw, v, s, d = tb.states[:, rows, i0] * (1.0 - w) + tb.states[:, rows, i0 + 1] * w
    after = u > last + _EPS
    exists = (u >= -_EPS) & (~after | tb.continues)
    width = np.array([lanes[name].width if name in lanes else np.inf for name in LANES])[tb.lane]
    go_on = after & exists
    for k, name in enumerate(LANES):  # past the last state: along the lane at the last speed
        go = go_on & (tb.lane == k)
        if not go.any():
            continue
        lane = lanes[name]
        end = tb.states[:, go, last[go]]  # (6, M) the last states
        t_end = tb.t0[go] + last[go] * tb.dt[go]
        s[go] = end[4] + end[3] * (t - t_end)
        d[go] = end[5]
        xy = lane.centre.from_frenet(s[go], d[go])
        x[go], y[go] = xy[:, 0], xy[:, 1]
        yaw[go] = lane.centre.heading_at(s[go]) + tb.dyaw_end[go]
        v[go] = end[3]
        exists[go] &= s[go] < lane.centre.length
    m = np.flatnonzero(exists)
    return ReplayFrame(
        t=float(t), ids=tb.ids[m], lane=tb.lane[m], x=x[m], y=y[m], yaw=wrap_angle(yaw[m]),
        v=np.maximum(v[m], 0.0), s=s[m], d=d[m], length=tb.length[m], width=tb.width[m],
        on_lane=np.abs(d[m]) <= 0.5 * width[m], names=[tb.names[i] for i in m],
    )  # fmt: skip


def lane_traffic(
    frame: ReplayFrame,
    lanes: dict[str, Lane],
    params: IDMParams,
    merge: tuple[float, float] | None = None,
) -> dict[str, LaneTraffic]:
    """The vehicles of ``frame`` on their lanes (``on_lane``) as one LaneTraffic per lane of
    ``lanes``, sorted by s (their desired speed is their speed, at least 0.1 m/s; nothing
    integrates it). ``merge`` = (s_exit, target_offset) [m]: a "minor" vehicle at s ≥ s_exit
    is in the target lane's at s + target_offset instead (module docstring); None: it stays
    in the "minor" one along the whole ego lane."""
    lane, s = frame.lane.copy(), frame.s.copy()
    if merge is not None:
        moved = (lane == _MINOR) & (s >= merge[0])
        lane[moved], s[moved] = _TARGET, s[moved] + merge[1]
    out = {}
    for k, name in enumerate(LANES):
        if name not in lanes:  # (a table made without it has no vehicle on it)
            continue
        idx = np.flatnonzero((lane == k) & frame.on_lane)
        idx = idx[np.argsort(s[idx], kind="stable")]
        v = frame.v[idx]
        out[name] = LaneTraffic(frame.ids[idx], s[idx], v, np.maximum(v, _V0_MIN),
                                frame.length[idx], np.full(idx.size, np.nan),
                                lanes[name].centre.length, params)  # fmt: skip
    return out


def truth(frame: ReplayFrame) -> tuple[FloatArray, list[str]]:
    """Ground truth of ``frame`` (M, 6: x, y, yaw, v, length, width) and the ids
    ("target41": lane name and recorded id, as the simulator names its vehicles)."""
    rows = np.column_stack([frame.x, frame.y, frame.yaw, frame.v, frame.length, frame.width])
    return rows.reshape(-1, 6), list(frame.names)
