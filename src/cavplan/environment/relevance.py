"""ExtractObjectsForRiskModel (Algorithm 1, line 3): L_ego and L_ext used in parallel.

Rules, in order (each dropped object is reported with its reason):
1. corrupt — an object with a field that carries no usable value
   (:meth:`ObjectState.invalid_fields`: not a real number, non-finite, out of range, an unknown
   source; a time stamp in the future, or older than the source's admissible age; a prediction
   that does not cover the present or does not start where the object is) is never dropped for
   it. What is still valid of it places a worst-case occupant (reported in ``corrupt``): an
   unknown speed ranges over [0, SPEED_BOUND] (it may be a speeder), an unknown time stamp over
   the source's whole admissible age (an old one: over its whole age), an unknown prediction
   over the reachable set — the occupant is then the stretch of lane between the rearmost and
   the foremost reachable position (an ``extent`` in the risk model, the slowest speed for s⁺,
   the fastest for s⁻, and as a leader its rear at the slowest speed); an unknown σ is ∞ (the σ
   rule of :mod:`cavplan.risk.model` then takes the largest mass any σ gives); an unknown length
   the worst-case length (``RiskParams.worst_case_length``); an unknown heading the lane's
   direction on every lane (no heading gate drops it; on the opposite lane it is a rule
   violator). Merge options are not timed to an occupant. If its position is unknown, nothing
   can be placed (reported in ``unplaced``): it may be anywhere its source sees, the merge point
   included, so the virtual vehicle stands at the merge point (end of sight 0) in that cycle,
   even for the oracle; an ego one may also be the standing car right ahead on the ego lane (a
   standing lead vehicle touching the CAV: it brakes). The reliability estimate counts such
   external objects as implausible, so L_ext also loses p_rel, and below p_rel_min its objects
   are no longer used at all.
   stale — an L_ext too old to be used (older than max_external_age). A missing external
   message, one older than max_external_age, or p_rel below p_rel_min, makes the planner fall
   back to L_ego alone (reason "external_unused"). Up to that age the last L_ext stays in use:
   what it lists is predicted to now, and what it cannot list (a vehicle that came into sight
   after it was sent) is covered by the virtual vehicle, which advances from the
   infrastructure's end of sight at v_sl for the list's age. A held list
   (``PlanningInput.held``, see ``EnvironmentParams.commit_hold``) stays in use up to
   max_external_age + commit_hold.
2. duplicate — an external object within the nearest-neighbour gate of an ego object: the pair
   is one object that may be where either estimate puts it: the stretch of lane between the two
   means (an extent), with the larger σ, the faster speed for s⁻ and the slower for s⁺ (the
   external one is reported as "duplicate"; if the lane rules drop the ego estimate, the
   external one goes on alone). So no σ of either estimate can make the pair less
   risky; the paper kept the estimate with the smaller σ, which made the risk fall when the
   other estimate's σ grew past it. With ``EnvironmentParams.fusion = "t2t_ci"`` the pair is
   instead fused by covariance intersection (:mod:`cavplan.environment.fusion`, the baseline;
   reason "fused").
3. lane — on a priority lane (the target lane, heading within the gate) the object enters the
   risk model; on the ego path ahead of the ego it is a lead vehicle (eq. 4); on the opposite lane
   it is ignored under the rational-driver assumption — unless it clearly violates the rules,
   moving in the target lane's direction (wrong way, overtaking): then it enters the risk model
   projected onto the target lane, with no speed-limit assumption (``violators``); on another
   lane of the target lane's direction (a multi-lane priority road) it is ignored as a
   rational driver who keeps its lane ("other_lane") — unless it is predicted to enter the
   target lane (:mod:`cavplan.environment.cut_in`: off its lane's centre toward the target
   lane by more than ``cut_in_offset``, its box reaching in, its lane joining the target lane
   ahead of it, or its speed toward it closing the gap within ``cut_in_time``) or any of its
   fields is corrupt: then it enters the risk model as a target-lane vehicle where it is (also
   as a lead vehicle once ahead of the CAV on the target lane); elsewhere it is off the route.
Predictions are compensated for the object's age, and bounded by the reachable interval of a
rational driver. A virtual vehicle at the end of sight of the source in use is always added
(unless ``RiskParams.virtual_vehicle`` is off: the oracle baseline).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from cavplan.config import PlannerConfig
from cavplan.environment.cut_in import cut_in_geometry, entering
from cavplan.environment.fusion import fuse_pair
from cavplan.environment.objects import SPEED_BOUND, ObjectState, PlanningInput
from cavplan.risk.model import ObjectPredictions
from cavplan.road.junction import Junction
from cavplan.road.visibility import end_of_sight_upstream
from cavplan.safety.reachability import reachable_interval

VIRTUAL_ID = "virtual_eos"


@dataclass(frozen=True)
class RelevantObjects:
    """L_rel ∪ O_virt for the risk model, lead vehicles for eq. 4, and what was decided.

    corrupt: ids of objects with a corrupt field placed as worst-case occupants; unplaced: ids
    of corrupt objects without a usable position (their source's region counts as unobserved).
    """

    risk_objects: ObjectPredictions
    leaders: ObjectPredictions
    leader_on_ego_lane: np.ndarray  # (N_L,) True for lead vehicles on the minor road
    p_rel: float
    use_external: bool
    eos_upstream: float
    dropped: dict[str, list[str]] = field(default_factory=dict)
    violators: tuple[str, ...] = ()  # kept against the rational-driver assumption
    corrupt: tuple[str, ...] = ()
    unplaced: tuple[str, ...] = ()


@dataclass(frozen=True)
class _Row:
    """One object of ObjectPredictions: front μ, σ, fastest speed v along the grid, length, and
    (for occupants and pairs) the extent behind μ and the slowest speed."""

    id: str
    mu: np.ndarray
    sigma: np.ndarray
    v: np.ndarray
    length: float
    hidden: bool = False
    extent: np.ndarray | None = None
    v_slow: np.ndarray | None = None
    worst: bool = False

    def as_leader(self) -> _Row:
        """Its rear at its slowest speed: the most restrictive lead vehicle it may be."""
        if self.extent is None:
            return self
        return _Row(self.id, self.mu - self.extent, self.sigma, self.v_slow, self.length,
                    worst=self.worst)  # fmt: skip


def _stack(rows: list[_Row], g: int) -> ObjectPredictions:
    if not rows:
        z = np.zeros((0, g))
        return ObjectPredictions(mu=z, sigma=z, v=z, length=np.zeros(0), ids=())
    zero = np.zeros(g)
    return ObjectPredictions(
        mu=np.stack([r.mu for r in rows]),
        sigma=np.stack([r.sigma for r in rows]),
        v=np.stack([r.v for r in rows]),
        length=np.array([r.length for r in rows]),
        ids=tuple(r.id for r in rows),
        hidden=np.array([r.hidden for r in rows], dtype=bool),
        extent=np.stack([zero if r.extent is None else r.extent for r in rows]),
        v_slow=np.stack([r.v if r.v_slow is None else r.v_slow for r in rows]),
        worst=np.array([r.worst for r in rows], dtype=bool),
    )


def _v_cap(v0: float, v_sl: float, cfg: PlannerConfig, assume_rational: bool) -> float:
    """The highest speed [m/s] of an object observed at v0 (the rational driver's cap, or for a
    rule violator or a speeder 1.2 v0 + 1)."""
    tol = cfg.safety.speeding_tolerance
    rational = assume_rational and v0 <= v_sl * tol
    return v_sl * tol if rational else max(v0, 0.0) * 1.2 + 1.0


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
    sa = cfg.risk.sigma_accel
    with np.errstate(over="ignore"):
        if obj.prediction is not None and obj.prediction.lane == lane_name:
            p = obj.prediction
            mu = np.interp(tt, p.t, p.mu, right=np.nan)
            sig = np.interp(tt, p.t, p.sigma, right=np.nan)
            # beyond the supplied horizon: constant-velocity extrapolation with growing σ
            v_end = (p.mu[-1] - p.mu[-2]) / (p.t[-1] - p.t[-2])
            tail = np.isnan(mu)
            mu[tail] = p.mu[-1] + v_end * (tt[tail] - p.t[-1])
            sig[tail] = p.sigma[-1] + sa * (tt[tail] - p.t[-1]) ** 2 / 2
            v = None  # from the μ clipped to the reachable set, below
        else:
            mu = s_lane + v_lane * tt
            # hypot: no overflow for any finite σ (an unknown one is ∞)
            sv = np.where(tt > 0, obj.sigma_v * np.maximum(tt, 1e-300), 0.0)  # ∞ · 0 is 0
            sig = np.hypot(np.hypot(obj.sigma_pos, sv), 0.5 * sa * tt * tt)
            v = np.full_like(t, v_lane)
    v_cap = _v_cap(v_lane, v_sl, cfg, assume_rational)
    lo, hi = reachable_interval(s_lane, v_lane, tt, v_cap, sf.other_accel_max, sf.other_brake_lead)
    mu = np.clip(mu, lo, hi)
    if v is None:
        v = np.gradient(mu, t) if t.size > 1 else np.full_like(t, v_lane)
    v = np.clip(v, 0.0, v_cap)
    # the prediction's spread cannot exceed the reachable interval (±2σ ≈ its width) widened by
    # the measurement's own uncertainty
    cap = np.hypot(0.25 * (hi - lo), obj.sigma_pos)
    sig = np.clip(sig, cfg.risk.sigma_min, np.maximum(cap, cfg.risk.sigma_min))
    return mu, sig, v


def _occupant_along(
    obj: ObjectState,
    bad: frozenset[str],
    s_lane: float,
    v_lane: float | None,
    t: np.ndarray,
    age: tuple[float, float],
    cfg: PlannerConfig,
    v_sl: float,
    lane_name: str,
    assume_rational: bool = True,
) -> _Row:
    """The worst-case occupant of a corrupt object (module docstring, rule 1): v_lane None for
    an unknown speed, age the (least, greatest) age [s]."""
    sf, rk = cfg.safety, cfg.risk
    length = rk.worst_case_length if "length" in bad else float(obj.length)
    sigma_pos = np.inf if "sigma_pos" in bad else float(obj.sigma_pos)
    sigma_v = np.inf if "sigma_v" in bad else float(obj.sigma_v)
    clean = ObjectState(
        obj.id, obj.x, obj.y, 0.0, 0.0, obj.source, 0.0, length=length, sigma_pos=sigma_pos,
        sigma_v=sigma_v, prediction=None if "prediction" in bad else obj.prediction,
    )  # fmt: skip
    if v_lane is not None and not ({"timestamp", "prediction"} & bad):
        mu, sig, v = _predict_along(clean, s_lane, v_lane, t, age[0], cfg, v_sl, lane_name,
                                    assume_rational)  # fmt: skip
        return _Row(obj.id, mu, sig, v, length, worst=True)
    # the reachable set from every state the valid fields admit
    v_lo = 0.0 if v_lane is None else max(v_lane, 0.0)
    # an unknown speed: any a road vehicle may have (it may be a speeder, so no rational cap)
    v_hi = SPEED_BOUND if v_lane is None else max(v_lane, 0.0)
    cap = SPEED_BOUND if v_lane is None else _v_cap(v_hi, v_sl, cfg, assume_rational)
    rear, _ = reachable_interval(s_lane, v_lo, t + age[0], cap, sf.other_accel_max,
                                 sf.other_brake_lead)  # fmt: skip
    _, front = reachable_interval(s_lane, v_hi, t + age[1], cap, sf.other_accel_max,
                                  sf.other_brake_lead)  # fmt: skip
    front = np.maximum(front, rear)
    # as wide as the reachable interval allows (the cap of _predict_along), and σ_pos
    sig = np.hypot(0.25 * (front - rear), sigma_pos)
    if np.isinf(sigma_v):
        sig = np.where(t + age[1] > 0, np.inf, sig)
    sig = np.maximum(sig, rk.sigma_min)
    return _Row(obj.id, front, sig, np.full_like(t, cap), length, extent=front - rear,
                v_slow=np.zeros_like(t), worst=True)  # fmt: skip


def _pair(a: _Row, b: _Row) -> _Row:
    """A redundant pair as one object: where either estimate may be (module docstring)."""
    front = np.maximum(a.mu, b.mu)
    rear = np.minimum(a.mu - _ext(a), b.mu - _ext(b))
    slow = np.minimum(a.v if a.v_slow is None else a.v_slow, b.v if b.v_slow is None else b.v_slow)
    return _Row(a.id, front, np.maximum(a.sigma, b.sigma), np.maximum(a.v, b.v),
                max(a.length, b.length), extent=front - rear, v_slow=slow)  # fmt: skip


def _ext(r: _Row) -> np.ndarray | float:
    return 0.0 if r.extent is None else r.extent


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

    def max_age(obj: ObjectState) -> float:
        return max_ext_age if obj.source == "external" else env.max_object_age

    kept: list[ObjectState] = []
    corrupt: list[tuple[ObjectState, frozenset[str], tuple[float, float] | None]] = []
    unobserved: set[str] = set()  # sources that reported an object it cannot place
    unplaced: list[str] = []
    for raw in inp.objects:
        if not isinstance(raw, ObjectState):
            unobserved.add("unknown")
            unplaced.append(repr(raw)[:40])
            continue
        obj, invalid = raw.sanitized()
        bad = set(invalid)
        age = inp.t_now - obj.timestamp if "timestamp" not in bad else None
        if age is not None and age < -env.future_tolerance:
            bad.add("timestamp")  # a time stamp in the future is no usable time stamp
            age = None
        p = obj.prediction
        if p is not None and age is not None and p.t[0] > max(age, 0.0) + env.future_tolerance:
            bad.add("prediction")  # it does not cover the present
        stale = age is not None and age > max_age(obj)
        ages = (0.0, age) if stale else None  # anywhere it could have gone since
        if obj.source == "external" and not use_external:
            drop("stale" if stale else "external_unused", obj)
        elif {"x", "y"} & bad:
            unobserved.add(str(obj.source))
            unplaced.append(obj.id)
        elif bad or stale:
            corrupt.append((obj, frozenset(bad | ({"timestamp"} if stale else set())), ages))
        else:
            kept.append(obj)
    ego_objs = [o for o in kept if o.source == "ego"]
    final: list[ObjectState] = list(ego_objs)
    partner: dict[int, ObjectState] = {}
    if ego_objs:
        exy = np.array([[o.x, o.y] for o in ego_objs])
    for o in kept:
        if o.source != "external":
            continue
        dist = np.hypot(exy[:, 0] - o.x, exy[:, 1] - o.y) if ego_objs else np.zeros(0)
        i = int(np.argmin(dist)) if dist.size else -1
        if i < 0 or dist[i] > env.duplicate_gate or i in partner:
            final.append(o)
        elif env.fusion == "t2t_ci" and final[i].source == "ego":
            drop("fused", final[i])
            drop("fused", o)
            final[i] = fuse_pair(final[i], o, inp.t_now)
            partner[i] = final[i]
        else:
            drop("duplicate", o)  # one object with the ego's: where either may be
            partner[i] = o
    partner = {i: o for i, o in partner.items() if o is not final[i]}
    n_clean = len(final)
    final += [o for o, _, _ in corrupt]
    flags = [frozenset()] * n_clean + [b for _, b, _ in corrupt]
    age_range = [None] * n_clean + [a for _, _, a in corrupt]
    pairs = [partner.get(i) for i in range(n_clean)] + [None] * len(corrupt)

    gate = np.deg2rad(env.heading_gate_deg)
    tl, route = junction.target_lane, junction.ego_route
    risk_rows: list[_Row] = []
    lead_rows: list[_Row] = []
    on_ego, violators = [], []
    if final:
        # one vectorised projection of all objects (and of the pairs' partners) onto both paths
        every = final + [p for p in pairs if p is not None]
        xy = np.array([[o.x, o.y] for o in every], dtype=float)
        yaw = np.array([0.0 if "yaw" in f else o.yaw for o, f in zip(final, flags, strict=True)]
                       + [p.yaw for p in pairs if p is not None], dtype=float)  # fmt: skip
        on_priority = np.zeros(len(every), dtype=bool)
        for poly in junction.priority_lanes:
            on_priority |= shapely.intersects_xy(poly, xy[:, 0], xy[:, 1])
        on_ego_lane = shapely.intersects_xy(junction.ego_lane.polygon, xy[:, 0], xy[:, 1])
        on_opposite = shapely.intersects_xy(junction.opposite_lane.polygon, xy[:, 0], xy[:, 1])
        s_t, _, dpsi_t = tl.centre.pose_to_frenet(xy, yaw)
        s_r, _, dpsi_r = route.pose_to_frenet(xy, yaw)
        # an unknown heading is the lane's direction, on every lane (no heading gate drops it)
        no_yaw = np.array([("yaw" in f) for f in flags] + [False] * (len(every) - len(final)))
        dpsi_t, dpsi_r = np.where(no_yaw, 0.0, dpsi_t), np.where(no_yaw, 0.0, dpsi_r)
        # on another lane of the target lane's direction: predicted to enter the target lane?
        # (cavplan.environment.cut_in; an object of untrusted fields is)
        n_every = len(every)
        on_parallel = np.zeros(n_every, dtype=bool)
        cutting_in = np.zeros(n_every, dtype=bool)
        dpsi_own = np.zeros(n_every)
        untrusted = np.array([bool(f) for f in flags] + [False] * (n_every - len(final)))
        v_all = np.array([o.v for o in every], dtype=float)
        w_all = np.array([o.width for o in every], dtype=float)
        for lane in junction.parallel_lanes:  # nearest first: where two touch, it wins
            inside = shapely.intersects_xy(lane.polygon, xy[:, 0], xy[:, 1]) & ~on_parallel
            if not inside.any():
                continue
            k = np.flatnonzero(inside)
            g = cut_in_geometry(tl, lane, xy[k], yaw[k], v_all[k], w_all[k])
            with np.errstate(invalid="ignore"):
                cutting_in[k] = entering(g, env.cut_in_offset, env.cut_in_time) | untrusted[k]
            dpsi_own[k] = np.where(no_yaw[k], 0.0, g.dpsi_own)
            on_parallel |= inside
        where = {id(o): n for n, o in enumerate(every)}

    def row(o: ObjectState, bad: frozenset[str], s_lane: float, cos: float, lane: str,
            rational: bool = True, ages: tuple[float, float] | None = None) -> _Row:  # fmt: skip
        """The prediction of one object along a path, or its worst-case occupant (ages: the
        range of its age [s] when its time stamp is out of range)."""
        age = max(inp.t_now - o.timestamp, 0.0) if "timestamp" not in bad else None
        p = o.prediction
        if p is not None and p.lane == lane and age is not None:
            # a prediction that does not start where the object is (at its time stamp, t = 0:
            # its first segment extended back to 0) is no prediction of it
            mu0 = p.mu[0] - (p.mu[1] - p.mu[0]) / (p.t[1] - p.t[0]) * p.t[0]
            off = abs(float(mu0) - s_lane)
            if off > max(env.duplicate_gate, 3.0 * float(p.sigma[0])):
                bad = bad | {"prediction"}
                inconsistent.append(o.id)
        if not bad:
            v_lane = o.v * cos
            mu, sig, v = _predict_along(o, s_lane, v_lane, t, age, cfg, junction.v_sl, lane,
                                        rational)  # fmt: skip
            return _Row(o.id, mu, sig, v, float(o.length))
        v_lane = None if "v" in bad else o.v * cos
        if ages is None:
            ages = (0.0, max_age(o)) if age is None else (age, age)
        return _occupant_along(o, bad, s_lane, v_lane, t, ages, cfg, junction.v_sl, lane,
                               rational)  # fmt: skip

    inconsistent: list[str] = []  # clean objects whose prediction did not start at them

    def with_partner(r: _Row, partner, s_of, dpsi_of, lane: str, rational: bool = True) -> _Row:
        if partner is None:
            return r
        m = where[id(partner)]
        return _pair(r, row(partner, frozenset(), float(s_of[m]), float(np.cos(dpsi_of[m])),
                            lane, rational))  # fmt: skip

    def on_target(r: _Row) -> _Row:
        return _Row(r.id, r.mu - junction.target_offset, r.sigma, r.v, r.length,
                    extent=r.extent, v_slow=r.v_slow, worst=r.worst)  # fmt: skip

    def target_vehicle(n: int, o: ObjectState, bad, partner, ages) -> None:
        """Object ``n`` as a vehicle of the target lane: in the risk model, and a lead vehicle
        once it is ahead of the CAV past the merge point."""
        r = row(o, bad, float(s_t[n]), float(np.cos(dpsi_t[n])), tl.name, ages=ages)
        r = on_target(with_partner(r, partner, s_t, dpsi_t, tl.name))
        risk_rows.append(r)
        if float(s_t[n]) - junction.target_offset > max(s_ego, junction.s_exit):
            lead_rows.append(r.as_leader())
            on_ego.append(False)

    # (index into the projections, object, invalid fields, its pair's partner, its age range);
    # the partner of an estimate dropped for its lane or heading goes on alone
    work = [(n, o, flags[n], pairs[n], age_range[n]) for n, o in enumerate(final)]
    while work:
        n, o, bad, partner, ages = work.pop(0)

        def orphan(reason: str, o=o, partner=partner) -> None:
            drop(reason, o)
            if partner is not None:
                dropped["duplicate"].remove(partner.id)
                if not dropped["duplicate"]:
                    del dropped["duplicate"]
                work.append((where[id(partner)], partner, frozenset(), None, None))

        if on_priority[n]:
            if abs(dpsi_t[n]) > gate:
                orphan("wrong_direction")
                continue
            target_vehicle(n, o, bad, partner, ages)
        elif on_ego_lane[n]:
            if float(s_r[n]) <= s_ego or abs(dpsi_r[n]) > gate:
                orphan("behind_or_oncoming")
                continue
            cos = float(np.cos(dpsi_r[n]))
            r = row(o, bad, float(s_r[n]), cos, "ego", ages=ages)
            lead_rows.append(with_partner(r, partner, s_r, dpsi_r, "ego").as_leader())
            on_ego.append(True)
        elif on_parallel[n]:
            if abs(dpsi_own[n]) > gate:
                orphan("wrong_direction")
            elif not cutting_in[n]:
                orphan("other_lane")  # rational: it keeps its lane (cavplan.environment.cut_in)
            else:  # predicted to enter the target lane: one of its vehicles where it is
                target_vehicle(n, o, bad, partner, ages)
        elif on_opposite[n] and abs(dpsi_t[n]) <= gate:
            # clearly violating the rules (wrong way or overtaking on the opposite lane, in the
            # target lane's direction; or of unknown heading): no rational-driver assumption,
            # it may cut in anywhere
            cos = float(np.cos(dpsi_t[n]))
            r = row(o, bad, float(s_t[n]), cos, "", rational=False, ages=ages)
            risk_rows.append(on_target(with_partner(r, partner, s_t, dpsi_t, "", False)))
            violators.append(o.id)
        elif on_opposite[n]:
            orphan("rational_driver")
        else:
            orphan("off_route")

    if "ego" in unobserved:
        # an ego object it cannot place may be right ahead on the ego lane: a standing one there
        gap = 0.5 * (cfg.vehicle.length + rk.worst_case_length)
        zero = np.zeros_like(t)
        lead_rows.append(_Row("unplaced_ego", np.full_like(t, s_ego + gap), np.full_like(t,
                              rk.sigma_min), zero, rk.worst_case_length, worst=True))  # fmt: skip
        on_ego.append(True)

    # virtual vehicle at the end of sight of the source in use (docs/design.md §4); a source that
    # reported an object without a usable position observes nothing (rule 1)
    if eos_ego is None:
        ego_xy = route.point_at(np.array([s_ego]))[0]
        eos_ego = end_of_sight_upstream(junction, ego_xy, rk.ego_sensor_range)
    # a vehicle confirm_delay in sight may not be listed yet; L_ext shows the world ext_age ago
    eos = float(eos_ego) - junction.v_sl * rk.confirm_delay
    if unobserved:
        eos = -junction.v_sl * rk.confirm_delay  # it may be anywhere, the merge point included
    elif use_external:
        eos_ext = junction.params.infra_fov_length - junction.v_sl * (
            rk.confirm_delay + max(ext_age, 0.0)
        )
        eos = max(eos, eos_ext)  # the longer of the two sights, both in use
    s_merge_target = junction.s_exit + junction.target_offset
    s_virt = s_merge_target - eos - 0.5 * cfg.safety.other_length
    if junction.s_pga <= s_ego:
        s_virt = -np.inf
    if np.isfinite(s_virt) and (rk.virtual_vehicle or unobserved):
        mu_v = s_virt + junction.v_sl * t - junction.target_offset
        sig_v = rk.sigma_virtual_0 + rk.sigma_virtual_rate * t
        v_v = np.full_like(t, junction.v_sl)
        risk_rows.append(_Row(VIRTUAL_ID, mu_v, sig_v, v_v, cfg.safety.other_length, hidden=True))
    return RelevantObjects(
        risk_objects=_stack(risk_rows, t.size),
        leaders=_stack(lead_rows, t.size),
        leader_on_ego_lane=np.array(on_ego, dtype=bool),
        p_rel=p_rel,
        use_external=use_external,
        eos_upstream=float(eos),
        dropped=dropped,
        violators=tuple(violators),
        corrupt=tuple(dict.fromkeys([o.id for o, _, _ in corrupt] + inconsistent)),
        unplaced=tuple(unplaced),
    )
