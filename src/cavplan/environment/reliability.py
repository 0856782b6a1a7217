"""Online reliability p_rel of the external environment model (paper eq. 6, docs/design.md §5).

Subjective logic with a Beta opinion: positive evidence r, negative evidence s, prior weight W
and base rate a give Beta(α = r + aW, β = s + (1 − a)W), and

    p_rel = P(reliability > ϑ) = 1 − I_ϑ(α, β)                                      (eq. 6)

(``scipy.stats.beta.sf``; ϑ = ``threshold``). The paper's evidence rules are not public; these
are the rules used here, evaluated once per planning cycle. The *mutual field of view* is
where both sources should see a road user: inside the infrastructure FOV, on a lane the MEC
tracks, and in the ego's line of sight (range and static occluders); an L_ext object behind
a vehicle the ego itself sees is not counted as one the ego should see. On a road with several
lanes of the target lane's direction, positions on them are compared along the road (their arc
length on the target lane): a lane change puts one vehicle on either lane for a moment. Such a
pair on two lanes (consistent only along the road) earns no trust, and once the same pair has
lasted ``lane_change_time`` it counts as an offset: a lasting one is an offset of a lane width
(a fault that moves the target lane's vehicles onto the lane beside it), not a lane change.

Positive evidence (consistency):
- ``w_match`` per pair of an L_ext and an L_ego object in the mutual FOV whose positions agree
  within the consistency gate ``gate_sigmas``·√(σ_ext² + σ_ego²) + ``gate_margin`` [m];
- ``w_free`` once per cycle when the mutual FOV covers at least ``min_free_length`` [m] of
  lane and the cycle found no inconsistency (both lists agree on the free space).

Negative evidence (discrepancy, plausibility):
- ``w_miss`` per L_ext object in the mutual FOV without an L_ego partner (a ghost, or an ego
  miss), and per L_ego object there without an L_ext partner (a missed object), once the same
  object has been unmatched for ``confirm_cycles`` cycles (tracks need a few cycles to start);
  an L_ego object counts only if it was in the region already ``ext_init_time`` before the
  L_ext list's stamp (traced back along its heading): the MEC needs a few frames to publish a
  road user that has just entered its FOV, at either end; and only if the ego's own track of
  it had a measurement within ``ext_init_time`` (``ObjectState.coast``): a track coasting on
  after its car turned off the road is no evidence that the MEC missed one; likewise an L_ext
  object is a ghost only while the MEC measured it within ``ghost_coast`` (its coasting
  tracks, published up to ``MecParams.publish_coast``, are its own doubt, not a ghost);
- ``w_miss`` per pair within the association gate ``assoc_gate`` [m] (and headings within
  ``assoc_heading``) but outside the consistency gate (an offset position), counted at once;
- ``w_implausible`` per L_ext object that is non-finite, off every lane the MEC tracks, or
  faster than ``v_plausible`` [m/s];
- ``w_stale`` per cycle in which the newest L_ext message is older than ``max_age`` [s] (or
  none has arrived ``max_age`` after the first cycle): a silent MEC loses trust. ``max_age``
  equals the planner's ``EnvironmentParams.max_external_age`` (2 s): a list the planner still
  uses (a few lost messages) is not held against the source; the planner covers its age itself
  (its objects predicted to now, the virtual vehicle advancing at v_sl).

Ageing: before a cycle's evidence is added, r and s are multiplied by ``forgetting`` — only in
cycles that bring evidence, so an opinion is kept while the ego cannot compare (far from the
junction) and recent observations dominate once it can. ``r0`` is the evidence the source
starts with (commissioning); the planner falls back to L_ego with virtual objects at its own
occlusion boundary when p_rel < ``RiskConfig.p_rel_min``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from pydantic import BaseModel, ConfigDict, Field
from scipy.stats import beta

from cavplan.environment.objects import ObjectState
from cavplan.road.junction import Junction, Lane
from cavplan.road.path import wrap_angle
from cavplan.road.visibility import visible


class ReliabilityParams(BaseModel):
    """Evidence rules and opinion parameters of the p_rel estimate (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    prior_weight: float = Field(2.0, gt=0, description="prior weight W of the Beta opinion")
    base_rate: float = Field(0.5, gt=0, lt=1, description="base rate a")
    threshold: float = Field(0.9, gt=0, lt=1, description="ϑ: p_rel = P(reliability > ϑ)")
    r0: float = Field(50.0, ge=0, description="positive evidence at the start")
    forgetting: float = Field(0.98, gt=0, le=1, description="ageing factor per evidence cycle")
    w_match: float = Field(1.0, ge=0, description="evidence per consistent pair")
    w_free: float = Field(1.0, ge=0, description="evidence per cycle of agreeing free space")
    w_miss: float = Field(5.0, ge=0, description="evidence per missed/ghost/offset object")
    w_implausible: float = Field(5.0, ge=0, description="evidence per implausible object")
    w_stale: float = Field(2.0, ge=0, description="evidence per cycle without a fresh message")
    assoc_gate: float = Field(8.0, gt=0, description="nearest-neighbour association gate [m]")
    assoc_heading: float = Field(
        np.pi / 4, gt=0, le=np.pi, description="largest heading difference of a pair [rad] "
        "(an oncoming car is never paired with one going the other way)",
    )  # fmt: skip
    gate_sigmas: float = Field(3.0, gt=0, description="consistency gate in σ")
    gate_margin: float = Field(1.5, ge=0, description="consistency gate margin [m]")
    confirm_cycles: int = Field(3, ge=1, description="cycles unmatched before a miss counts")
    lane_change_time: float = Field(
        3.0, ge=0, description="how long a pair may be on two lanes of the target lane's "
        "direction (a lane change) before it counts as an offset [s]",
    )  # fmt: skip
    min_free_length: float = Field(10.0, ge=0, description="lane for free-space evidence [m]")
    v_plausible: float = Field(25.0, gt=0, description="highest plausible speed [m/s]")
    max_age: float = Field(2.0, gt=0, description="older L_ext messages are stale [s]")
    ghost_coast: float = Field(
        0.05, ge=0, description="an L_ext object not seen by the ego counts as a ghost only "
        "while the MEC measured it within this (ObjectState.coast) [s]",
    )  # fmt: skip
    ext_init_time: float = Field(
        0.3, ge=0, description="time the MEC may take to publish an object that entered its "
        "FOV (track confirmation, a missed frame) [s]",
    )  # fmt: skip
    ego_range: float = Field(80.0, gt=0, description="range of the ego's line of sight [m]")
    sample_step: float = Field(2.0, gt=0, description="lane sampling for the mutual FOV [m]")


def p_rel_from_evidence(r, s, params: ReliabilityParams | None = None):
    """Eq. 6: p_rel = 1 − I_ϑ(r + aW, s + (1 − a)W) (vectorised over r, s)."""
    p = params or ReliabilityParams()
    a, w = p.base_rate, p.prior_weight
    return beta.sf(p.threshold, np.asarray(r, float) + a * w, np.asarray(s, float) + (1 - a) * w)


@dataclass(frozen=True)
class Evidence:
    """What one cycle contributed (for logs and tests)."""

    positive: float = 0.0
    negative: float = 0.0
    matched: int = 0
    ghosts: int = 0
    missed: int = 0
    offset: int = 0
    implausible: int = 0
    stale: bool = False
    free_space: bool = False


@dataclass
class ReliabilityEstimator:
    """p_rel of one external source, updated once per planning cycle (module docstring)."""

    junction: Junction
    params: ReliabilityParams = field(default_factory=ReliabilityParams)
    r: float = field(init=False)
    s: float = 0.0
    last: Evidence = field(default_factory=Evidence)
    _unmatched: dict[str, int] = field(default_factory=dict)
    _cross_lane: dict[str, float] = field(default_factory=dict)  # pair → since when [s]
    _t_first: float | None = None

    def __post_init__(self) -> None:
        self.r = float(self.params.r0)
        j = self.junction
        lanes: Sequence[Lane] = (j.target_lane, j.opposite_lane, *j.parallel_lanes)
        self._lanes = shapely.union_all([ln.polygon for ln in lanes])
        self._region = self._lanes.intersection(self.junction.infra_fov)
        self._one_way = shapely.union_all([ln.polygon for ln in (j.target_lane,
                                                                 *j.parallel_lanes)])  # fmt: skip
        pts = []
        for ln in lanes:
            c = ln.centre
            ss = np.arange(0.0, c.length, self.params.sample_step)
            xy = np.column_stack([np.interp(ss, c.s, c.xy[:, 0]), np.interp(ss, c.s, c.xy[:, 1])])
            pts.append(xy[shapely.intersects_xy(self.junction.infra_fov, xy[:, 0], xy[:, 1])])
        self._samples = np.vstack(pts)

    @property
    def p_rel(self) -> float:
        return float(p_rel_from_evidence(self.r, self.s, self.params))

    def _along_road(self, xy: np.ndarray) -> np.ndarray:
        """``xy`` (M, 2) [m] with the points on the lanes of the target lane's direction moved
        onto the target lane's centre (at their arc length on it) where the road has several:
        there positions are compared along the road, since a lane change puts one vehicle on
        either lane for a moment (:mod:`cavplan.environment.cut_in`)."""
        if not self.junction.parallel_lanes or xy.shape[0] == 0:
            return xy
        on = shapely.intersects_xy(self._one_way, xy[:, 0], xy[:, 1])
        out = xy.copy()
        if on.any():
            centre = self.junction.target_lane.centre
            out[on] = centre.point_at(centre.to_frenet(xy[on])[0])
        return out

    def _mutual(self, ego_xy: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """(M,) points in the mutual FOV: on the MEC's lanes in the infrastructure FOV and in
        the ego's line of sight."""
        if xy.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        on = shapely.intersects_xy(self._region, xy[:, 0], xy[:, 1])
        return on & visible(ego_xy, xy, (self.junction.house,), self.params.ego_range)

    def _seen_whole(self, ego_xy: np.ndarray, objs: Sequence[ObjectState], xy: np.ndarray):
        """(M,) True where an object's centre and both ends (± length/2 along its heading) are
        in the mutual FOV: only then is a miss by the ego evidence against L_ext."""
        if not objs:
            return np.zeros(0, dtype=bool)
        half = np.array([0.5 * o.length for o in objs])
        yaw = np.array([o.yaw for o in objs])
        ends = half[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)])
        ok = self._mutual(ego_xy, xy)
        ok &= self._mutual(ego_xy, xy + ends)
        ok &= self._mutual(ego_xy, xy - ends)
        return ok

    def _unblocked(self, ego_xy, lone, ext_ok, exy, ego_ok, gxy, paired_e) -> np.ndarray:
        """(len(lone),) True where no vehicle confirmed by the ego (an L_ego object, or an
        L_ext object paired with one) stands between the ego and the L_ext object ``lone[k]``
        (centre and both ends): a car hidden behind another car is no evidence against L_ext.
        Unconfirmed L_ext objects do not occlude, so L_ext cannot vouch for itself."""
        others = [_box(o, xy) for o, xy in zip(ego_ok, gxy, strict=True)]
        others += [_box(ext_ok[i], exy[i]) for i in sorted(paired_e)]
        out = np.ones(len(lone), dtype=bool)
        if not others:
            return out
        for k, i in enumerate(lone):
            o = ext_ok[i]
            ends = 0.5 * o.length * np.array([np.cos(o.yaw), np.sin(o.yaw)])
            pts = np.stack([exy[i], exy[i] + ends, exy[i] - ends])
            out[k] = bool(np.all(visible(ego_xy, pts, others, np.inf)))
        return out

    def update(
        self,
        t_now: float,
        ego_xy: np.ndarray,
        ego_objects: Sequence[ObjectState],
        ext_objects: Sequence[ObjectState] | None,
        ext_stamp: float | None,
    ) -> float:
        """Add the evidence of one cycle at t_now [s] and return p_rel.

        ego_xy (2,) [m]: the ego position; ego_objects: L_ego; ext_objects: the newest L_ext
        (None when no message arrived yet) with its time stamp ext_stamp [s]."""
        p = self.params
        ev = dict(positive=0.0, negative=0.0)
        counts = dict(matched=0, ghosts=0, missed=0, offset=0, implausible=0)
        if self._t_first is None:
            self._t_first = float(t_now)
        if ext_stamp is None or not np.isfinite(ext_stamp):  # nothing yet: allowed at the start
            stale = t_now - self._t_first > p.max_age
        else:
            stale = t_now - ext_stamp > p.max_age
        if stale:
            ev["negative"] += p.w_stale
            ext_objects = ()
        # plausibility of L_ext
        ext_ok: list[ObjectState] = []
        for o in ext_objects or ():
            fine = o.is_finite() and o.v <= p.v_plausible
            fine = fine and bool(shapely.intersects_xy(self._lanes, o.x, o.y))
            if fine:
                ext_ok.append(o)
            else:
                counts["implausible"] += 1
                ev["negative"] += p.w_implausible
        ego_ok = [o for o in ego_objects if o.is_finite()]
        # positions compared at t_now (each predicted along its heading for its age)
        exy = _positions(ext_ok, t_now)
        gxy = _positions(ego_ok, t_now)
        g_in = np.asarray(
            shapely.intersects_xy(self._region, gxy[:, 0], gxy[:, 1]) if len(ego_ok) else [],
            dtype=bool,
        )
        # greedy nearest-neighbour association of L_ext with the L_ego objects in the region
        pairs = []
        cross_now: dict[str, float] = {}
        axy, bxy = self._along_road(exy), self._along_road(gxy)  # compared along the road
        if len(ext_ok) and g_in.any():
            d = np.hypot(axy[:, None, 0] - bxy[None, :, 0], axy[:, None, 1] - bxy[None, :, 1])
            d[:, ~g_in] = np.inf
            yaw_e, yaw_g = (np.array([o.yaw for o in objs]) for objs in (ext_ok, ego_ok))
            dyaw = wrap_angle(yaw_e[:, None] - yaw_g[None, :])
            d[np.abs(dyaw) > p.assoc_heading] = np.inf
            for flat in np.argsort(d, axis=None):
                i, jj = divmod(int(flat), d.shape[1])
                if d[i, jj] > p.assoc_gate:
                    break
                if any(i == a or jj == b for a, b in pairs):
                    continue
                pairs.append((i, jj))
                gate = p.gate_sigmas * float(np.hypot(ext_ok[i].sigma_pos, ego_ok[jj].sigma_pos))
                in_plane = float(np.hypot(*(exy[i] - gxy[jj])))
                if in_plane <= gate + p.gate_margin:
                    counts["matched"] += 1
                    ev["positive"] += p.w_match
                elif d[i, jj] <= gate + p.gate_margin:  # on two lanes: a lane change?
                    key = ext_ok[i].id + "|" + ego_ok[jj].id
                    since = self._cross_lane.get(key, float(t_now))
                    cross_now[key] = since
                    if t_now - since >= p.lane_change_time:  # lasting: an offset
                        counts["offset"] += 1
                        ev["negative"] += p.w_miss
                else:
                    counts["offset"] += 1
                    ev["negative"] += p.w_miss
        # a lone object near one of the other list (e.g. a split track: two of one list for
        # one of the other) is explained, not missed
        near = np.hypot(axy[:, None, 0] - bxy[None, :, 0], axy[:, None, 1] - bxy[None, :, 1])
        paired_e = {a for a, _ in pairs}
        paired_g = {b for _, b in pairs}
        unmatched_now: set[str] = set()
        lone = [
            i for i in range(len(ext_ok))
            if i not in paired_e and not np.any(near[i] <= p.assoc_gate)
            and ext_ok[i].coast <= p.ghost_coast
        ]  # fmt: skip
        if lone:  # an L_ext object the ego should see in full but does not
            seen = self._seen_whole(ego_xy, [ext_ok[i] for i in lone], exy[lone])
            seen &= self._unblocked(ego_xy, lone, ext_ok, exy, ego_ok, gxy, paired_e)
            unmatched_now |= {"ext:" + ext_ok[i].id for i, v in zip(lone, seen, strict=True) if v}
        if not stale:  # an L_ego object in the region that L_ext lacks
            # ... and had been in it ext_init_time before the list's stamp: the MEC cannot
            # have published an object that had only just entered its FOV
            fresh = ext_stamp is not None and np.isfinite(ext_stamp)
            t_in = (ext_stamp if fresh else t_now) - p.ext_init_time
            old = _positions(ego_ok, t_now, t_in)
            g_old = np.asarray(
                shapely.intersects_xy(self._region, old[:, 0], old[:, 1]) if len(ego_ok) else [],
                dtype=bool,
            )
            unmatched_now |= {
                "ego:" + o.id for jj, o in enumerate(ego_ok)
                if g_in[jj] and g_old[jj] and o.coast <= p.ext_init_time and jj not in paired_g
                and not np.any(near[:, jj] <= p.assoc_gate)
            }  # fmt: skip
        for key in unmatched_now:
            n = self._unmatched.get(key, 0) + 1
            self._unmatched[key] = n
            if n >= p.confirm_cycles:
                counts["ghosts" if key.startswith("ext:") else "missed"] += 1
                ev["negative"] += p.w_miss
        self._unmatched = {k: v for k, v in self._unmatched.items() if k in unmatched_now}
        self._cross_lane = cross_now
        free = False
        if not stale and ev["negative"] == 0.0 and not unmatched_now and not cross_now:
            seen = self._mutual(ego_xy, self._samples)
            free = float(np.count_nonzero(seen)) * p.sample_step >= p.min_free_length
            if free:
                ev["positive"] += p.w_free
        if ev["positive"] > 0.0 or ev["negative"] > 0.0:
            self.r = p.forgetting * self.r + ev["positive"]
            self.s = p.forgetting * self.s + ev["negative"]
        self.last = Evidence(ev["positive"], ev["negative"], stale=bool(stale), free_space=free,
                             **counts)  # fmt: skip
        return self.p_rel


def _box(o: ObjectState, xy: np.ndarray):
    """The object's bounding box at the position xy (2,) [m]."""
    c, sn = np.cos(o.yaw), np.sin(o.yaw)
    hl, hw = 0.5 * o.length, 0.5 * o.width
    corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
    return shapely.Polygon([(xy[0] + c * a - sn * b, xy[1] + sn * a + c * b) for a, b in corners])


def _positions(objs: Sequence[ObjectState], t_now: float, t_at: float | None = None):
    """(N, 2) positions [m] predicted to t_now along each object's heading (its age
    max(t_now − stamp, 0)), or from there back to an earlier time ``t_at`` [s]."""
    if not objs:
        return np.zeros((0, 2))
    out = np.empty((len(objs), 2))
    for i, o in enumerate(objs):
        dt = max(t_now - o.timestamp, 0.0) - (0.0 if t_at is None else t_now - t_at)
        out[i] = o.x + o.v * dt * np.cos(o.yaw), o.y + o.v * dt * np.sin(o.yaw)
    return out
