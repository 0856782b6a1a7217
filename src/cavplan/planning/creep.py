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

It is a policy of the planner (:class:`CreepPolicy`, options and speed limit); the passes,
checks and risk model are the planner's. :func:`creep_planner` makes the planner with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.behavior.options import OptionGroup, follow_options, stop_options
from cavplan.behavior.table import OPTIONS, OptionInputs, sample
from cavplan.config import PlannerConfig
from cavplan.context.situation import SituationContext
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


@dataclass(frozen=True)
class CreepPolicy:
    """The creeping baseline (module docstring) as the planner's policy
    (:class:`cavplan.planning.policy.Policy`)."""

    params: CreepParams = field(default_factory=CreepParams)

    def s_creep(self, planner: Planner) -> float:
        """Route position of the creep line [m]."""
        return planner.s_stop_ref - self.params.creep_distance

    def v_go(self, planner: Planner) -> float:
        """Speed assumed through the junction [m/s]: ``v_pass``, at most the curve speed of
        the merge context."""
        merge = next(c for c in planner.contexts if c.kind == "merge")
        curve = merge.assumptions.curve
        v_curve = curve.v_curve if curve is not None else planner.junction.v_sl
        return min(self.params.v_pass, v_curve)

    def required_sight(self, planner: Planner, s0: float, v0: float) -> float:
        """d_req [m] at route position s0 [m] and speed v0 [m/s] (module docstring)."""
        c, j, v_go = self.params, planner.junction, self.v_go(planner)
        dist = max(j.s_pga - s0, 0.0)
        v0 = max(v0, 0.0)
        if v0 >= v_go:
            t_clear = dist / max(v0, 1e-3)
        else:
            t_acc = (v_go - v0) / c.a_go
            d_acc = 0.5 * (v0 + v_go) * t_acc
            if dist <= d_acc:
                t_clear = (np.sqrt(v0 * v0 + 2.0 * c.a_go * dist) - v0) / c.a_go
            else:
                t_clear = t_acc + (dist - d_acc) / v_go
        v_other = j.v_sl * planner.config.safety.speeding_tolerance
        return float(v_other * (t_clear + c.margin))

    def phase(self, planner: Planner, ctx: SituationContext, x0: np.ndarray) -> str:
        """ "approach", "creep" or "go" (module docstring)."""
        s0, v0 = float(x0[0]), float(x0[1])
        if ctx.kind != "merge" or s0 > planner.s_stop_ref + STOP_TOLERANCE:
            return "go"
        if planner.ego_end_of_sight(s0) >= self.required_sight(planner, s0, v0):
            return "go"
        if s0 >= planner.s_stop_ref - NEAR_LINE:
            return "go"  # peeked as far as it may: decide on what it sees (no stop-and-go)
        return "approach" if s0 < self.s_creep(planner) - NEAR_LINE else "creep"

    def options(self, planner: Planner, inputs: OptionInputs) -> list[OptionGroup]:
        x0, geo, cfg = inputs.x0, inputs.geometry, planner.config
        phase = self.phase(planner, inputs.context, x0)
        if phase == "go":
            return sample(OPTIONS, inputs)
        groups = self.creep_options(planner, x0, phase)
        lead = inputs.lead
        if lead is not None and lead.mu[0] < planner.junction.s_exit:
            # behind a vehicle on the minor road: follow it, and stop at the line
            groups += follow_options(x0, geo, lead.mu, lead.v, lead.length, planner.t, cfg,
                                     to_stop=True, to_pga=False)  # fmt: skip
        target = replace(geo, s_stop=self.s_creep(planner)) if phase == "approach" else geo
        groups += stop_options(x0, target, cfg, "gentle_stop")
        return groups + stop_options(x0, geo, cfg, "fail_safe")

    def creep_stop_distance(self, planner: Planner) -> float:
        """Distance [m] over which the creep comes to rest at the yield line: ``NEAR_LINE``, or
        more where the comfort bound requires it — the minimum-jerk stop from v with a = 0 over
        d peaks at 1.5 v³/d² (linear jerk), so d ≥ √(1.5 v³ / (0.9 j_max))."""
        j_max = planner.config.limits.jerk_max
        if j_max is None:
            return NEAR_LINE
        return max(NEAR_LINE, float(np.sqrt(1.5 * self.params.v_creep**3 / (0.9 * j_max))))

    def creep_options(self, planner: Planner, x0: np.ndarray, phase: str) -> list[OptionGroup]:
        """I = 2 "creep" (preferred over the stops): to ``v_creep`` at the creep line (approach
        only), on at v_creep to `creep_stop_distance` before the yield line, and stop at it;
        the first arrival time sampled around the constant-acceleration one."""
        c, sp = self.params, planner.config.sampling
        s0, v0 = float(x0[0]), max(float(x0[1]), 0.0)
        d_last = self.creep_stop_distance(planner)
        s_stop, s_creep = planner.s_stop_ref, self.s_creep(planner)
        s_hold = s_stop - d_last
        t_last = 2.0 * d_last / c.v_creep  # creep speed to rest over d_last
        if phase == "approach":
            pts = [(s_creep, c.v_creep), (s_hold, c.v_creep), (s_stop, 0.0)]
            dts = [(s_hold - s_creep) / c.v_creep, t_last]
        elif s0 < s_hold - 0.1:
            pts = [(s_hold, c.v_creep), (s_stop, 0.0)]
            dts = [t_last]
        else:
            return []
        d1 = pts[0][0] - s0
        # from rest (after a stop) the approach may speed up first: at least √(a_go·d1) on
        # average, not the crawl of v_creep/2
        v_mean = max(0.5 * (v0 + c.v_creep), min(np.sqrt(c.a_go * d1), self.v_go(planner)) if
                     phase == "approach" else 0.0, 0.1)  # fmt: skip
        t1 = d1 / v_mean * np.array([0.9, 1.0, 1.2, 1.5])
        t1 = t1[t1 >= sp.min_segment_time]
        if t1.size == 0:
            return []
        times = t1[:, None] + np.concatenate([[0.0], np.cumsum(dts)])[None, :]
        states = np.array([[s, v, 0.0] for s, v in pts])
        states = np.broadcast_to(states, (t1.size, *states.shape)).copy()
        return [OptionGroup("creep", 2, TargetBatch(states, times))]

    def speed_limit(
        self, planner: Planner, ctx: SituationContext, x0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """v_max with v_creep from the creep line to the yield line while creeping (else the
        context's: None)."""
        if self.phase(planner, ctx, x0) != "creep":
            return None
        vmax = ctx.constraints.v_max
        lo = self.s_creep(planner) - NEAR_LINE
        hi = planner.s_stop_ref + STOP_TOLERANCE + NEAR_LINE
        breaks = np.unique(np.concatenate([vmax.breaks, [lo, hi]]))
        values = vmax(breaks)
        inside = (breaks >= lo) & (breaks < hi)
        values = np.where(inside, np.minimum(values, self.params.v_creep), values)
        return breaks, values


def creep_planner(
    junction: Junction, config: PlannerConfig | None = None, creep: CreepParams | None = None
) -> Planner:
    """The planner with the creeping baseline's policy."""
    return Planner(junction, config, CreepPolicy(creep or CreepParams()))
