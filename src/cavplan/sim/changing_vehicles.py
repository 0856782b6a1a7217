"""Main-road vehicles that change from a parallel lane into the target lane (the IDM world).

A vehicle on a parallel lane with a change point (:class:`ChangeDue`, from the scenario's
``change_x``) leaves its lane's :class:`~cavplan.sim.traffic.LaneTraffic` once its centre
reaches ``s_start`` on that lane and becomes a :class:`Changer` for ``duration`` [s]. A lane
of a map need not run beside the target lane everywhere (it may join the road at the
junction): the change starts at the first point from ``change_x`` on where the two lanes are
beside each other (:func:`beside_from`: centre offset ≤ the half widths + ``BESIDE_SLACK``,
headings within ``BESIDE_HEADING``), or never if they nowhere are — and only once the target
lane has room beside it (:func:`gap_accepted`: the gaps to its new follower and leader there,
the CAV too once it is on the lane, at least their IDM desired gaps s0 + v T); until then it
keeps its lane and asks again every step (a rational driver, as the planner assumes:
:mod:`cavplan.environment.cut_in`). During the change:

* its progress s [m] along its lane follows the IDM at its desired speed behind the nearer (in
  s) of its lane's leader and the target lane's vehicles and the CAV (as target-lane
  drivers see it, ``ego``) shifted onto its lane by ``ds`` (target-lane s − lane s, fixed at
  the start: the projection of its position then onto the target lane's centre); other
  changers are not followed (keep it simple: one cut-in at a time);
* its pose blends from its lane's centre to the target lane's with the quintic step
  (:mod:`cavplan.sim.lane_change`), the matching target-lane point at s + ds;
* the drivers on both lanes follow it as an obstacle (at s on its lane, s + ds on the target
  lane) for the whole change — those already alongside it do not brake
  (:func:`cavplan.sim.traffic.accelerations`);
* at the end it joins the target lane's LaneTraffic at s + ds with its speed and desired
  speed, and from then on is a target-lane driver like the others (it follows the CAV once
  the CAV is on the target lane).

Functions on immutable snapshots: every call returns new ones. SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cavplan.road.junction import Lane
from cavplan.road.path import wrap_angle
from cavplan.sim import traffic as tr
from cavplan.sim.lane_change import lateral_fraction, pose_between

TARGET = "target"
BESIDE_SLACK = 1.0  # [m] offset of two lane centres beyond their half widths still "beside"
BESIDE_HEADING = np.deg2rad(10.0)  # [rad] largest heading difference of lanes beside each other
BESIDE_STEP = 0.5  # [m] sampling of the lane by beside_from


def beside_from(lane: Lane, target: Lane, s_from: float) -> float:
    """The first arc length s ≥ ``s_from`` [m] on ``lane`` (sampled every ``BESIDE_STEP``)
    where it runs beside ``target``: its centre point projects onto the target lane's centre
    within it, |offset| ≤ (width + target width)/2 + ``BESIDE_SLACK`` and the headings differ
    by at most ``BESIDE_HEADING``; NaN if nowhere (the lane change cannot start)."""
    c, t = lane.centre, target.centre
    s = np.arange(max(s_from, 0.0), c.length, BESIDE_STEP)
    if s.size == 0:
        return float("nan")
    s_t, d = t.to_frenet(c.point_at(s))
    dh = wrap_angle(c.heading_at(s) - t.heading_at(s_t))
    ok = np.abs(d) <= 0.5 * (lane.width + target.width) + BESIDE_SLACK
    ok &= (np.abs(dh) <= BESIDE_HEADING) & (s_t >= 0.0) & (s_t <= t.length)
    return float(s[np.argmax(ok)]) if ok.any() else float("nan")


@dataclass(frozen=True)
class ChangeDue:
    """A lane change to come: vehicle ``vid`` on ``lane`` starts it at ``s_start`` [m] (arc
    length of its centre on that lane) and takes ``duration`` [s]."""

    vid: int
    lane: str
    s_start: float
    duration: float


@dataclass(frozen=True, eq=False)
class Changer:
    """A vehicle changing from ``lane`` into the target lane: started at ``t_start`` [s],
    lasting ``duration`` [s]; ``ds`` [m] = target-lane s − lane s; ``car`` the vehicle alone
    as a LaneTraffic of ``lane`` (s along it)."""

    lane: str
    t_start: float
    duration: float
    ds: float
    car: tr.LaneTraffic

    @property
    def vid(self) -> int:
        """The vehicle's id."""
        return int(self.car.ids[0])


def gap_accepted(
    s: float, v: float, length: float, occ_s: np.ndarray, occ_v: np.ndarray,
    occ_len: np.ndarray, params: tr.IDMParams,
) -> bool:  # fmt: skip
    """Whether a vehicle with centre ``s`` [m] on the target lane, speed ``v`` [m/s] and
    ``length`` [m] fits in between the lane's occupants (centres ``occ_s``, speeds ``occ_v``,
    lengths ``occ_len``, each (M,)): the bumper gap to its new follower (the nearest with
    centre ≤ s) is at least s0 + v_follower T and the one to its new leader at least
    s0 + v T — the IDM's desired gaps s* of the two without the approach term."""
    p = params
    behind, ahead = occ_s <= s, occ_s > s
    if behind.any():
        k = np.flatnonzero(behind)[np.argmax(occ_s[behind])]
        if (s - 0.5 * length) - (occ_s[k] + 0.5 * occ_len[k]) < p.s0 + occ_v[k] * p.T:
            return False
    if ahead.any():
        k = np.flatnonzero(ahead)[np.argmin(occ_s[ahead])]
        if (occ_s[k] - 0.5 * occ_len[k]) - (s + 0.5 * length) < p.s0 + v * p.T:
            return False
    return True


def start(
    traffic: dict[str, tr.LaneTraffic], due: tuple[ChangeDue, ...], lanes: dict[str, Lane],
    t: float, changers: tuple[Changer, ...] = (), ego: tuple[float, float, float] | None = None,
) -> tuple[dict[str, tr.LaneTraffic], tuple[Changer, ...], tuple[ChangeDue, ...]]:  # fmt: skip
    """(traffic, new changers, still due): the vehicles of ``due`` whose centre has reached
    ``s_start`` on their lane by ``t`` [s] leave it and start changing at t — once the target
    lane has room for them there (:func:`gap_accepted` among its vehicles, the ``changers``
    under way and the CAV ``ego`` = (centre s [m] on the target lane, v [m/s], length [m]) if
    it is on the lane); until then they keep their lane (and ask again at the next call)."""
    out, new, left = dict(traffic), [], []
    target = lanes[TARGET].centre
    tgt = out[TARGET]
    occ = [(tgt.s, tgt.v, tgt.length)] + [
        (np.array([float(c.car.s[0]) + c.ds]), c.car.v[:1], c.car.length[:1]) for c in changers
    ]
    if ego is not None:
        occ.append(tuple(np.array([e]) for e in ego))
    for d in due:
        lt = out.get(d.lane)
        hit = np.flatnonzero(lt.ids == d.vid) if lt is not None else np.zeros(0, dtype=int)
        if hit.size == 0 or lt.s[hit[0]] < d.s_start:
            left.append(d)  # not yet admitted, not yet there (or gone: it stays due, harmless)
            continue
        car = lt.select(hit[:1])
        s = float(car.s[0])
        s_t = float(target.to_frenet(lanes[d.lane].centre.point_at(np.array([s])))[0][0])
        o_s, o_v, o_l = (np.concatenate([o[k] for o in occ]) for k in range(3))
        v, length = float(car.v[0]), float(car.length[0])
        if not gap_accepted(s_t, v, length, o_s, o_v, o_l, car.params):
            left.append(d)  # no room beside it yet: it keeps its lane
            continue
        keep = np.ones(lt.n, dtype=bool)
        keep[hit[0]] = False
        out[d.lane] = lt.select(keep)
        new.append(Changer(d.lane, float(t), d.duration, s_t - s, car))
        occ.append((np.array([s_t]), np.array([v]), np.array([length])))
    return out, tuple(new), tuple(left)


def due(entries, lanes: dict[str, Lane]) -> tuple[ChangeDue, ...]:
    """The lane changes of a scenario's main-road vehicles (``entries``: ``vid``, ``lane``,
    ``change_s`` [m] — NaN: none — and ``change_time`` [s] each), from where their lane runs
    beside the target lane (:func:`beside_from`; none where it nowhere does)."""
    out = []
    for e in entries:
        if np.isfinite(e.change_s):
            s0 = beside_from(lanes[e.lane], lanes[TARGET], e.change_s)
            if np.isfinite(s0):
                out.append(ChangeDue(e.vid, e.lane, s0, e.change_time))
    return tuple(out)


def step_lanes(
    traffic: dict[str, tr.LaneTraffic], changers: tuple[Changer, ...], lanes,
    ego_on: dict[str, tuple[float, float]], ego_length: float, dt: float,
) -> dict[str, tr.LaneTraffic]:  # fmt: skip
    """``traffic`` of ``lanes`` (names) one IDM step of ``dt`` [s] on, each lane's drivers
    behind the changers (:func:`obstacles`) and the CAV where it is on their lane (``ego_on``:
    lane → (centre s [m], v [m/s]), the CAV ``ego_length`` [m] long)."""
    out = dict(traffic)
    for name in lanes:
        o_s, o_v, o_l = obstacles(changers, name)
        if name in ego_on:
            o_s, o_v = np.append(o_s, ego_on[name][0]), np.append(o_v, ego_on[name][1])
            o_l = np.append(o_l, ego_length)
        out[name] = (tr.step_fast(traffic[name], dt, o_s, o_v, o_l) if o_s.size
                     else tr.step_fast(traffic[name], dt))  # fmt: skip
    return out


def obstacles(changers: tuple[Changer, ...], lane: str) -> tuple[np.ndarray, ...]:
    """(s [m], v [m/s], length [m]) of the changers as obstacles for the drivers on ``lane``:
    on the lane they leave at their s, on the target lane at s + ds; each (M,)."""
    rows = [
        (float(c.car.s[0]) + (c.ds if lane == TARGET else 0.0), float(c.car.v[0]),
         float(c.car.length[0]))
        for c in changers if lane in (c.lane, TARGET)
    ]  # fmt: skip
    a = np.array(rows, dtype=float).reshape(-1, 3)
    return a[:, 0], a[:, 1], a[:, 2]


def step(
    changers: tuple[Changer, ...], leaders: dict[str, tr.LaneTraffic], lanes: dict[str, Lane],
    t: float, dt: float, v_sl: float, ego: tuple[float, float, float] | None = None,
) -> tuple[tuple[Changer, ...], tr.LaneTraffic]:  # fmt: skip
    """Advance the changers from ``t`` to ``t + dt`` [s] behind their leaders in ``leaders``
    (the lanes' snapshot at t; module docstring); ``ego``: the CAV as the target lane's
    drivers see it, (centre s [m] on the target lane, v [m/s], length [m]), or None. Returns
    (the changers still changing, those done as vehicles of the target lane at s + ds, to be
    joined to its LaneTraffic). ``v_sl`` [m/s]: the speed limit (the target lane's spawn)."""
    going, done = [], []
    tgt = leaders[TARGET]
    for c in changers:  # one or two at a time: no batch to vectorise over
        own = leaders[c.lane]
        o_s, o_v, o_l = [own.s, tgt.s - c.ds], [own.v, tgt.v], [own.length, tgt.length]
        if ego is not None:
            o_s.append(np.array([ego[0] - c.ds]))
            o_v.append(np.array([ego[1]]))
            o_l.append(np.array([ego[2]]))
        car = tr.step_fast(c.car, dt, np.concatenate(o_s), np.concatenate(o_v),
                           np.concatenate(o_l))  # fmt: skip
        if car.n == 0:  # past the end of its lane
            continue
        if t + dt < c.t_start + c.duration - 1e-9:
            going.append(Changer(c.lane, c.t_start, c.duration, c.ds, car))
        else:
            done.append((c.vid, float(car.s[0]) + c.ds, float(car.v[0]), float(car.v0[0])))
    a = np.array([d[1:] for d in done], dtype=float).reshape(-1, 3)
    params = changers[0].car.params if changers else tr.IDMParams()
    arrived = tr.spawn(lanes[TARGET], a[:, 0], a[:, 1], v_sl, params=params,
                       desired_speed=a[:, 2], ids=[d[0] for d in done])  # fmt: skip
    return tuple(going), arrived


def on_target(changers: tuple[Changer, ...], target: tr.LaneTraffic) -> tr.LaneTraffic:
    """``target`` (the target lane's LaneTraffic) with the changers added at their target-lane
    s + ds: who on the target lane could be behind the CAV (for the CAV as an obstacle)."""
    if not changers:
        return target
    cars = tr.LaneTraffic(
        np.array([c.vid for c in changers]), np.array([float(c.car.s[0]) + c.ds for c in changers]),
        np.array([float(c.car.v[0]) for c in changers]),
        np.array([float(c.car.v0[0]) for c in changers]),
        np.array([float(c.car.length[0]) for c in changers]), np.full(len(changers), np.nan),
        target.lane_length, target.params,
    )  # fmt: skip
    return tr.join(target, cars)


def truth(
    changers: tuple[Changer, ...], lanes: dict[str, Lane], t: float
) -> tuple[np.ndarray, list[str]]:
    """Ground truth of the changers at ``t`` [s]: (M, 5: x, y, yaw, v, length) and their ids
    ("<lane they leave><vid>", as on that lane)."""
    if not changers:
        return np.zeros((0, 5)), []
    s = np.array([float(c.car.s[0]) for c in changers])
    ds = np.array([c.ds for c in changers])
    a_xy = np.array([lanes[c.lane].centre.point_at(s[[k]])[0] for k, c in enumerate(changers)])
    a_h = np.array([lanes[c.lane].centre.heading_at(s[[k]])[0] for k, c in enumerate(changers)])
    target = lanes[TARGET].centre
    s_t = np.clip(s + ds, 0.0, target.length)
    w, rate = lateral_fraction(t, [c.t_start for c in changers], [c.duration for c in changers])
    v = np.array([float(c.car.v[0]) for c in changers])
    x, y, yaw, speed = pose_between(a_xy, a_h, target.point_at(s_t), target.heading_at(s_t),
                                    v, w, rate)  # fmt: skip
    length = np.array([float(c.car.length[0]) for c in changers])
    return np.column_stack([x, y, yaw, speed, length]), [f"{c.lane}{c.vid}" for c in changers]
