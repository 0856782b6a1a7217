"""ExtractObjectsForRiskModel (Algorithm 1, line 3): L_ego and L_ext used in parallel.

Rules, in order (each dropped object is reported with its reason):
1. invalid — non-finite or negative fields; future — timestamp beyond t_now + tolerance;
   stale — older than max_object_age (L_ext objects: max_external_age). A missing external
   message, one older than max_external_age, or p_rel below p_rel_min, makes the planner fall
   back to L_ego alone (reason "external_unused"). Up to that age the last L_ext stays in use:
   what it lists is predicted to now, and what it cannot list (a vehicle that came into sight
   after it was sent) is covered by the virtual vehicle, which advances from the
   infrastructure's end of sight at v_sl for the list's age. A held list
   (``PlanningInput.held``, see ``EnvironmentParams.commit_hold``) stays in use up to
   max_external_age + commit_hold.
2. duplicate — an external object within the nearest-neighbour gate of an ego object: the pair
   is one object, and the estimate with the smaller position σ predicted to t_now is kept (the
   ego's on a tie); with ``EnvironmentParams.fusion = "t2t_ci"`` the pair is instead fused by
   covariance intersection (:mod:`cavplan.environment.fusion`, the baseline; reason "fused").
3. lane — on a priority lane (the target lane, heading within the gate) the object enters the
   risk model; on the ego path ahead of the ego it is a lead vehicle (eq. 4); on the opposite lane
   it is ignored under the rational-driver assumption — unless it clearly violates the rules,
   moving in the target lane's direction (wrong way, overtaking): then it enters the risk model
   projected onto the target lane, with no speed-limit assumption (``violators``); elsewhere it
   is off the route.
Predictions are compensated for the object's age, and bounded by the reachable interval of a
rational driver. A virtual vehicle at the end of sight of the source in use is always added
(unless ``RiskParams.virtual_vehicle`` is off: the oracle baseline).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from cavplan.config import PlannerConfig
from cavplan.environment.fusion import fuse_pair
from cavplan.environment.objects import ObjectState, PlanningInput
from cavplan.risk.model import ObjectPredictions
from cavplan.road.junction import Junction
from cavplan.road.visibility import end_of_sight_upstream
from cavplan.safety.reachability import reachable_interval

VIRTUAL_ID = "virtual_eos"


@dataclass(frozen=True)
class RelevantObjects:
    """L_rel ∪ O_virt for the risk model, lead vehicles for eq. 4, and what was decided."""

    risk_objects: ObjectPredictions
    leaders: ObjectPredictions
    leader_on_ego_lane: np.ndarray  # (N_L,) True for lead vehicles on the minor road
    p_rel: float
    use_external: bool
    eos_upstream: float
    dropped: dict[str, list[str]] = field(default_factory=dict)
    violators: tuple[str, ...] = ()  # kept against the rational-driver assumption


def _stack(rows: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, float]], g: int):
    if not rows:
        z = np.zeros((0, g))
        return ObjectPredictions(mu=z, sigma=z, v=z, length=np.zeros(0), ids=())
    return ObjectPredictions(
        mu=np.stack([r[1] for r in rows]),
        sigma=np.stack([r[2] for r in rows]),
        v=np.stack([r[3] for r in rows]),
        length=np.array([r[4] for r in rows]),
        ids=tuple(r[0] for r in rows),
        hidden=np.array([len(r) > 5 and r[5] for r in rows], dtype=bool),
    )


def _predict_along(
    obj: ObjectState,
    s_lane: float,
    v_lane: float,
    t: np.ndarray,
    age: float,
    cfg: PlannerConfig,
    v_sl: float,
    lane_name: str,
    assume_rational: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """μ, σ, v on the grid t, compensated by the object's age and clipped to the reachable set."""
    tt = t + age
    sf = cfg.safety
    if obj.prediction is not None and obj.prediction.lane == lane_name:
        p = obj.prediction
        mu = np.interp(tt, p.t, p.mu, right=np.nan)
        sig = np.interp(tt, p.t, p.sigma, right=np.nan)
        # beyond the supplied horizon: constant-velocity extrapolation with growing σ
        v_end = (p.mu[-1] - p.mu[-2]) / (p.t[-1] - p.t[-2])
        tail = np.isnan(mu)
        mu[tail] = p.mu[-1] + v_end * (tt[tail] - p.t[-1])
        sig[tail] = p.sigma[-1] + cfg.risk.sigma_accel * (tt[tail] - p.t[-1]) ** 2 / 2
        v = np.gradient(mu, t) if t.size > 1 else np.full_like(t, v_lane)
        v0 = v_lane
    else:
        mu = s_lane + v_lane * tt
        sa = cfg.risk.sigma_accel
        sig = np.sqrt(obj.sigma_pos**2 + (obj.sigma_v * tt) ** 2 + (0.5 * sa * tt * tt) ** 2)
        v = np.full_like(t, v_lane)
        v0 = v_lane
    rational = assume_rational and v0 <= v_sl * sf.speeding_tolerance
    v_cap = v_sl * sf.speeding_tolerance if rational else max(v0, 0.0) * 1.2 + 1.0
    lo, hi = reachable_interval(s_lane, v0, tt, v_cap, sf.other_accel_max, sf.other_brake_lead)
    mu = np.clip(mu, lo, hi)
    v = np.clip(v, 0.0, v_cap)
    # the prediction's spread cannot exceed the reachable interval (±2σ ≈ its width) widened by
    # the measurement's own uncertainty
    cap = np.sqrt((0.25 * (hi - lo)) ** 2 + obj.sigma_pos**2)
    sig = np.clip(sig, cfg.risk.sigma_min, np.maximum(cap, cfg.risk.sigma_min))
    return mu, sig, v


def _sigma_now(obj: ObjectState, t_now: float) -> float:
    """Position σ [m] of an object predicted to t_now: from its own prediction if it has one,
    else σ_pos² + (σ_v · age)² (the estimates of a pair are compared at the same time)."""
    age = max(t_now - obj.timestamp, 0.0)
    if obj.prediction is not None:
        return float(np.interp(age, obj.prediction.t, obj.prediction.sigma))
    return float(np.hypot(obj.sigma_pos, obj.sigma_v * age))


def extract_relevant_objects(
    junction: Junction,
    s_ego: float,
    inp: PlanningInput,
    t: np.ndarray,
    cfg: PlannerConfig,
    eos_ego: float | None = None,
) -> RelevantObjects:
    """Select, deduplicate, project and predict the objects the planner must respect.

    eos_ego: the ego's own end of sight upstream of the merge point [m]; computed from the
    occluders when not given (the planner passes its pre-computed table value).
    """
    env, rk = cfg.environment, cfg.risk
    dropped: dict[str, list[str]] = {}

    def drop(reason: str, obj: ObjectState) -> None:
        dropped.setdefault(reason, []).append(obj.id)

    ext_alive = inp.external_timestamp is not None and np.isfinite(inp.external_timestamp)
    ext_age = 0.0
    max_ext_age = env.max_external_age + (env.commit_hold if inp.held else 0.0)
    if ext_alive:
        ext_age = inp.t_now - float(inp.external_timestamp)
        ext_alive = -env.future_tolerance <= ext_age <= max_ext_age
    use_external = bool(ext_alive and inp.p_rel >= rk.p_rel_min)
    p_rel = float(inp.p_rel) if use_external else rk.p_rel_ego

    kept: list[ObjectState] = []
    for obj in inp.objects:
        if not obj.is_finite():
            drop("invalid", obj)
        elif obj.timestamp > inp.t_now + env.future_tolerance:
            drop("future", obj)
        elif inp.t_now - obj.timestamp > (
            max_ext_age if obj.source == "external" else env.max_object_age
        ):
            drop("stale", obj)
        elif obj.source == "external" and not use_external:
            drop("external_unused", obj)
        else:
            kept.append(obj)
    ego_objs = [o for o in kept if o.source == "ego"]
    final: list[ObjectState] = list(ego_objs)
    if ego_objs:
        exy = np.array([[o.x, o.y] for o in ego_objs])
    for o in kept:
        if o.source != "external":
            continue
        dist = np.hypot(exy[:, 0] - o.x, exy[:, 1] - o.y) if ego_objs else np.zeros(0)
        i = int(np.argmin(dist)) if dist.size else -1
        if i < 0 or dist[i] > env.duplicate_gate:
            final.append(o)
        elif env.fusion == "t2t_ci" and final[i].source == "ego":
            drop("fused", final[i])
            drop("fused", o)
            final[i] = fuse_pair(final[i], o, inp.t_now)
        elif _sigma_now(o, inp.t_now) < _sigma_now(final[i], inp.t_now):
            drop("duplicate", final[i])  # the external estimate is the more accurate one
            final[i] = o
        else:
            drop("duplicate", o)

    gate = np.deg2rad(env.heading_gate_deg)
    tl, route = junction.target_lane, junction.ego_route
    risk_rows, lead_rows, on_ego, violators = [], [], [], []
    if final:
        # one vectorised projection of all objects onto both paths
        xy = np.array([[o.x, o.y] for o in final])
        yaw = np.array([o.yaw for o in final])
        on_priority = np.zeros(len(final), dtype=bool)
        for poly in junction.priority_lanes:
            on_priority |= shapely.intersects_xy(poly, xy[:, 0], xy[:, 1])
        on_ego_lane = shapely.intersects_xy(junction.ego_lane.polygon, xy[:, 0], xy[:, 1])
        on_opposite = shapely.intersects_xy(junction.opposite_lane.polygon, xy[:, 0], xy[:, 1])
        s_t, _, dpsi_t = tl.centre.pose_to_frenet(xy, yaw)
        s_r, _, dpsi_r = route.pose_to_frenet(xy, yaw)
    for n, o in enumerate(final):
        age = max(inp.t_now - o.timestamp, 0.0)
        if on_priority[n]:
            if abs(dpsi_t[n]) > gate:
                drop("wrong_direction", o)
                continue
            v_lane = o.v * float(np.cos(dpsi_t[n]))
            mu, sig, v = _predict_along(
                o, float(s_t[n]), v_lane, t, age, cfg, junction.v_sl, tl.name
            )
            risk_rows.append((o.id, mu - junction.target_offset, sig, v, o.length))
            if float(s_t[n]) - junction.target_offset > max(s_ego, junction.s_exit):
                lead_rows.append((o.id, mu - junction.target_offset, sig, v, o.length))
                on_ego.append(False)
        elif on_ego_lane[n]:
            if float(s_r[n]) <= s_ego or abs(dpsi_r[n]) > gate:
                drop("behind_or_oncoming", o)
                continue
            v_lane = o.v * float(np.cos(dpsi_r[n]))
            mu, sig, v = _predict_along(o, float(s_r[n]), v_lane, t, age, cfg, junction.v_sl, "ego")
            lead_rows.append((o.id, mu, sig, v, o.length))
            on_ego.append(True)
        elif on_opposite[n] and abs(dpsi_t[n]) <= gate:
            # clearly violating the rules (wrong way or overtaking on the opposite lane, in the
            # target lane's direction): no rational-driver assumption, it may cut in anywhere
            v_lane = o.v * float(np.cos(dpsi_t[n]))
            mu, sig, v = _predict_along(
                o, float(s_t[n]), v_lane, t, age, cfg, junction.v_sl, "", assume_rational=False
            )
            risk_rows.append((o.id, mu - junction.target_offset, sig, v, o.length))
            violators.append(o.id)
        elif on_opposite[n]:
            drop("rational_driver", o)
        else:
            drop("off_route", o)

    # virtual vehicle at the end of sight of the source in use (MATH.md §4)
    if eos_ego is None:
        ego_xy = route.point_at(np.array([s_ego]))[0]
        eos_ego = end_of_sight_upstream(junction, ego_xy, rk.ego_sensor_range)
    # a vehicle confirm_delay in sight may not be listed yet; L_ext shows the world ext_age ago
    eos = float(eos_ego) - junction.v_sl * rk.confirm_delay
    if use_external:
        eos_ext = junction.params.infra_fov_length - junction.v_sl * (
            rk.confirm_delay + max(ext_age, 0.0)
        )
        eos = max(eos, eos_ext)  # the longer of the two sights, both in use
    s_merge_target = junction.s_exit + junction.target_offset
    s_virt = s_merge_target - eos - 0.5 * cfg.safety.other_length
    if junction.s_pga <= s_ego:
        s_virt = -np.inf
    if np.isfinite(s_virt) and rk.virtual_vehicle:
        mu_v = s_virt + junction.v_sl * t - junction.target_offset
        sig_v = rk.sigma_virtual_0 + rk.sigma_virtual_rate * t
        v_v = np.full_like(t, junction.v_sl)
        risk_rows.append((VIRTUAL_ID, mu_v, sig_v, v_v, cfg.safety.other_length, True))
    return RelevantObjects(
        risk_objects=_stack(risk_rows, t.size),
        leaders=_stack(lead_rows, t.size),
        leader_on_ego_lane=np.array(on_ego, dtype=bool),
        p_rel=p_rel,
        use_external=use_external,
        eos_upstream=float(eos),
        dropped=dropped,
        violators=tuple(violators),
    )
