"""SUMO co-simulation: SUMO drives the main-road vehicles, cavplan drives the CAV.

Who drives what:

* SUMO (through libsumo, in this process) drives every main-road vehicle of the scenario with
  its IDM car-following model (``carFollowModel="IDM"``, the parameters of
  :class:`~cavplan.sim.traffic.IDMParams`: a_max, b, T, s0 = minGap, δ, length, emergency
  deceleration a_phys; each driver's desired speed v0 through its speed factor v0 / v_sl).
  SUMO's IDM implementation and its merge and junction logic differ in details from
  :mod:`cavplan.sim.traffic`, so the two backends give similar, not equal, traffic. SUMO gets
  the episode seed (``--seed``), but nothing in this setup draws from it (no speed deviation,
  fixed departures): the seed-to-seed variation comes from the entries, as with the IDM lanes.
* cavplan drives the CAV (planner, tracker, vehicle model) exactly as with the internal
  traffic. The CAV is a SUMO vehicle ``"cav"`` on the route minor → main_e whose pose is set
  every step with ``moveToXY`` (keepRoute = 1: SUMO maps it onto the nearest lane of its route,
  the junction's internal lane included) and whose speed is set with ``setSpeed``; speed mode and
  lane-change mode are 0, so SUMO never moves it itself. SUMO's vehicles see it as a leader once
  it is inside the junction ``M`` (whose shape is the merge zone, :mod:`cavplan.sim.sumo_net`) or
  on the target lane, and follow it from there.
* The minor-road vehicle ahead of the CAV (``Scenario.lead``) stays on cavplan's internal model
  (:mod:`cavplan.sim.minor_road`) until it has merged; when the episode moves it to the target
  lane it is handed over to SUMO (same position, speed, desired speed v_sl).

Time stepping: SUMO steps at the physics step (``--step-length`` = ``physics_dt``, the ballistic
update like cavplan's), in lock step with the episode; nothing is interpolated or held. Each
episode step first advances the CAV, then :meth:`SumoTraffic.step` moves the CAV in SUMO to its
new pose and advances SUMO by one step, so SUMO's vehicles react to the CAV's pose one physics
step (physics_dt) late. A vehicle added to SUMO appears at its position after the next SUMO step, so
the vehicles due by the next episode time are added before that step (same times and positions
as the internal traffic's admission, :func:`cavplan.sim.episode._entries`). SUMO's clock reads
one step ahead of the episode's (the vehicles present at t = 0 need one SUMO step to appear).
Why not a coarser SUMO step (0.1 s) with the physics in between: holding SUMO's state would
delay the reaction to the CAV by up to that step and hand the sensors a staircase of ground
truth; interpolating would need SUMO's future. Lock step costs ≈ 0.2 ms per physics step
(libsumo's step and moveToXY ≈ 0.05 ms, the rest the Python side), about what the internal IDM
lanes cost. SUMO's clock has a 1 ms resolution, so ``physics_dt`` must be whole milliseconds.

Reference points: SUMO reports and takes a vehicle's FRONT bumper; cavplan uses the geometric
centre (:func:`cavplan.sim.traffic.poses`, the boxes of the collision check). The CAV is moved to
centre + L/2 (cos ψ, sin ψ) with SUMO's angle 90° − ψ; a SUMO vehicle's lane position is mapped
to the cavplan lane's arc length of its front and the centre is L/2 behind it on the cavplan
centre line, so the ground truth has exactly the layout of the internal traffic (LaneTraffic
snapshots of the lanes "target" and "opposite", ids ``"target3"`` etc.).

Turning vehicles: SUMO's network has no side road (the turn-off point is per scenario, the
network per junction). A vehicle with ``turn_off_x`` slows down over the last ``turn_distance``
before its exit like the internal model (the commanded speed follows the turn deceleration;
SUMO keeps it below its own safe speed) and is removed from SUMO once its centre reaches the
exit.

libsumo is one simulation per process: :class:`SumoTraffic` closes a session left open by a
failed episode before it starts, and :func:`close_active` ends the current one (the episode calls
it in a ``finally``). SUMO collisions (``--collision.action warn``, bodies overlapping:
``--collision.mingap-factor 0``, junctions checked) are recorded in :attr:`SumoTraffic.stats`.
"""

from __future__ import annotations

import hashlib
import math
import time

import numpy as np

from cavplan.road.junction import Junction
from cavplan.sim import traffic as tr
from cavplan.sim.sumo_net import MISSING, SumoMissing, SumoNet, build_net

CAV_ID = "cav"
_FACTOR = 10.0  # speed factor of the vehicle types: any departure speed is allowed (the drivers'
# desired speeds are set per vehicle after the departure)
_ACTIVE: list[SumoTraffic] = []  # the open session (at most one: libsumo is a singleton)


def _libsumo():
    try:
        import libsumo
    except ImportError as exc:
        raise SumoMissing(MISSING) from exc
    return libsumo


def close_active() -> None:
    """Close the open SUMO session, if any (idempotent)."""
    while _ACTIVE:
        _ACTIVE.pop().close()


def _routes_file(net: SumoNet, p: tr.IDMParams, ego_length: float, ego_width: float, width: float):
    """The vehicle types and routes (written next to the network, named by their content)."""
    text = (
        "<routes>\n"
        f'  <vType id="main" carFollowModel="IDM" accel="{p.a_max}" decel="{p.b_comf}" '
        f'emergencyDecel="{p.a_phys}" apparentDecel="{p.b_comf}" tau="{p.T}" minGap="{p.s0}" '
        f'delta="{p.delta}" length="{p.length}" width="{width}" speedFactor="{_FACTOR}" '
        'speedDev="0" maxSpeed="60"/>\n'
        f'  <vType id="cav" length="{ego_length}" width="{ego_width}" minGap="0" '
        f'speedFactor="{_FACTOR}" speedDev="0" maxSpeed="60" emergencyDecel="9"/>\n'
        '  <route id="target" edges="main_w main_e"/>\n'
        '  <route id="target_e" edges="main_e"/>\n'
        '  <route id="opposite" edges="opp"/>\n'
        '  <route id="ego" edges="minor main_e"/>\n'
        "</routes>\n"
    )
    path = net.path.parent / f"cavplan-{hashlib.sha256(text.encode()).hexdigest()[:12]}.rou.xml"
    if not path.is_file():
        path.write_text(text)
    return path


def _front(x: np.ndarray, length: float) -> tuple[float, float, float]:
    """SUMO pose of a centre pose x = (x, y, ψ, …): front bumper (x, y) [m], angle [deg]."""
    c, s = math.cos(x[2]), math.sin(x[2])
    return x[0] + 0.5 * length * c, x[1] + 0.5 * length * s, 90.0 - math.degrees(x[2])


class SumoTraffic:
    """The main road run by SUMO (module docstring).

    ``entries``: the main-road vehicles (:func:`cavplan.sim.episode._entries`); ``dt`` [s]: the
    physics step; ``ego_length``, ``ego_width`` [m]; ``x0``: the CAV's initial state (x, y, ψ,
    v, …) with its route arc length ``s0`` [m]; ``width`` [m]: the other vehicles' width.
    """

    def __init__(
        self, j: Junction, entries: list, dt: float, seed: int, ego_length: float,
        ego_width: float, x0: np.ndarray, s0: float, width: float,
        params: tr.IDMParams | None = None, net: SumoNet | None = None,
    ) -> None:  # fmt: skip
        self._ls = _libsumo()
        if abs(dt * 1000.0 - round(dt * 1000.0)) > 1e-6:
            raise ValueError(f"SUMO steps in whole milliseconds; physics_dt = {dt:g} s is not")
        close_active()
        self.j, self.dt, self.p = j, float(dt), params or tr.IDMParams()
        self.net = net or build_net(j)
        self.ego_length = ego_length
        self.lanes = {"target": j.target_lane, "opposite": j.opposite_lane}
        self._empty = {k: tr.spawn(lane, [], [], j.v_sl, params=self.p) for k, lane in
                       self.lanes.items()}  # fmt: skip
        self.pending = sorted(entries, key=lambda e: e.t_enter)
        self.meta: dict[str, tuple[str, int, float, float]] = {}  # id → lane, vid, v0, exit_s
        self.stats: dict = {"sumo_collisions": [], "cav_unmapped": 0, "sumo_time": 0.0}
        rou = _routes_file(self.net, self.p, ego_length, ego_width, width)
        cmd = [
            "sumo", "-n", str(self.net.path), "-r", str(rou),
            "--step-length", f"{self.dt:.6g}", "--seed", str(int(seed) % 2**31),
            "--step-method.ballistic", "true", "--no-step-log", "true", "--no-warnings", "true",
            "--collision.action", "warn", "--collision.check-junctions", "true",
            "--collision.mingap-factor", "0", "--insertion-checks", "none",
            "--time-to-teleport", "-1", "--begin", "0",
        ]  # fmt: skip
        t_wall = time.perf_counter()
        self._ls.start(cmd)
        _ACTIVE.append(self)
        self._open = True
        lane, pos = self.net.locate("minor", s0 + 0.5 * ego_length)
        self._add(CAV_ID, "ego", "cav", lane, pos, float(x0[3]))
        self._ls.vehicle.setSpeedMode(CAV_ID, 0)
        self._ls.vehicle.setLaneChangeMode(CAV_ID, 0)
        self._admit(0.0)
        self._ls.simulationStep()  # everybody present at t = 0 appears
        self.stats["sumo_time"] += time.perf_counter() - t_wall

    # ------------------------------------------------------------------ vehicles in and out

    def _add(self, vid: str, route: str, vtype: str, lane: str, pos: float, v: float) -> None:
        """Add ``vid`` so that its front is at ``pos`` [m] on SUMO ``lane`` after the next step;
        internal lanes (no departure possible there) through moveTo."""
        veh = self._ls.vehicle
        if lane.startswith(":"):
            veh.add(vid, route, typeID=vtype, depart="now", departSpeed=f"{v:.6f}")
            veh.moveTo(vid, lane, max(pos - v * self.dt, 0.0))
            return
        edge = lane.rsplit("_", 1)[0]
        if route == "target" and edge == "main_e":
            route = "target_e"
        veh.add(vid, route, typeID=vtype, depart="now", departLane="0",
                departPos=f"{pos:.6f}", departSpeed=f"{v:.6f}")  # fmt: skip

    def _insert(self, lane: str, vid: int, s: float, v: float, v0: float, exit_s: float) -> None:
        """A main-road vehicle with its centre at arc length ``s`` [m] on cavplan ``lane``."""
        sid = f"{lane}{vid}"
        s_lane, pos = self.net.locate(lane, s + 0.5 * self.p.length)
        self._add(sid, lane, "main", s_lane, pos, v)
        self._ls.vehicle.setSpeedFactor(sid, v0 / self.j.v_sl)
        self.meta[sid] = (lane, vid, v0, exit_s)

    def _admit(self, t: float) -> None:
        """Add the entries due by episode time ``t`` [s] (they appear after the next step)."""
        while self.pending and self.pending[0].t_enter <= t + 1e-9:
            e = self.pending.pop(0)
            self._insert(e.lane, e.vid, e.v * (t - e.t_enter), e.v, e.v, e.exit_s)

    # ------------------------------------------------------------------ the step

    def step(self, traffic: dict[str, tr.LaneTraffic], x: np.ndarray, t: float):
        """Advance SUMO to episode time ``t`` [s] with the CAV at state ``x`` (centre pose)
        there; vehicles in ``traffic["target"]`` unknown to SUMO (the minor-road vehicle that
        has merged) are handed over. Returns ``traffic`` with the lanes "target" and
        "opposite" replaced by SUMO's state at t."""
        t_wall = time.perf_counter()
        ls = self._ls
        known = {self.meta[k][1] for k in self.meta if self.meta[k][0] == "target"}
        snap = traffic["target"]
        for k in range(snap.n):
            if int(snap.ids[k]) not in known:
                self._insert("target", int(snap.ids[k]), float(snap.s[k]), float(snap.v[k]),
                             float(snap.v0[k]), float(snap.exit_s[k]))  # fmt: skip
        self._turners(traffic)
        fx, fy, angle = _front(x, self.ego_length)
        try:
            ls.vehicle.moveToXY(CAV_ID, "", -1, fx, fy, angle, keepRoute=1)
            ls.vehicle.setSpeed(CAV_ID, max(float(x[3]), 0.0))
        except ls.TraCIException:  # off its route (far from the road): SUMO keeps the old pose
            self.stats["cav_unmapped"] += 1
        self._admit(t)
        ls.simulationStep()
        for c in ls.simulation.getCollisions():
            self.stats["sumo_collisions"].append((round(t, 6), c.collider, c.victim))
        out = dict(traffic)
        out.update(self.snapshot(remove_turned=True))
        self.stats["sumo_time"] += time.perf_counter() - t_wall
        return out

    def _turners(self, traffic: dict[str, tr.LaneTraffic]) -> None:
        """Command the turn deceleration of :func:`cavplan.sim.traffic.accelerations` to the
        vehicles within ``turn_distance`` [m] of their exit (SUMO caps it at its safe speed)."""
        p = self.p
        for name in ("target", "opposite"):
            t = traffic[name]
            if t.n == 0 or not np.isfinite(t.exit_s).any():
                continue
            d_rem = t.exit_s - t.s
            with np.errstate(invalid="ignore"):
                zone = np.flatnonzero(np.isfinite(d_rem) & (d_rem <= p.turn_distance))
            for k in zone:
                v, vt = float(t.v[k]), p.turn_speed
                if v > vt:
                    a = -(v * v - vt * vt) / (2.0 * max(float(d_rem[k]), 0.5))
                else:
                    a = p.a_max * (1.0 - (v / vt) ** p.delta)
                self._ls.vehicle.setSpeed(f"{name}{int(t.ids[k])}", max(v + a * self.dt, 0.0))

    def snapshot(self, remove_turned: bool = False) -> dict[str, tr.LaneTraffic]:
        """SUMO's main-road vehicles as LaneTraffic snapshots (centre arc lengths [m] on the
        cavplan lanes); ``remove_turned``: vehicles whose centre reached their exit leave SUMO."""
        veh = self._ls.vehicle
        rows: dict[str, list] = {"target": [], "opposite": []}
        for sid in veh.getIDList():
            if sid == CAV_ID or sid not in self.meta:
                continue
            lane, vid, v0, exit_s = self.meta[sid]
            m = self.net.lanes.get(veh.getLaneID(sid))
            if m is None or m.cav_lane != lane:
                continue
            s = m.to_s(veh.getLanePosition(sid)) - 0.5 * self.p.length
            if remove_turned and s >= exit_s:
                veh.remove(sid)
                del self.meta[sid]
                continue
            rows[lane].append((vid, s, veh.getSpeed(sid), v0, exit_s))
        out = {}
        for lane, r in rows.items():
            if not r:
                out[lane] = self._empty[lane]
                continue
            a = np.array(sorted(r, key=lambda row: row[1]), dtype=float).reshape(-1, 5)
            out[lane] = tr.LaneTraffic(
                a[:, 0].astype(np.int64), a[:, 1], np.maximum(a[:, 2], 0.0), a[:, 3],
                np.full(a.shape[0], self.p.length), a[:, 4], self.lanes[lane].centre.length,
                self.p,
            )  # fmt: skip
        return out

    def close(self) -> dict:
        """End the SUMO session; returns :attr:`stats`."""
        if self._open:
            self._open = False
            if self in _ACTIVE:
                _ACTIVE.remove(self)
            self._ls.close()
        return self.stats
