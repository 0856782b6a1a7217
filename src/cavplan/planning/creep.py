"""Ego-only creeping baseline (Autoware-like): approach the occlusion slowly, merge when the
own view allows.

The behaviour follows what Autoware's intersection module does at an occluded junction (stop
at the first stop line, creep towards the occlusion edge, go once the attention area is
visible and clear); the implementation is ours, the default parameters are Autoware's
(:class:`CreepParams`):

1. outside the merge context, and past the yield line: the paper's planner (Algorithm 1);
2. in the merge context, while the own end of sight along the target lane
   (:meth:`Planner.ego_end_of_sight`, from the map's occluders) is shorter than the sight
   distance needed to cross, d_req (below), the only options are stops:
   - *approach* — more than 0.5 m before the creep line (``creep_distance`` [m] before the
     yield line): slow to ``v_creep`` [m/s] at the creep line, creep on and stop at the yield
     line ("creep", preferred), or stop at the creep line (gentle stop);
   - *creep* — from there on: creep at ``v_creep`` and stop at the yield line, at no more
     than ``v_creep`` (the speed limit of the creep zone while creeping);
   behind a vehicle ahead on the minor road the follow-and-stop options are added;
3. once the view suffices (*go*), or within 0.5 m of the yield line (it has peeked as far as
   it may), Algorithm 1 runs as usual on what the ego itself sees (its risk model with the
   virtual vehicle at the end of sight): it merges when its own perception allows.

d_req = v_sl · speeding_tolerance · (t_clear + ``margin``): the distance a rational driver
covers while the CAV reaches the PGA, accelerating from its speed at ``a_go`` [m/s²] up to
``v_pass`` (at most the curve speed). It uses no external information (run it with
``external=False``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.behavior.options import Geometry, OptionGroup, follow_options, stop_options
from cavplan.config import PlannerConfig
from cavplan.context.situation import SituationContext
from cavplan.environment.relevance import RelevantObjects
from cavplan.longitudinal.candidates import TargetBatch
from cavplan.planning.planner import Planner
from cavplan.road.junction import Junction
from cavplan.safety.iss import STOP_TOLERANCE

NEAR_LINE = 0.5  # [m] this close to a line counts as at it


class CreepParams(BaseModel):
    """Parameters of the creeping baseline (SI units). The defaults are those of Autoware's
    intersection module (``intersection.param.yaml`` of autoware.universe): the creep speed
    without a traffic light (occlusion.absence_traffic_light.creep_velocity), the ego's assumed
    acceleration and speed through the junction (common.intersection_max_accel,
    common.intersection_velocity) and the margin before a crossing vehicle
    (collision_detection.not_prioritized.collision_start_margin_time); the creep line is ours."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    v_creep: float = Field(1.388, gt=0, description="creep speed (5 km/h) [m/s]")
    creep_distance: float = Field(
        4.0, gt=NEAR_LINE, description="creep line before the yield line [m]"
    )
    a_go: float = Field(0.5, gt=0, description="acceleration assumed for the crossing [m/s²]")
    v_pass: float = Field(2.778, gt=0, description="speed assumed for the crossing [m/s]")
    margin: float = Field(4.0, ge=0, description="time margin of the sight distance [s]")


class CreepPlanner(Planner):
    """The creeping baseline (module docstring) behind the planner's interface."""

    def __init__(
        self,
        junction: Junction,
        config: PlannerConfig | None = None,
        creep: CreepParams | None = None,
    ) -> None:
        self.creep = creep or CreepParams()
        super().__init__(junction, config)

    @property
    def s_creep(self) -> float:
        """Route position of the creep line [m]."""
        return self.s_stop_ref - self.creep.creep_distance

    @property
    def v_go(self) -> float:
        """Speed assumed through the junction [m/s]: ``v_pass``, at most the curve speed of
        the merge context."""
        merge = next(c for c in self.contexts if c.kind == "merge")
        curve = merge.assumptions.curve
        v_curve = curve.v_curve if curve is not None else self.junction.v_sl
        return min(self.creep.v_pass, v_curve)

    def spec(self) -> tuple[type, tuple]:
        return type(self), (self.junction, self.config, self.creep)

    def required_sight(self, s0: float, v0: float) -> float:
        """d_req [m] at route position s0 [m] and speed v0 [m/s] (module docstring)."""
        c, j = self.creep, self.junction
        dist = max(j.s_pga - s0, 0.0)
        v0 = max(v0, 0.0)
        if v0 >= self.v_go:
            t_clear = dist / max(v0, 1e-3)
        else:
            t_acc = (self.v_go - v0) / c.a_go
            d_acc = 0.5 * (v0 + self.v_go) * t_acc
            if dist <= d_acc:
                t_clear = (np.sqrt(v0 * v0 + 2.0 * c.a_go * dist) - v0) / c.a_go
            else:
                t_clear = t_acc + (dist - d_acc) / self.v_go
        v_other = j.v_sl * self.config.safety.speeding_tolerance
        return float(v_other * (t_clear + c.margin))

    def phase(self, ctx: SituationContext, x0: np.ndarray) -> str:
        """ "approach", "creep" or "go" (module docstring)."""
        s0, v0 = float(x0[0]), float(x0[1])
        if ctx.kind != "merge" or s0 > self.s_stop_ref + STOP_TOLERANCE:
            return "go"
        if self.ego_end_of_sight(s0) >= self.required_sight(s0, v0):
            return "go"
        if s0 >= self.s_stop_ref - NEAR_LINE:
            return "go"  # peeked as far as it may: decide on what it sees (no stop-and-go)
        return "approach" if s0 < self.s_creep - NEAR_LINE else "creep"

    def _options(
        self, ctx: SituationContext, x0: np.ndarray, rel: RelevantObjects, geo: Geometry
    ) -> list[OptionGroup]:
        phase = self.phase(ctx, x0)
        if phase == "go":
            return super()._options(ctx, x0, rel, geo)
        cfg = self.config
        groups = self.creep_options(x0, phase)
        ahead = np.flatnonzero(rel.leader_on_ego_lane)
        if ahead.size:  # behind a vehicle on the minor road: follow it, and stop at the line
            i = ahead[np.argmin(rel.leaders.mu[ahead, 0])]
            lead = (rel.leaders.mu[i], rel.leaders.v[i], float(rel.leaders.length[i]))
            if lead[0][0] < self.junction.s_exit:
                groups += follow_options(x0, geo, *lead, self.t, cfg, to_stop=True,
                                         to_pga=False)  # fmt: skip
        target = replace(geo, s_stop=self.s_creep) if phase == "approach" else geo
        groups += stop_options(x0, target, cfg, "gentle_stop")
        return groups + stop_options(x0, geo, cfg, "fail_safe")

    def creep_stop_distance(self) -> float:
        """Distance [m] over which the creep comes to rest at the yield line: ``NEAR_LINE``, or
        more where the comfort bound requires it — the minimum-jerk stop from v with a = 0 over
        d peaks at 1.5 v³/d² (linear jerk), so d ≥ √(1.5 v³ / (0.9 j_max))."""
        j_max = self.config.limits.jerk_max
        if j_max is None:
            return NEAR_LINE
        return max(NEAR_LINE, float(np.sqrt(1.5 * self.creep.v_creep**3 / (0.9 * j_max))))

    def creep_options(self, x0: np.ndarray, phase: str) -> list[OptionGroup]:
        """I = 2 "creep" (preferred over the stops): to ``v_creep`` at the creep line (approach
        only), on at v_creep to `creep_stop_distance` before the yield line, and stop at it;
        the first arrival time sampled around the constant-acceleration one."""
        c, sp = self.creep, self.config.sampling
        s0, v0 = float(x0[0]), max(float(x0[1]), 0.0)
        d_last = self.creep_stop_distance()
        s_hold = self.s_stop_ref - d_last
        t_last = 2.0 * d_last / c.v_creep  # creep speed to rest over d_last
        if phase == "approach":
            pts = [(self.s_creep, c.v_creep), (s_hold, c.v_creep), (self.s_stop_ref, 0.0)]
            dts = [(s_hold - self.s_creep) / c.v_creep, t_last]
        elif s0 < s_hold - 0.1:
            pts = [(s_hold, c.v_creep), (self.s_stop_ref, 0.0)]
            dts = [t_last]
        else:
            return []
        d1 = pts[0][0] - s0
        # from rest (after a stop) the approach may speed up first: at least √(a_go·d1) on
        # average, not the crawl of v_creep/2
        v_mean = max(0.5 * (v0 + c.v_creep), min(np.sqrt(c.a_go * d1), self.v_go) if
                     phase == "approach" else 0.0, 0.1)  # fmt: skip
        t1 = d1 / v_mean * np.array([0.9, 1.0, 1.2, 1.5])
        t1 = t1[t1 >= sp.min_segment_time]
        if t1.size == 0:
            return []
        times = t1[:, None] + np.concatenate([[0.0], np.cumsum(dts)])[None, :]
        states = np.array([[s, v, 0.0] for s, v in pts])
        states = np.broadcast_to(states, (t1.size, *states.shape)).copy()
        return [OptionGroup("creep", 2, TargetBatch(states, times))]

    def _capped(self, ctx: SituationContext, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v_max (breaks, values) with v_creep from the creep line to the yield line while
        creeping (else the context's)."""
        vmax = ctx.constraints.v_max
        if self.phase(ctx, x0) != "creep":
            return vmax.breaks, vmax.values
        lo, hi = self.s_creep - NEAR_LINE, self.s_stop_ref + STOP_TOLERANCE + NEAR_LINE
        breaks = np.unique(np.concatenate([vmax.breaks, [lo, hi]]))
        values = vmax(breaks)
        inside = (breaks >= lo) & (breaks < hi)
        values = np.where(inside, np.minimum(values, self.creep.v_creep), values)
        return breaks, values

    def _check_args(self, x0: np.ndarray, ctx: SituationContext, rel: RelevantObjects) -> tuple:
        args = super()._check_args(x0, ctx, rel)
        breaks, values = self._capped(ctx, x0)
        return (args[0], breaks, values, *args[3:])

    def _v0_excess(self, x0: np.ndarray, ctx: SituationContext) -> float:
        breaks, values = self._capped(ctx, x0)
        i = int(np.clip(np.searchsorted(breaks, x0[0], side="right") - 1, 0, values.size - 1))
        return max(0.0, float(x0[1]) - float(values[i]) - self.config.limits.v_tolerance)
