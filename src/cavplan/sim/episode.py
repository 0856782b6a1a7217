"""One closed-loop episode: world, clock, sensors, MEC, planner, controller, vehicle.

Clock: a fixed physics step ``physics_dt`` [s] (default 10 ms). Every 1/``plan_rate`` [s] the
ego senses, tracks and plans; the infrastructure senses ``infra_phase`` [s] after each planner
tick at ``infra_rate`` [Hz], the MEC publishes L_ext stamped with the sensing time and the link
delivers it 10–20 ms later. A planning cycle at time t only uses what has arrived by t: its own
tracks and the newest delivered L_ext; the ego state (pose, speed, acceleration) is known
exactly. The plan is tracked from the same physics step on by the lateral NMPC (default) or
the baseline follower, ``scn.controller`` (the computation time is measured, not simulated).

Main-road vehicles follow the rules (IDM along their lane, priority over the CAV), but brake for
the CAV once its box overlaps their lane (on the target lane and the parallel ones, the other
lanes of its direction); one on a parallel lane may change into the target lane
(:mod:`cavplan.sim.changing_vehicles`). The CAV's own detection in L_ext (the infrastructure
sees it too) is removed on the vehicle side: external objects within ``SELF_GATE`` [m] of the
ego's position are its own echo.
With ``scn.traffic == "sumo"`` SUMO drives the main road instead (:mod:`cavplan.sim.sumo_traffic`:
its vehicles follow the CAV once it is in the merge zone or on their lane); with
``scn.traffic == "replay"`` nobody does: the recorded vehicles ``scn.recorded`` go where they
were recorded, non-reactive (:mod:`cavplan.sim.replay`), and the collision check runs every
step (a recording can bring a vehicle anywhere); those recorded on the CAV's approach (lane
"minor") are its vehicles ahead and behind on the minor road (no vehicle ahead ``scn.lead``
then: the replay's "minor" lane is never stepped by the IDM).

Outcome: "collision" (boxes overlap; the episode stops; :attr:`Episode.collision_fault` says
whose, :mod:`cavplan.sim.attribution`), "merged" (centre past s_PGA +
``past_pga``), "stopped" (at rest before the yield line when the time is up), "timeout", or
"aborted" (the vehicle's software, a process of its own, stopped answering: the episode ends
there, :attr:`Episode.abort_reason` says why).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely

from cavplan.config import PlannerConfig
from cavplan.control.baseline import BaselineParams
from cavplan.control.nmpc import NmpcParams
from cavplan.control.tracking import BaselineTracker, NmpcTracker, SolveRecord
from cavplan.environment.objects import ObjectState, PlanningInput
from cavplan.planning.interface import PlannerLike
from cavplan.planning.planner import Planner
from cavplan.planning.result import PlanResult
from cavplan.road.geometry import box_corners
from cavplan.road.junction import Junction, Lane, load_builtin
from cavplan.road.path import wrap_angle
from cavplan.sim import changing_vehicles as cv
from cavplan.sim import replay as rp
from cavplan.sim import traffic as tr
from cavplan.sim.attribution import collision_party
from cavplan.sim.cav import CavStack, EgoDetections, PlanInfo
from cavplan.sim.minor_road import LeadVehicle, desired_speed, gap_acceptable, with_desired_speed
from cavplan.sim.perception import SensorParams, vehicle_boxes
from cavplan.sim.scenario import Scenario, check_lanes
from cavplan.sim.sensing import (
    EgoPerception,
    EgoPerceptionParams,
    InfraSensor,
    default_infra_sensors,
    sense,
)
from cavplan.v2x.faults import LinkFaultSpec
from cavplan.v2x.link import (
    Attacker,
    InfraDetections,
    InProcessLink,
    LinkError,
    MecFaultSpec,
    MecLink,
    SecureChannel,
)
from cavplan.v2x.mec import MecServer
from cavplan.v2x.radio import SimulatedLink
from cavplan.vehicle.model import VehicleModel, param_vector, step_fast

LEAD_ID = 100  # id of the minor-road vehicle ahead of the CAV
OTHER_WIDTH = 1.8  # [m] width of the main-road vehicles
PASS_INTRUSION = 0.05  # [m] a corner this deep in their lane does not stop the drivers on it
_NEAR = 9.0  # [m] centre distance below which boxes are tested for overlap


PlanRecord = PlanInfo  # what one planning cycle saw and decided (for metrics and plots)


@dataclass
class Frame:
    """Bird's-eye snapshot at a planning tick (for the animation)."""

    t: float
    ego: np.ndarray  # (4,) x, y, yaw, v
    others: np.ndarray  # (N, 6) x, y, yaw, v, length, width (ground truth)
    other_ids: tuple[str, ...]  # (N,) ids of the vehicles in ``others``
    ego_objects: np.ndarray  # (M, 2) x, y of L_ego
    ext_objects: np.ndarray  # (K, 2) x, y of L_ext (as delivered, own echo removed)
    plan_xy: np.ndarray  # (P, 2) planned positions along the route
    # Algorithm 1's candidates of the cycle: (K, P', 2) positions along the route, statuses
    candidates_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))
    candidates_status: tuple[str, ...] = ()


@dataclass
class Episode:
    """Everything recorded in one episode; arrays at the physics rate."""

    scenario: Scenario
    seed: int
    t: np.ndarray
    state: np.ndarray  # (T, 6) x, y, yaw, v, delta, a
    s: np.ndarray  # (T,) route arc length [m]
    d: np.ndarray  # (T,) route lateral offset [m]
    plans: list[PlanRecord]
    frames: list[Frame]
    min_gap: float
    min_ttc: float | None
    collision: bool
    collision_with: str | None
    outcome: str
    link_stats: dict = field(default_factory=dict)
    control: list[SolveRecord] = field(default_factory=list)  # NMPC solves (empty: baseline)
    evidence: list = field(default_factory=list)  # (t, p_rel, Evidence) per planning cycle
    traffic_stats: dict = field(default_factory=dict)  # the SUMO backend's (sim.sumo_traffic)
    abort_reason: str | None = None  # why an "aborted" episode ended (e.g. the vehicle died)
    collision_fault: str | None = None  # whose collision: "cav" or "recorded_driver"


def _lanes(j: Junction) -> dict[str, Lane]:
    """The main road's lanes by name: target, opposite and the parallel ones (parallel1, …)."""
    return {"target": j.target_lane, "opposite": j.opposite_lane,
            **{ln.name: ln for ln in j.parallel_lanes}}  # fmt: skip


@dataclass(frozen=True)
class _Entry:
    """A main-road vehicle that enters its lane at s = 0 at time ``t_enter`` [s] (or is already
    on it at t = 0 when t_enter ≤ 0)."""

    t_enter: float
    lane: str
    vid: int
    v: float
    exit_s: float
    change_s: float = np.nan  # [m] where it starts changing into the target lane (NaN: never)
    change_time: float = 0.0  # [s] the change's duration


def _s_merges(j: Junction) -> dict[str, float]:
    """The merge point's arc length [m] on each main-road lane (the projection of the ego
    route's merge point; on the target lane s_exit + target_offset)."""
    merge_xy = j.ego_route.point_at(np.array([j.s_exit]))
    out = {name: float(ln.centre.to_frenet(merge_xy)[0][0]) for name, ln in _lanes(j).items()}
    out["target"] = float(j.s_exit + j.target_offset)
    return out


def _entries(scn: Scenario, j: Junction, rng: np.random.Generator) -> list[_Entry]:
    """Where and when every main-road vehicle of the scenario appears (jittered per seed);
    ValueError if one is on a lane the junction does not have."""
    params = tr.IDMParams()
    out = []
    lanes = _lanes(j)
    check_lanes(scn, lanes)
    # x along the main road (east on the built-in junction) runs with the target and parallel
    # lanes and against the opposite one
    s_merges = _s_merges(j)
    for i, spec in enumerate(scn.vehicles):
        lane = lanes[spec.lane]
        s_merge = s_merges[spec.lane]
        f = float(np.clip(rng.normal(1.0, params.sd), params.factor_min, params.factor_max))
        speed = max(spec.v if spec.v is not None else j.v_sl * f, 0.1)
        t_m = spec.t_merge + scn.jitter_t * float(rng.standard_normal())
        ex = np.nan
        if spec.turn_off_x is not None:
            ex = s_merge + (-spec.turn_off_x if spec.lane == "opposite" else spec.turn_off_x)
        change_s = np.nan if spec.change_x is None else s_merge + spec.change_x
        t_enter = t_m - s_merge / speed
        if speed * -t_enter < lane.centre.length:  # still on the simulated road at t = 0
            out.append(_Entry(t_enter, spec.lane, i, speed, ex, change_s, spec.change_time))
    return sorted(out, key=lambda e: e.t_enter)


def _admit(
    traffic: dict[str, tr.LaneTraffic], pending: list[_Entry], t: float, j: Junction
) -> list[_Entry]:
    """Put the vehicles due by t [s] on their lanes; returns those still pending."""
    due = [e for e in pending if e.t_enter <= t + 1e-9]
    for e in due:
        s0 = e.v * (t - e.t_enter)
        new = tr.spawn(
            _lanes(j)[e.lane], [s0], [e.v], j.v_sl, desired_speed=[e.v], exit_s=[e.exit_s],
            ids=[e.vid],
        )  # fmt: skip
        traffic[e.lane] = tr.join(traffic[e.lane], new)
    return [e for e in pending if e.t_enter > t + 1e-9]


def _truth(
    traffic: dict[str, tr.LaneTraffic], j: Junction, replayed: rp.ReplayFrame | None = None,
    changers: tuple[cv.Changer, ...] = (), t_now: float = 0.0,
) -> tuple[np.ndarray, list[str]]:  # fmt: skip
    """Ground truth (N, 6: x, y, yaw, v, length, width) and ids of all other vehicles; the
    ``"minor"`` entry of ``traffic`` drives along the ego route (the ego lane), ``changers``
    between a parallel lane and the target lane at time ``t_now`` [s]
    (:mod:`cavplan.sim.changing_vehicles`). With
    ``replayed`` the vehicles of its lanes (rp.LANES) are its recorded poses (not their lane's
    s)."""
    rows, ids = [], []
    if replayed is not None:
        traffic = {k: t for k, t in traffic.items() if k not in rp.LANES}
    if all(t.n == 0 for t in traffic.values()) and not changers:
        return rp.truth(replayed) if replayed is not None else (np.zeros((0, 6)), ids)
    lanes = {**_lanes(j), "minor": j.ego_lane}
    for name, t in traffic.items():
        lane = lanes[name]
        x, y, yaw, v = tr.poses(t, lane)
        for k in range(t.n):
            rows.append((x[k], y[k], yaw[k], v[k], t.length[k], OTHER_WIDTH))
            ids.append(f"{name}{int(t.ids[k])}")
    out = np.array(rows, dtype=float).reshape(-1, 6)
    if changers:
        between, between_ids = cv.truth(changers, _lanes(j), t_now)
        between = np.column_stack([between, np.full(len(between_ids), OTHER_WIDTH)])
        out, ids = np.vstack([out, between]), ids + between_ids
    if replayed is not None:
        more, more_ids = rp.truth(replayed)
        out, ids = np.vstack([out, more]), ids + more_ids
    return out, ids


def _ego_obstacle(
    x: np.ndarray, lane: Lane, length: float, width: float, traffic: tr.LaneTraffic,
    s_guess: float, anyone: bool = False,
) -> tuple[float, float] | None:  # fmt: skip
    """(centre s [m], v [m/s]) of the CAV as an obstacle for the vehicles on ``lane``, or None.

    A driver on the lane brakes for the CAV once a corner of its box is more than
    ``PASS_INTRUSION`` on the lane (|d| < width/2 − PASS_INTRUSION; a corner at the edge is
    passed) while the CAV does not drive against the lane: the obstacle's rear is the most
    upstream corner on the lane, its speed the CAV's speed along the lane (≥ 0). Nobody needs
    to brake (None) if no vehicle on the lane is behind the CAV (``anyone``: wherever they are,
    e.g. for a lane change into the lane). ``s_guess`` [m]: the CAV's approximate arc length on
    the lane (the projection searches ±30 m around it).
    """
    if traffic.n == 0 and not anyone:
        return None
    reach = 0.5 * np.hypot(length, width)
    s_c, d_c = lane.centre.to_frenet_near(x[:2], s_guess, window=30.0)
    if abs(d_c) > 0.5 * lane.width + reach or not (anyone or np.any(traffic.s < s_c + reach)):
        return None
    along = float(np.cos(x[2] - np.interp(s_c, lane.centre.s, lane.centre.heading)))
    if along < 0.0:
        return None
    if abs(d_c) + 0.5 * width < 0.5 * lane.width and along > 0.999:  # inside, aligned
        return s_c, float(x[3]) * along
    corners = box_corners(x[0], x[1], x[2], length, width)
    s_k, d_k = lane.centre.to_frenet(corners)
    on = np.abs(d_k) < 0.5 * lane.width - PASS_INTRUSION
    if not on.any():
        return None
    return float(np.min(s_k[on])) + 0.5 * length, float(x[3]) * along


def _step_lead(
    traffic: dict[str, tr.LaneTraffic], j: Junction, lead: LeadVehicle, released: bool,
    v_curve: float, s_merge_target: float, dt: float,
) -> tuple[dict[str, tr.LaneTraffic], bool]:  # fmt: skip
    """One step of the minor-road vehicle (:mod:`cavplan.sim.minor_road`); returns the traffic
    (the vehicle moved to the target lane once past the curve exit) and the release flag."""
    m = traffic["minor"]
    m = with_desired_speed(m, desired_speed(m.s, j, v_curve, lead.b_curve))
    front = float(m.s[0] + 0.5 * m.length[0])
    if not released and front >= j.s_stop - 5.0:
        released = gap_acceptable(traffic["target"], s_merge_target, lead.critical_gap)
    if released:
        m = tr.step_fast(m, dt)
    else:  # a standing obstacle: the IDM stops with its front s0 before the yield line (its
        # front never passes the obstacle, which it would then no longer follow: it arrives
        # at curve speed and the IDM brakes up to a_phys)
        m = tr.step_fast(m, dt, [j.s_stop + m.params.s0], [0.0], 0.0)
    out = dict(traffic)
    if m.n and m.s[0] >= j.s_exit:
        moved = tr.spawn(
            j.target_lane, [float(m.s[0]) + j.target_offset], [float(m.v[0])], j.v_sl,
            desired_speed=[j.v_sl], ids=[int(m.ids[0])],
        )  # fmt: skip
        out["target"] = tr.join(out["target"], moved)
        m = m.select(np.zeros(m.n, dtype=bool))
    out["minor"] = m
    return out, released


def _ttc(
    x: np.ndarray, lane: Lane, traffic: tr.LaneTraffic, ego_len: float, s_guess: float
) -> float:
    """Time to collision [s] with the vehicles ahead and behind on the target lane once the
    CAV drives along it (|d| < 1 m, |Δψ| < 30°); inf if nobody is closing in. ``s_guess``:
    the CAV's approximate arc length on the lane."""
    if traffic.n == 0:
        return np.inf
    s_e, d = lane.centre.to_frenet_near(x[:2], s_guess, window=30.0)
    dpsi = float(wrap_angle(x[2] - np.interp(s_e, lane.centre.s, lane.centre.heading)))
    if abs(d) >= 1.0 or abs(dpsi) >= np.deg2rad(30.0):
        return np.inf
    v_e = float(x[3] * np.cos(dpsi))
    gap = np.abs(traffic.s - s_e) - 0.5 * (traffic.length + ego_len)
    closing = np.where(traffic.s > s_e, v_e - traffic.v, traffic.v - v_e)
    ok = (closing > 1e-6) & (gap > 0)
    return float(np.min(gap[ok] / closing[ok])) if ok.any() else np.inf


def world_sensors(
    scn: Scenario, j: Junction
) -> tuple[EgoPerception, list[tuple[InfraSensor, float]]]:
    """The sensor models of the world: the ego's, and the infrastructure sensors with the
    position σ [m] they report (the nominal one, also under ``noise_factor``)."""
    k = scn.noise_factor
    ego = EgoPerceptionParams()
    ego = ego.model_copy(update={"sensor": _noisier(ego.sensor, k)})
    infra = [
        (sn.model_copy(update={"sensor": _noisier(sn.sensor, k)}), sn.sensor.sigma_pos)
        for sn in default_infra_sensors(j)
    ]
    return EgoPerception(j, ego), infra


def _noisier(p: SensorParams, k: float) -> SensorParams:
    return p if k == 1.0 else p.model_copy(update={"sigma_pos": p.sigma_pos * k,
                                                   "sigma_v": p.sigma_v * k})  # fmt: skip


ORACLE_SIGMA_POS, ORACLE_SIGMA_V = 0.1, 0.05  # [m], [m/s] σ the oracle reports


def oracle_objects(others: np.ndarray, ids: list[str], t: float) -> tuple[ObjectState, ...]:
    """Every other vehicle as an L_ego object, from the ground truth at t [s] (x, y, yaw, v,
    length, width): what the oracle baseline knows (no occlusion, no range limit, no noise;
    the planner predicts them at constant speed)."""
    return tuple(
        ObjectState(ids[k], *map(float, others[k, :4]), "ego", t, length=float(others[k, 4]),
                    width=float(others[k, 5]), sigma_pos=ORACLE_SIGMA_POS,
                    sigma_v=ORACLE_SIGMA_V)
        for k in range(others.shape[0])
    )  # fmt: skip


def _collision(
    x: np.ndarray, others: np.ndarray, ids: list[str], replayed, ego_len: float, ego_w: float
) -> tuple[str, str] | None:
    """(id, party at fault) of the first vehicle whose box overlaps the CAV's (state x), or
    None; ``others`` (N, 6) = (x, y, ψ, v, length, width) of the others [SI]."""
    if not others.shape[0]:
        return None
    # (a box lies within half its diagonal of its centre: long recorded ones too)
    reach = 0.5 * (np.hypot(ego_len, ego_w) + np.hypot(others[:, 4], others[:, 5]))
    near = np.hypot(others[:, 0] - x[0], others[:, 1] - x[1]) < np.maximum(_NEAR, reach)
    if not near.any():
        return None
    ego_box = vehicle_boxes(x[None, :3], ego_len, ego_w)[0]
    boxes = vehicle_boxes(others[near, :3], others[near, 4], others[near, 5])
    hit = shapely.intersects(ego_box, boxes)
    if not hit.any():
        return None
    first = np.flatnonzero(near)[np.flatnonzero(hit)[0]]
    recorded = replayed is not None and ids[first] in replayed.names
    return ids[first], collision_party(x[:4], others[first, :4], recorded)


def _infra_detections(
    rng: np.random.Generator, infra, j: Junction, t: float, others: np.ndarray, x: np.ndarray,
    ego_len: float, ego_w: float,
) -> InfraDetections:  # fmt: skip
    """What the infrastructure sensors ``infra`` ((sensor, σ) each) detect at t [s] of the
    others and the CAV, on the main road's lanes."""
    truth_all = np.vstack([others, [[x[0], x[1], x[2], x[3], ego_len, ego_w]]])
    lanes = (j.target_lane, j.opposite_lane, *j.parallel_lanes)
    parts = [
        (i, *sense(rng, np.array([sn.x, sn.y]), sn.yaw, truth_all[:, :4], truth_all[:, 4],
                   truth_all[:, 5], j, lanes, sn.sensor, j.infra_fov), sigma)
        for i, (sn, sigma) in enumerate(infra)
    ]  # fmt: skip
    return InfraDetections(
        t,
        np.concatenate([np.full(p[1].size, p[0]) for p in parts]),
        np.concatenate([p[1] for p in parts]),
        np.concatenate([p[2] for p in parts]),
        np.concatenate([p[3] for p in parts]),
        np.concatenate([np.full(p[1].size, p[4]) for p in parts]),
    )


def _ego_detections(
    scn: Scenario, sensors, rng: np.random.Generator, x: np.ndarray, others: np.ndarray,
    ids: list[str], t: float,
) -> EgoDetections:  # fmt: skip
    """What the CAV's sensors detect at a planning tick (the oracle: the others themselves)."""
    if scn.perception == "oracle":
        none = np.zeros(0)
        return EgoDetections(none.astype(str), none, none, oracle_objects(others, ids, t))
    return EgoDetections(*sensors.sense(rng, x[:2], float(x[2]), others[:, :4], others[:, 4],
                                        others[:, 5]))  # fmt: skip


def _frame(t: float, x: np.ndarray, others: np.ndarray, ids, info: PlanInfo, route) -> Frame:
    """The animation's frame of a planning cycle."""
    cand = route.point_at(info.candidates_s.ravel()).reshape(*info.candidates_s.shape, 2)
    return Frame(t, x[:4].copy(), others.copy(), tuple(ids), info.ego_xy, info.ext_xy,
                 route.point_at(info.plan_s[::5]), cand, info.candidates_status)  # fmt: skip


def make_tracker(
    scn: Scenario, route, model: VehicleModel, a_perp_max: float,
    controller: BaselineParams | NmpcParams | None = None, record: bool = False,
) -> BaselineTracker | NmpcTracker:  # fmt: skip
    """The tracker ``scn.controller`` names, with ``controller`` as its settings (default: the
    vehicle's parameters and the planner's a⊥,max for the NMPC, the baseline gains);
    ``record``: the NMPC tracker keeps every OCP it poses (:attr:`NmpcTracker.problems`)."""
    if scn.controller == "baseline":
        if controller is not None and not isinstance(controller, BaselineParams):
            raise ValueError("the baseline controller takes BaselineParams")
        return BaselineTracker(route, model, controller or BaselineParams())
    if controller is not None and not isinstance(controller, NmpcParams):
        raise ValueError("the NMPC controller takes NmpcParams")
    params = controller or NmpcParams(
        wheelbase=model.wheelbase, v_char=model.v_char, delta_max=model.delta_max,
        delta_rate_max=model.delta_rate_max, a_min=model.a_min, a_max=model.a_max,
        a_perp_max=a_perp_max,
    )  # fmt: skip
    # the lead times are the nominal actuator lags (VehicleModel defaults), not the simulated
    # ones: a scenario with another steer_lag tests the robustness to the mismatch
    return NmpcTracker(route, params, rate=scn.control_rate, record=record)


def _closing_sumo(run: Callable[..., Episode]) -> Callable[..., Episode]:
    """Close the episode's SUMO session (``scn.traffic == "sumo"``) however it ends."""

    @functools.wraps(run)
    def wrapper(scn: Scenario, *args, **kwargs) -> Episode:
        try:
            return run(scn, *args, **kwargs)
        finally:
            if scn.traffic == "sumo":
                from cavplan.sim.sumo_traffic import close_active

                close_active()

    return wrapper


@_closing_sumo
def run_episode(
    scn: Scenario,
    seed: int,
    planner: PlannerLike | None = None,
    controller: BaselineParams | NmpcParams | None = None,
    model: VehicleModel | None = None,
    record_frames: bool = True,
    tracker: BaselineTracker | NmpcTracker | None = None,
    transport: Callable[[SimulatedLink], MecLink] | None = None,
    cav: CavStack | None = None,
    recorder: Callable[[PlanningInput, PlanResult], None] | None = None,
) -> Episode:
    """Simulate one episode of ``scn`` with ``seed`` (module docstring). ``planner``: any
    :class:`~cavplan.planning.interface.PlannerLike` (default the paper's planner on the
    built-in junction); ``controller`` overrides the settings of the tracker ``scn.controller``
    selects (its type must match); ``tracker`` replaces the tracker altogether (it must be
    fresh); ``transport`` makes the MEC link from the episode's simulated radio link (default:
    the MEC in this process, :class:`cavplan.v2x.link.InProcessLink`; the caller closes what it
    made); ``cav`` the vehicle's software (default :class:`cavplan.sim.cav.CavStack` in this
    process, with ``tracker``); ``recorder`` is called with the input and the result of every
    planning call. ``scn.traffic == "sumo"``: SUMO drives the main road
    (:mod:`cavplan.sim.sumo_traffic`; the minor-road vehicle ahead stays on the internal model
    until it has merged); ``"replay"``: ``scn.recorded`` replayed (:mod:`cavplan.sim.replay`)."""
    planner = planner or Planner(load_builtin("occluded_yield_junction"), PlannerConfig())
    j, cfg = planner.junction, planner.config
    model = model or VehicleModel(wheelbase=cfg.vehicle.wheelbase, tau_delta=scn.steer_lag)
    tracker = tracker or make_tracker(scn, j.ego_route, model, cfg.limits.a_perp_max, controller)
    ego_len, ego_w = cfg.vehicle.length, cfg.vehicle.width
    r_traffic, r_ego, r_infra, r_link, r_init = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5)
    )
    traffic = {name: tr.spawn(lane, [], [], j.v_sl) for name, lane in _lanes(j).items()}
    entries = _entries(scn, j, r_traffic)
    pending = _admit(traffic, entries, 0.0, j) if scn.traffic == "idm" else []
    main = _lanes(j)  # the lanes the IDM steps; the CAV is an obstacle on those of its direction
    # lane changes into the target lane (sim.changing_vehicles): to come (from where the lanes
    # are beside each other; never if nowhere), under way
    changes_due = cv.due(entries, main)
    changers: tuple[cv.Changer, ...] = ()
    with_ego = ("target", *(ln.name for ln in j.parallel_lanes))
    s_merges = _s_merges(j)  # (the CAV's s on a parallel lane: its target-lane s + the shift)
    s_shift = {name: s_m - s_merges["target"] for name, s_m in s_merges.items()}
    lanes, idm = {**_lanes(j), "minor": j.ego_lane}, tr.IDMParams()  # (the replay's, rp.LANES)
    replay = rp.replay_table(scn.recorded, lanes) if scn.traffic == "replay" else None
    replayed = None
    lead = scn.lead
    released = True
    if lead is not None:
        v_lead = scn.ego_v0 if lead.v is None else lead.v
        traffic["minor"] = tr.spawn(
            j.ego_lane, [scn.ego_s0 + lead.gap], [v_lead], j.v_sl, desired_speed=[max(v_lead, 0.1)],
            ids=[LEAD_ID],
        )  # fmt: skip
        released = False
        radius = min(j.params.s_curve_radius, j.params.turn_radius)
        v_curve = float(np.sqrt(cfg.limits.a_perp_max * radius))
        s_merge_target = j.s_exit + j.target_offset
    route = j.ego_route
    v0 = max(scn.ego_v0 + scn.jitter_ego_v * float(r_init.standard_normal()), 0.0)
    xy0 = route.from_frenet(np.array([scn.ego_s0]), np.array([scn.ego_d0]))[0]
    yaw0 = float(route.heading_at(np.array([scn.ego_s0]))[0]) + scn.ego_dpsi0
    x = np.array([xy0[0], xy0[1], yaw0, v0, 0.0, 0.0])
    sumo = None
    if scn.traffic == "sumo":  # lazy import: the 'sumo' extra
        from cavplan.sim.sumo_traffic import SumoTraffic

        if any(e.lane not in ("target", "opposite") for e in entries):
            raise ValueError("traffic 'sumo' drives the target and opposite lanes only, not "
                             "the parallel lanes")  # fmt: skip

        sumo = SumoTraffic(j, entries, scn.physics_dt, seed, ego_len, ego_w, x, scn.ego_s0,
                           OTHER_WIDTH)  # fmt: skip
        traffic.update(sumo.snapshot())

    sensors, infra = world_sensors(scn, j)  # the world's part: the sensor models
    link = SimulatedLink(scn.link, r_link, LinkFaultSpec(scn.link_fault, scn.fault_start))
    fault = MecFaultSpec(scn.mec_fault, scn.fault_start, scn.fault_offset)
    if transport is not None and scn.link_fault in ("replayed", "forged"):
        raise ValueError(f"link fault {scn.link_fault!r} is simulated on the in-process link only")
    if transport is None:
        mec_link: MecLink = InProcessLink(
            MecServer(_lanes(j)), link, j, fault,
            SecureChannel.ephemeral() if scn.link_security else None,
            Attacker(scn.link_fault, scn.fault_start)
            if scn.link_fault in ("replayed", "forged") else None,
        )  # fmt: skip
    else:
        mec_link = transport(link)
    if cav is not None and recorder is not None:
        raise ValueError("recorder goes with the default CAV stack (give the stack its own)")
    if cav is None:
        cav = CavStack(scn, planner, tracker, keep_candidates=record_frames, recorder=recorder)
    evidence: list = []

    dt = scn.physics_dt
    n_steps = int(round(scn.duration / dt))
    plan_every = max(int(round(1.0 / (scn.plan_rate * dt))), 1)
    infra_every = max(int(round(1.0 / (scn.infra_rate * dt))), 1)
    infra_offset = int(round(scn.infra_phase / dt)) % infra_every

    ts = np.empty(n_steps + 1)
    states = np.empty((n_steps + 1, 6))
    s_log, d_log = np.empty(n_steps + 1), np.empty(n_steps + 1)
    plans: list[PlanRecord] = []
    frames: list[Frame] = []
    min_gap, min_ttc = np.inf, np.inf
    collision_with: str | None = None
    collision_fault: str | None = None
    outcome = "timeout"
    last = n_steps
    abort_reason: str | None = None
    vp = param_vector(model)
    # farther than _NEAR from the main road (both lanes) the CAV cannot meet its traffic
    main_road = shapely.union_all([ln.polygon for ln in _lanes(j).values()])
    shapely.prepare(main_road)
    s_e = scn.ego_s0
    for k in range(n_steps + 1):
        t = k * dt
        if pending:
            pending = _admit(traffic, pending, t, j)
        plan_tick = k % plan_every == 0
        if replay is not None:  # the recorded vehicles at t; per lane (the TTC's) at a tick
            replayed = rp.replay_frame(replay, lanes, t)
            if plan_tick:
                traffic.update(rp.lane_traffic(replayed, lanes, idm, (j.s_exit, j.target_offset)))
        s_e, d_e = route.to_frenet_near(x[:2], s_e)
        dpsi_e = float(wrap_angle(x[2] - np.interp(s_e, route.s, route.heading)))
        ts[k], states[k], s_log[k], d_log[k] = t, x, s_e, d_e
        near_road = bool(shapely.distance(main_road, shapely.points(x[0], x[1])) < _NEAR)
        minor_present = lead is not None and traffic["minor"].n > 0
        check = near_road or minor_present or replay is not None
        if plan_tick or check or (scn.external and k % infra_every == infra_offset):
            others, other_ids = _truth(traffic, j, replayed, changers, t)

        # collision check (boxes overlap): main-road vehicles cannot be near before the CAV is
        # near the main road (replayed ones can: checked always); the minor-road vehicle ahead
        # can always be
        contact = _collision(x, others, other_ids, replayed, ego_len, ego_w) if check else None
        if contact is not None:
            (collision_with, collision_fault), outcome, last = contact, "collision", k
            break
        if s_e >= j.s_pga + scn.past_pga:
            outcome, last = "merged", k
            break

        # infrastructure: sense, MEC, send
        if scn.external and k % infra_every == infra_offset:
            mec_link.publish(_infra_detections(r_infra, infra, j, t, others, x, ego_len, ego_w))
        # a vehicle process checks the envelopes itself (cavplan.services.vehicle_service)
        raw = cav.wants_raw
        deliveries = mec_link.deliver_raw(t) if raw else mec_link.deliver(t)

        # the CAV: deliveries, a planning cycle at the planning ticks, the command
        det = _ego_detections(scn, sensors, r_ego, x, others, other_ids, t) if plan_tick else None
        try:
            delta_cmd, a_cmd, info = cav.step(t, x, s_e, d_e, dpsi_e, det, deliveries)
        except LinkError as exc:  # the vehicle process has died or stopped answering
            outcome, last, abort_reason = "aborted", k, str(exc)
            break
        if info is not None:
            plans.append(info)
            if info.evidence is not None:
                evidence.append((t, info.p_rel, info.evidence))
            if others.shape[0]:
                ego_box = vehicle_boxes(x[None, :3], ego_len, ego_w)[0]
                boxes = vehicle_boxes(others[:, :3], others[:, 4], others[:, 5])
                min_gap = min(min_gap, float(np.min(shapely.distance(ego_box, boxes))))
            if near_road:
                ttc = _ttc(x, j.target_lane, traffic["target"], ego_len, s_e + j.target_offset)
                min_ttc = min(min_ttc, ttc)
            if record_frames:
                frames.append(_frame(t, x, others, other_ids, info, route))

        # physics
        x = step_fast(x, np.array([delta_cmd, a_cmd]), dt, vp)
        if lead is not None and traffic["minor"].n:
            traffic, released = _step_lead(traffic, j, lead, released, v_curve, s_merge_target, dt)
        if replay is not None:  # the recording moves the main road, blind to the CAV
            continue
        if sumo is not None:  # SUMO moves the main road, with the CAV at x
            traffic = sumo.step(traffic, x, t + dt)
            continue
        ego_on: dict[str, tuple[float, float]] = {}  # the CAV on the lanes of its direction
        for name in with_ego if near_road else ():
            seen = cv.on_target(changers, traffic[name]) if name == "target" else traffic[name]
            ob = _ego_obstacle(x, main[name], ego_len, ego_w, seen,
                               s_e + j.target_offset + s_shift[name])  # fmt: skip
            if ob is not None:
                ego_on[name] = ob
        at_t = traffic  # the leaders of the changers
        traffic = cv.step_lanes(traffic, changers, main, ego_on, ego_len, dt)
        if changers:
            ob = ego_on.get("target")
            changers, arrived = cv.step(changers, at_t, main, t, dt, j.v_sl,
                                        None if ob is None else (*ob, ego_len))  # fmt: skip
            traffic["target"] = tr.join(traffic["target"], arrived)
        if changes_due:  # (the CAV on the target lane takes room there, whoever is behind)
            ob = ego_on.get("target")
            if ob is None and near_road:
                ob = _ego_obstacle(x, j.target_lane, ego_len, ego_w, traffic["target"],
                                   s_e + j.target_offset, anyone=True)  # fmt: skip
            cav_on = None if ob is None else (*ob, ego_len)
            traffic, new, changes_due = cv.start(traffic, changes_due, main, t + dt, changers,
                                                 cav_on)  # fmt: skip
            changers += new

    n = last + 1
    traffic_stats = sumo.close() if sumo is not None else {}
    if outcome == "timeout" and states[last, 3] < 0.05 and s_log[last] < planner.s_stop_ref + 1.0:
        outcome = "stopped"
    return Episode(
        scenario=scn,
        seed=seed,
        t=ts[:n],
        state=states[:n],
        s=s_log[:n],
        d=d_log[:n],
        plans=plans,
        frames=frames,
        min_gap=min_gap,
        min_ttc=None if not np.isfinite(min_ttc) else min_ttc,
        collision=outcome == "collision",
        collision_with=collision_with,
        collision_fault=collision_fault,
        outcome=outcome,
        link_stats={
            **mec_link.stats(),
            **(cav.stats() if abort_reason is None else {}),  # a dead vehicle has none
        },
        control=cav.control_log if abort_reason is None else [],
        evidence=evidence,
        traffic_stats=traffic_stats,
        abort_reason=abort_reason,
    )
