"""Algorithm 1: combined behaviour and longitudinal planning in one step.

    C, x₀ ← SelectAndUpdateContext;  L_rel ← ExtractObjectsForRiskModel
    for each importance class I (highest first):
        generate the class's candidates (analytic OCP, vectorised), check S_C,
        evaluate the risk model on the passageway, keep the cheapest feasible one
        if one was found: stop (early termination, options of lower I are not explored)
    fall back to the fail-safe emergency brake, which is always feasible.

One cycle (:meth:`Planner.plan`): :meth:`Planner.prepare` computes what the cycle needs once
(:class:`~cavplan.planning.cycle.Cycle`: x₀, the context, the relevant objects, the emergency
brake, whether the CAV is committed, the behaviour options of the planner's policy — by default
those of :data:`cavplan.behavior.table.OPTIONS`); then the passes of
:data:`cavplan.planning.passes.PASSES` run top to bottom — Algorithm 1 first, its fall-backs
(second chance, jerk-relaxed, risk-relaxed) only in a cycle in which every earlier pass failed —
and the first valid candidate is the plan; else the emergency brake.

The candidates of one class are evaluated together; within a class the risk model runs in order
of increasing cost without risk, and stops once that lower bound exceeds the best total cost
(p_risk ≥ 0, so this returns exactly the candidate the full loop of Algorithm 1 returns;
``exhaustive=True`` evaluates every candidate, for plots and for the test that checks this).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from cavplan.behavior.options import Geometry, OptionGroup
from cavplan.behavior.table import SECOND_CHANCE, Lead, OptionInputs, sample
from cavplan.config import PlannerConfig
from cavplan.context.horizon import horizon_config
from cavplan.context.situation import SituationContext, precompute_contexts, select_context
from cavplan.context.speed_limits import PiecewiseConstant
from cavplan.environment.objects import SPEED_BOUND, EgoState, PlanningInput, as_real
from cavplan.environment.relevance import RelevantObjects, extract_relevant_objects
from cavplan.longitudinal.candidates import (
    Trajectories,
    concatenate,
    emergency_brake,
    evaluate_batch,
    time_grid,
)
from cavplan.longitudinal.kernel import REASONS
from cavplan.planning import constraints as cc
from cavplan.planning.cycle import Cycle, PassLog
from cavplan.planning.passes import EMERGENCY, PASSES, Facts, Pass, schedule
from cavplan.planning.policy import PaperPolicy, Policy
from cavplan.planning.result import CandidateSet, PlanResult
from cavplan.risk.kernel import risk_fast
from cavplan.risk.model import SafetyGaps
from cavplan.road.conflict import box_entry, contacts, lane_footprint
from cavplan.road.junction import Junction
from cavplan.road.visibility import end_of_sight_upstream
from cavplan.safety.iss import HOLD_INTRUSION, STOP_TOLERANCE, Passageway, passageway

RISK_CHUNK = 64  # candidates per call of the risk kernel (the pruning by cost between calls)
STANDSTILL_SPEED = 1e-3  # [m/s] at or below it a negative initial acceleration is taken as 0
P_STOP_ALL = 2.0  # [-] a threshold of the risk kernel above any p_risk: every object evaluated


def _next_lower_limit(v_max, s0: float, v_now: float) -> tuple[float, float] | None:
    """(s, v) where v_max next drops below its value at s0 (a curve or the route end)."""
    ahead = np.flatnonzero((v_max.breaks > s0) & (v_max.values < v_now - 1e-9))
    if ahead.size == 0:
        return None
    i = int(ahead[0])
    return float(v_max.breaks[i]), float(v_max.values[i])


class InvalidPlanningInput(ValueError):
    """The ego state cannot be planned from (non-finite, negative speed, off the map)."""


def _clear_first(
    p_risk, passage: Passageway, idx: np.ndarray, cost, comfy, n_grid: int, tie: float
) -> int:
    """Position in ``idx`` of the committed merge to drive: among those within ``tie``
    (``RiskParams.risk_tie``) of the least p_risk, those within the comfort bound on jerk
    (``comfy``) first, then the first to reach the PGA (one that never does counts as reaching
    it after the horizon), ties by cost."""
    p = np.nan_to_num(p_risk, nan=0.0)
    tied = p <= np.min(p) + tie
    i_pga = np.where(passage.reaches_pga[idx], passage.i_pga[idx], n_grid)
    order = np.lexsort((cost, i_pga, ~comfy, ~tied))
    return int(order[0])


def _subset(p: Passageway, idx: np.ndarray) -> Passageway:
    return Passageway(p.leaves_stop_set[idx], p.reaches_pga[idx], p.i_pnr[idx], p.i_pga[idx])


class Planner:
    """Plans on one map; contexts are pre-computed once at construction. ``policy`` chooses the
    behaviour options and the speed limit the candidates are checked against (default: the
    paper's, :class:`~cavplan.planning.policy.PaperPolicy`; the creeping baseline is
    :class:`~cavplan.planning.creep.CreepPolicy`)."""

    def __init__(
        self, junction: Junction, config: PlannerConfig | None = None, policy: Policy | None = None
    ):
        self.junction = junction
        self.policy: Policy = policy if policy is not None else PaperPolicy()
        self.passes: tuple[Pass, ...] = PASSES  # Algorithm 1 and its fall-backs, in order
        # the horizon covers the way from a stop at the yield line to the PGA (context.horizon)
        self.config = horizon_config(junction, config or PlannerConfig())
        self.contexts: tuple[SituationContext, ...] = precompute_contexts(junction, self.config)
        self.t = time_grid(self.config.sampling.T_pred, self.config.sampling.dt)
        c = self.config
        self.gaps = SafetyGaps(
            ego_reaction=c.safety.ego_reaction_time,
            ego_brake=-c.limits.a_min,
            other_reaction=c.safety.other_reaction_time,
            other_brake_follow=c.safety.other_brake_follow,
            other_brake_lead=c.safety.other_brake_lead,
            ego_length=c.vehicle.length,
        )
        self.s_stop_ref = junction.s_stop - 0.5 * c.vehicle.length
        # the CAV's reference where its box would reach a priority lane (HOLD_INTRUSION deep):
        # up to here a CAV that overshot the line (tracking) can still hold
        self.s_hold_ref = max(
            self.s_stop_ref + STOP_TOLERANCE,
            box_entry(junction, self.s_stop_ref, c.vehicle.length, c.vehicle.width,
                      clearance=-HOLD_INTRUSION),
        )  # fmt: skip
        self._eos_s, self._eos = self._end_of_sight_table()
        # where the box meets a vehicle driving on the target lane (the contact check)
        self._footprint = lane_footprint(
            junction, self.s_stop_ref - c.vehicle.length, c.vehicle.length, c.vehicle.width,
            0.5 * c.safety.other_width + c.safety.contact_margin,
        )  # fmt: skip
        self._warm_up()

    def spec(self) -> tuple[type, tuple]:
        """(class, constructor arguments) that rebuild this planner (e.g. in a worker)."""
        return type(self), (self.junction, self.config, self.policy)

    def _warm_up(self) -> None:
        """One cycle in the merge context, so that the compiled kernels are loaded (or, on a
        fresh install, compiled) here and not inside the first timed planning cycle."""
        s = max(self.s_stop_ref - 8.0, 0.0)
        xy = self.junction.ego_route.point_at(np.array([s]))[0]
        yaw = float(self.junction.ego_route.heading_at(np.array([s]))[0])
        self.plan(PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, 3.0), (), 1.0, 0.0, 0.0))

    def _end_of_sight_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Ego end of sight past the house along the merge context (static occluders only), so
        the online cycle looks it up instead of ray casting. Outside the merge context the
        virtual vehicle plays no role (there is no passageway)."""
        merge = next(c for c in self.contexts if c.kind == "merge")
        s = np.arange(max(merge.s_start - 5.0, 0.0), merge.s_end + 0.5, 0.5)
        xy = self.junction.ego_route.point_at(s)
        rng = self.config.risk.ego_sensor_range
        eos = np.array([end_of_sight_upstream(self.junction, p, rng) for p in xy])
        return s, eos

    def ego_end_of_sight(self, s: float) -> float:
        """Ego end of sight [m upstream of the merge point] at route position s, from the table
        (the smaller of the two neighbouring entries)."""
        i = int(np.clip(np.searchsorted(self._eos_s, s) - 1, 0, self._eos_s.size - 2))
        return float(min(self._eos[i], self._eos[i + 1]))  # the more pessimistic neighbour

    # ------------------------------------------------------------------ inputs
    @staticmethod
    def clean_input(inp: PlanningInput) -> PlanningInput:
        """The input with every scalar a float (NaN where it is no real number: a string, None,
        a complex number, an array), so that no field of a wrong type raises: a NaN ego state
        or clock is then InvalidPlanningInput, a NaN p_rel counts as 0 and a NaN external time
        stamp as no L_ext; the objects are checked field by field in
        :func:`~cavplan.environment.relevance.extract_relevant_objects`."""
        e = inp.ego
        if isinstance(e, EgoState):
            ego = EgoState(*(as_real(getattr(e, k)) for k in ("x", "y", "yaw", "v", "a")),
                           timestamp=as_real(e.timestamp))  # fmt: skip
        else:
            ego = EgoState(np.nan, np.nan, np.nan, np.nan)
        ext = inp.external_timestamp
        try:
            objects = tuple(inp.objects)
        except TypeError:
            objects = (inp.objects,)  # not a sequence: one unusable entry
        return PlanningInput(
            ego=ego, objects=objects, p_rel=as_real(inp.p_rel), t_now=as_real(inp.t_now),
            external_timestamp=None if ext is None else as_real(ext), held=bool(inp.held),
        )  # fmt: skip

    def _initial_state(self, inp: PlanningInput) -> tuple[np.ndarray, float]:
        """(x₀, lateral offset) of an input cleaned by :meth:`clean_input`."""
        e = inp.ego
        vals = np.array([e.x, e.y, e.yaw, e.v, e.a, inp.t_now], dtype=float)
        if not np.all(np.isfinite(vals)):
            raise InvalidPlanningInput("ego state has non-finite values")
        if e.v < -0.1:
            raise InvalidPlanningInput(f"ego speed {e.v} m/s is negative")
        if e.v > SPEED_BOUND:
            raise InvalidPlanningInput(f"ego speed {e.v:.3g} m/s is no road vehicle's")
        s, d = self.junction.ego_route.to_frenet(np.array([[e.x, e.y]]))
        if abs(d[0]) > 10.0 or s[0] < -1.0 or s[0] > self.junction.ego_route.length + 1.0:
            raise InvalidPlanningInput(
                f"ego at ({e.x:.1f}, {e.y:.1f}) is {abs(d[0]):.1f} m off its route"
            )
        lim = self.config.limits
        a0 = float(np.clip(e.a, lim.a_min, lim.a_max))
        v0 = max(float(e.v), 0.0)
        if v0 <= STANDSTILL_SPEED:
            a0 = max(a0, 0.0)  # at rest the brakes hold the vehicle: it does not decelerate
        return np.array([float(s[0]), v0, a0]), float(d[0])

    def _geometry(self, ctx: SituationContext) -> Geometry:
        j = self.junction
        curve = ctx.assumptions.curve
        v_curve = curve.v_curve if curve is not None else j.v_sl
        if ctx.kind == "merge":
            return Geometry(self.s_stop_ref, j.s_exit, j.s_pga, v_curve, j.v_sl)
        return Geometry(None, None, None, v_curve, j.v_sl)

    def option_inputs(self, x0: np.ndarray, ctx: SituationContext, rel: RelevantObjects,
                      overshoots: bool, committed: bool) -> OptionInputs:  # fmt: skip
        """What the cycle's behaviour options are sampled from (:mod:`cavplan.behavior.table`)."""
        lead = self._lead(rel)
        before_line = bool(x0[0] <= self.s_stop_ref + STOP_TOLERANCE)
        merge = ctx.kind == "merge"
        v_now = float(ctx.constraints.v_max(np.array([x0[0]]))[0])
        return OptionInputs(
            x0=x0, context=ctx, geometry=self._geometry(ctx), t=self.t, config=self.config,
            lead=None if lead is None else Lead(*lead),
            # timed to the road users' passing, not to a worst-case occupant's front (merges)
            timed=rel.risk_objects.select(~rel.risk_objects.worst_mask()) if merge
            else rel.risk_objects,
            s_exit=self.junction.s_exit, before_line=before_line,
            hold=(not before_line or overshoots) and not committed, s_hold=self.s_hold_ref,
            v_now=v_now,
            # the back-up options' target (lane keeping and curves; no back-up in a merge)
            recovery=(v_now, None) if merge else self._recovery_target(ctx, x0, lead),
        )  # fmt: skip

    def _lead(self, rel: RelevantObjects) -> tuple | None:
        """(μ, v, length) of the nearest leader on the ego lane, or None."""
        ego_leaders = np.flatnonzero(rel.leader_on_ego_lane)
        if not ego_leaders.size:
            return None
        i = ego_leaders[np.argmin(rel.leaders.mu[ego_leaders, 0])]
        return rel.leaders.mu[i], rel.leaders.v[i], float(rel.leaders.length[i])

    def _recovery_target(self, ctx: SituationContext, x0: np.ndarray, lead) -> tuple:
        """(v_target, entry) of the back-up options (I = 1) of the lane and curve contexts: the
        speed valid now — or the next lower limit, if it lies within the horizon's reach, with
        entry = (s, v) of that limit to be timed into from the current state (else None) —
        and no faster than the leader."""
        vmax = ctx.constraints.v_max
        v_target = float(vmax(np.array([x0[0]]))[0])
        entry = _next_lower_limit(vmax, float(x0[0]), v_target)
        if entry is not None:
            if entry[0] - x0[0] < max(x0[1], v_target) * self.config.sampling.T_pred:
                v_target = entry[1]
            else:
                entry = None  # beyond the horizon's reach
        if lead is not None:
            v_target = min(v_target, float(max(lead[1][0], 0.0)))
        return v_target, entry

    # ------------------------------------------------------------------ checks
    def _check_args(
        self, x0: np.ndarray, ctx: SituationContext, rel: RelevantObjects, overshoots: bool
    ) -> tuple:
        """The constraint arguments of `kernel.check_grid` (after s, v, a, t) for this cycle."""
        lim = self.config.limits
        breaks, values = self._speed_limit(ctx, x0)
        v0_excess = self._v0_excess(x0, breaks, values)
        lims = np.array(
            [
                lim.a_min,
                lim.a_max,
                lim.a_tolerance,
                lim.v_tolerance,
                v0_excess,
                lim.t_grace,
                lim.v_negative_tolerance,
            ]
        )
        s_stop, s_pga = self._stop_and_pga(ctx, x0, overshoots)
        stop = np.array(
            [
                np.nan if s_stop is None else s_stop,
                np.nan if s_pga is None else s_pga,
                self.config.safety.ego_reaction_time,
                -lim.a_min,
            ]
        )
        lead = rel.leaders
        half = 0.5 * (lead.length + self.config.vehicle.length)
        mu = np.ascontiguousarray(lead.mu.reshape(lead.count, self.t.size))
        v_l = np.ascontiguousarray(lead.v.reshape(lead.count, self.t.size))
        return (
            lims, breaks, values, stop, mu, v_l,
            np.ascontiguousarray(half, dtype=float), np.array(self._lead_gap()),
        )  # fmt: skip

    def _evaluate_level(
        self, x0: np.ndarray, groups: list[OptionGroup], check_args: tuple, jerk: bool = True
    ) -> tuple[Trajectories, np.ndarray, Passageway]:
        """Candidates of one importance class: trajectories, rejection reasons ('' = passes
        S_C) and passageways — evaluated and checked in one compiled pass per group
        (`reference_check` is the numpy equivalent of the check); ``jerk=False`` leaves the
        comfort bound out."""
        parts = [
            evaluate_batch(x0, g.batch, self.t, self.config.cost.w_t, check=check_args)
            for g in groups
        ]
        traj = concatenate([p[0] for p in parts])
        code, leaves, reaches, i_pnr, i_pga = (
            np.concatenate([p[1][i] for p in parts]) for i in range(5)
        )
        reason = np.asarray(REASONS, dtype=object)[code]
        if jerk:
            self._jerk_check(traj, reason, groups[0].importance if groups else 0)
        return traj, reason, Passageway(leaves, reaches, i_pnr, i_pga)

    def _jerk_check(
        self, traj: Trajectories, reason: np.ndarray, importance: int, only=None
    ) -> None:
        """The comfort bound (``LimitParams.jerk_max``, beyond the paper) on the candidates of
        a class with I ≥ 1 that pass everything else (and are in the mask ``only``, if given):
        ``reason`` becomes "jerk" in place. Fail-safe stops (I = 0) and the emergency brake are
        exempt: a stop before the line may need more."""
        j_max = self.config.limits.jerk_max
        if j_max is None or importance < 1:
            return
        bad = (reason == "") & cc.jerk_violation(traj.j, j_max)
        if only is not None:
            bad &= only
        reason[bad] = "jerk"

    def _lead_gap(self) -> tuple[float, float, float, float]:
        """(δ, |a_ego|, |a_lead|, standstill gap [m]) of s⁺ behind a lead vehicle."""
        c = self.config
        return (c.safety.ego_reaction_time, -c.limits.a_min, c.safety.other_brake_lead,
                c.safety.standstill_gap)  # fmt: skip

    def _speed_limit(self, ctx: SituationContext, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v_max (breaks, values) the candidates are checked against: the policy's, if it caps
        the context's."""
        capped = self.policy.speed_limit(self, ctx, x0)
        vmax = ctx.constraints.v_max
        return (vmax.breaks, vmax.values) if capped is None else capped

    def _v0_excess(self, x0: np.ndarray, breaks: np.ndarray, values: np.ndarray) -> float:
        """Initial excess over v_max (breaks, values: :meth:`_speed_limit`) beyond the
        tolerance (so the tolerance cannot ratchet the allowance up from cycle to cycle)."""
        v_lim = float(PiecewiseConstant(breaks, values)(np.array([x0[0]]))[0])
        return max(0.0, float(x0[1]) - v_lim - self.config.limits.v_tolerance)

    def _stop_and_pga(
        self, ctx: SituationContext, x0: np.ndarray, overshoots: bool
    ) -> tuple[float | None, float | None]:
        """The stop set's bound (the yield line plus the tolerance; for a CAV already past
        it, or that overshoots it, the hold limit before the priority lane) and s_PGA [m], or
        (None, None)."""
        if ctx.constraints.s_stop is None:
            return None, None
        line = self.s_stop_ref + STOP_TOLERANCE
        held = x0[0] > line or (ctx.kind == "merge" and overshoots)
        return (self.s_hold_ref if held else line), ctx.assumptions.s_pga

    def reference_check(
        self,
        traj: Trajectories,
        x0: np.ndarray,
        ctx: SituationContext,
        rel: RelevantObjects,
        importance: int = 0,
    ) -> tuple[np.ndarray, Passageway]:
        """numpy reference of `_evaluate_level`'s check (same reasons, same passageways) for the
        tests, for candidates of class ``importance``."""
        lim, cfg = self.config.limits, self.config
        reason = np.full(traj.size, "", dtype=object)
        v_max = cc.static_speed_violation(
            traj.s, traj.v, self.t, ctx.constraints.v_max,
            self._v0_excess(x0, *self._speed_limit(ctx, x0)),
            lim.v_tolerance, lim.t_grace,
        )  # fmt: skip
        checks = [
            ("a_bounds", cc.acceleration_violation(traj.a, lim.a_min, lim.a_max, lim.a_tolerance)),
            ("v_negative", cc.negative_speed(traj.v, lim.v_negative_tolerance)),
            ("v_max", v_max),
        ]
        if rel.leaders.count:
            bad = cc.dynamic_speed_violation(
                traj.s, traj.v, rel.leaders, cfg.vehicle.length, self._lead_gap(), lim.v_tolerance
            )
            checks.append(("v_max_dynamic", bad))
        s_stop, s_pga = self._stop_and_pga(ctx, x0, self._overshoots(x0))
        passage = passageway(
            traj.s, traj.v, s_stop, s_pga, cfg.safety.ego_reaction_time, -lim.a_min
        )
        checks.append(("no_pga", passage.leaves_stop_set & ~passage.reaches_pga))
        j_max = lim.jerk_max
        if j_max is not None and importance >= 1:
            checks.append(("jerk", cc.jerk_violation(traj.j, j_max)))
        for name, bad in reversed(checks):  # the first failing check names the reason
            reason[bad] = name
        return reason, passage

    # ------------------------------------------------------------------ main
    def prepare(self, inp: PlanningInput) -> Cycle:
        """Algorithm 1 lines 1-3 and the option sampling: x₀, C, L_rel ∪ O_virt, L_B, and what
        the passes need of them, computed once (:class:`~cavplan.planning.cycle.Cycle`).

        A NaN p_rel counts as 0 (unreliable: the external list is not used); others are clipped
        to [0, 1].
        """
        inp = self.clean_input(inp)
        x0, _ = self._initial_state(inp)
        ctx = select_context(self.contexts, float(x0[0]))
        p_rel = float(inp.p_rel) if np.isfinite(inp.p_rel) else 0.0
        inp = replace(inp, p_rel=float(np.clip(p_rel, 0.0, 1.0)))
        rel = extract_relevant_objects(
            self.junction, float(x0[0]), inp, self.t, self.config, self.ego_end_of_sight(x0[0])
        )
        brake = self._brake(x0)
        overshoots = self._overshoots_at(brake)
        committed = self._committed_at(x0, ctx, brake)
        inputs = self.option_inputs(x0, ctx, rel, overshoots, committed)
        return Cycle(
            x0=x0, context=ctx, relevant=rel, brake=brake, overshoots=overshoots,
            committed=committed,
            can_stop=ctx.kind == "merge" and float(x0[0]) < self.junction.s_pga and not committed,
            groups=self.policy.options(self, inputs), inputs=inputs,
            check=self._check_args(x0, ctx, rel, overshoots),
        )  # fmt: skip

    def plan(
        self, inp: PlanningInput, exhaustive: bool = False, keep_candidates: bool = False
    ) -> PlanResult:
        """One planning cycle: the passes of :data:`~cavplan.planning.passes.PASSES` in order
        until one finds a valid candidate, else the emergency brake. Never returns without a
        trajectory."""
        tick = time.perf_counter()
        cycle = self.prepare(inp)
        timings = {"context_ms": (time.perf_counter() - tick) * 1e3}
        levels = tuple(sorted({g.importance for g in cycle.groups}, reverse=True))
        merge_level = max((g.importance for g in cycle.groups if g.kind == "merge"), default=None)
        facts = Facts(levels, merge_level, self.config.limits.jerk_max is not None,
                      cycle.committed)  # fmt: skip
        log = PassLog(keep_candidates)
        evaluated: dict[tuple, tuple] = {}  # (source, class) → candidates (a pass judges again)
        chosen, by = None, None
        for p, level in schedule(facts, self.passes):
            groups = self._pass_groups(cycle, p, level)
            if not groups:
                continue
            key = (p.source, level)
            t1 = time.perf_counter()
            if key not in evaluated:
                evaluated[key] = self._evaluate_level(cycle.x0, groups, cycle.check, False)
            log.t_traj += time.perf_counter() - t1
            chosen = self._run_pass(cycle, p, level, groups, evaluated[key], exhaustive, log)
            if chosen is not None:
                by = p
                break
        timings.update(trajectories_and_constraints_ms=log.t_traj * 1e3, risk_ms=log.t_risk * 1e3)
        total_options = sum(g.batch.size for g in cycle.groups) + 1
        result = self._result(chosen, cycle, total_options, log.evaluated, log.rejections)
        timings["total_ms"] = (time.perf_counter() - tick) * 1e3
        jm = self.config.limits.jerk_max
        jerk_relaxed = (
            by is not None and not by.bounded and jm is not None
            and not (np.max(np.abs(result.j)) <= jm)
        )  # fmt: skip
        return replace(
            result, past_pnr=cycle.committed, risk_relaxed=by is not None and by.risk != "bound",
            jerk_relaxed=bool(jerk_relaxed), first_pass=by is self.passes[0],
            pass_name=EMERGENCY if by is None else by.name, timings_ms=timings,
            candidates=tuple(log.sets) if keep_candidates else None,
        )  # fmt: skip

    def _pass_groups(self, cycle: Cycle, p: Pass, level: int) -> list[OptionGroup]:
        """The options pass ``p`` judges for class ``level``."""
        if p.source == "second_chance":
            return sample(SECOND_CHANCE, cycle.inputs)
        return [g for g in cycle.groups if g.importance == level]

    def _run_pass(
        self, cycle: Cycle, p: Pass, level: int, groups: list[OptionGroup],
        candidates: tuple, exhaustive: bool, log: PassLog,
    ) -> tuple | None:  # fmt: skip
        """Pass ``p`` on the (evaluated, checked) candidates of ``groups``: the chosen one as
        (group, row, trajectories, index, cost, p_risk, passageway), or None."""
        cfg, rel = self.config, cycle.relevant
        traj, reason, passage = candidates
        reason = reason.copy()
        if p.jerk == "bound":
            self._jerk_check(traj, reason, level)
        elif p.jerk == "relaxed" and cycle.can_stop:  # the bound stays on those into the lane
            self._jerk_check(traj, reason, level, passage.leaves_stop_set)
        t3 = time.perf_counter()
        base = traj.cost_jerk + cfg.cost.w_tf * traj.cost_time
        least_risky = p.risk == "least_risky"
        p_risk, reason = self._risk(traj, passage, base, reason, rel, exhaustive or least_risky)
        if least_risky:
            reason = np.where(reason == "risk", "feasible", reason)
            reason = self._contact_check(cycle, traj, reason)
        log.t_risk += time.perf_counter() - t3
        if p.counted:
            log.evaluated += traj.size
            for r in reason:
                if r not in ("", "feasible"):
                    log.rejections[r] = log.rejections.get(r, 0) + 1
        cost = base + cfg.cost.w_risk * np.nan_to_num(p_risk, nan=0.0)
        kinds = np.concatenate([np.full(g.batch.size, g.kind, dtype=object) for g in groups])
        if log.keep:
            log.sets.append(CandidateSet(kinds, np.full(traj.size, level), traj, reason, cost,
                                         p_risk, p.name, p.bounded))  # fmt: skip
        ok = reason == "feasible"
        if not ok.any():
            return None
        idx = np.flatnonzero(ok)
        if least_risky:
            jm = cfg.limits.jerk_max
            comfy = (
                np.max(np.abs(traj.j[idx]), axis=1) <= jm
                if jm is not None else np.ones(idx.size, dtype=bool)
            )  # fmt: skip
            n_grid = traj.s.shape[1]
            k = int(idx[_clear_first(p_risk[idx], passage, idx, cost[idx], comfy, n_grid,
                                     cfg.risk.risk_tie)])  # fmt: skip
        else:
            k = int(idx[np.argmin(cost[idx])])
        rows = np.concatenate([np.arange(g.batch.size) for g in groups])
        gidx = np.concatenate([np.full(g.batch.size, i) for i, g in enumerate(groups)])
        return groups[gidx[k]], int(rows[k]), traj, k, float(cost[k]), float(p_risk[k]), passage

    def _brake(self, x0: np.ndarray) -> tuple[np.ndarray, ...]:
        """The emergency brake from x0: (s, v, a, j) over the time grid."""
        lim = self.config.limits
        return emergency_brake(x0, self.t, lim.a_min, lim.jerk_emergency)

    def _overshoots_at(self, brake: tuple[np.ndarray, ...]) -> bool:
        return float(brake[0][-1]) > self.s_stop_ref + STOP_TOLERANCE

    def _committed_at(self, x0: np.ndarray, ctx: SituationContext, brake: tuple) -> bool:
        if ctx.kind != "merge" or float(x0[0]) >= self.junction.s_pga:
            return False
        return float(brake[0][-1]) > self.s_hold_ref

    def _overshoots(self, x0: np.ndarray) -> bool:
        """True if even the emergency brake would end past the yield line's tolerance (a CAV
        braking late, or carried on by the actuator's lag): it is offered the stops to
        ``s_hold_ref`` as well (a stop candidate's jerk is not bounded, so one to the line
        may still exist)."""
        return self._overshoots_at(self._brake(x0))

    def committed(self, x0: np.ndarray, ctx: SituationContext) -> bool:
        """True once even the emergency brake would end with the box on a priority lane (past
        ``s_hold_ref``), before the PGA in the merge context: the CAV can no longer stop
        before the conflict zone, so braking is no longer the safe reaction — clearing the
        zone is (the ``risk_relaxed`` pass of :mod:`cavplan.planning.passes`). A CAV that
        overshot the yield line's tolerance, or will, but can still stop short of the lane is
        offered stops to there, and holds. (The emergency brake's jerk is bounded, the stop
        candidates' is not, so a stop can exist past this point.)"""
        return self._committed_at(x0, ctx, self._brake(x0))

    def comfort_committed(self, inp: PlanningInput) -> bool:
        """True past the comfort point of no return: in the merge context before the PGA, a
        stop within the comfort bound on jerk (a ramp to a_min at jerk_max) would end past
        ``s_hold_ref``."""
        lim = self.config.limits
        if lim.jerk_max is None:
            return False
        x0, _ = self._initial_state(self.clean_input(inp))
        ctx = select_context(self.contexts, float(x0[0]))
        if ctx.kind != "merge" or float(x0[0]) >= self.junction.s_pga:
            return False
        s_stop = emergency_brake(x0, self.t, lim.a_min, lim.jerk_max)[0]
        return float(s_stop[-1]) > self.s_hold_ref

    def contact(self, s: np.ndarray, rel: RelevantObjects) -> np.ndarray:
        """(K,) True where the route positions s (K, G) [m] bring the box into contact with
        the mean prediction of an observed vehicle on the target lane, within
        ``SafetyParams.contact_margin``. Not vehicles: the virtual one; not on the target
        lane: the rule violators on the opposite lane (projected onto the target lane for the
        risk model, but where the CAV's box never goes)."""
        obj = rel.risk_objects
        seen = np.ones(obj.length.size, dtype=bool) if obj.hidden is None else ~obj.hidden
        seen &= ~np.isin(np.asarray(obj.ids, dtype=object), list(rel.violators))
        sf = self.config.safety
        # a stretch of lane (an occupant, a pair) by both its ends
        ends = seen & np.any(obj.extent_array() > 0, axis=1)
        mu = np.concatenate([obj.mu[seen], (obj.mu - obj.extent_array())[ends]])
        length = np.concatenate([obj.length[seen], obj.length[ends]])
        return contacts(
            s, self._footprint, self.config.vehicle.length, mu, length, sf.contact_margin
        )

    def _contact_check(self, cycle: Cycle, traj, reason) -> np.ndarray:
        """Past the PNR, among the merges the least risky one is taken from: a merge that
        would drive into an observed vehicle's mean prediction is no way out ("contact"), if
        the emergency brake avoids that contact or another merge does. (If every merge and the
        brake meet one, the least risky merge is still taken: clearing the lane is then the
        better bet.)"""
        ok, rel = reason == "feasible", cycle.relevant
        hit = self.contact(traj.s, rel)
        if not (ok & hit).any():
            return reason
        if bool(self.contact(cycle.brake[0][None, :], rel)[0]) and not (ok & ~hit).any():
            return reason
        return np.where(ok & hit, "contact", reason)

    def _risk(self, traj, passage, base, reason, rel, exhaustive):
        """p_risk per candidate (NaN where not evaluated) and the final status per candidate."""
        cfg = self.config
        reason = reason.copy()
        p_risk = np.full(traj.size, np.nan)
        ok = reason == ""
        no_window = ok & ~passage.leaves_stop_set
        p_risk[no_window] = 0.0  # never leaves the stop set: formally safe (ISS)
        reason[no_window] = "feasible"
        need = np.flatnonzero(ok & passage.leaves_stop_set)
        if need.size == 0:
            return p_risk, reason
        need = need[np.argsort(base[need], kind="stable")]
        best = np.min(base[no_window]) if no_window.any() else np.inf
        for start in range(0, need.size, RISK_CHUNK):
            idx = need[start : start + RISK_CHUNK]
            if not exhaustive and base[idx[0]] >= best:
                reason[need[start:]] = "pruned_by_cost"
                break
            p, _ = risk_fast(
                traj.s[idx],
                traj.v[idx],
                _subset(passage, idx),
                rel.risk_objects,
                self.gaps,
                *self._risk_mode(rel.p_rel, P_STOP_ALL if exhaustive else cfg.risk.p_risk_max),
                sigma_floor=cfg.risk.sigma_min,
            )
            p_risk[idx] = p
            feas = p <= cfg.risk.p_risk_max
            reason[idx] = np.where(feas, "feasible", "risk")
            if feas.any():
                best = min(best, float(np.min(base[idx][feas] + cfg.cost.w_risk * p[feas])))
        return p_risk, reason

    def _risk_mode(self, p_rel: float, p_stop: float) -> tuple[float, float, float]:
        """(p_rel, p_stop, set_k) for the risk kernel: the risk model, or the set-based
        baseline (``RiskParams.mode``; p_rel not blended)."""
        rk = self.config.risk
        if rk.mode == "set_based":
            return 1.0, p_stop, rk.set_k
        return p_rel, p_stop, 0.0

    def _result(self, chosen, cycle: Cycle, total, evaluated, rejections) -> PlanResult:
        cfg, x0, ctx, rel = self.config, cycle.x0, cycle.context, cycle.relevant
        common = dict(
            context=ctx.kind,
            options_total=total,
            options_evaluated=evaluated,
            rejections=rejections,
            p_rel_used=rel.p_rel,
            use_external=rel.use_external,
            end_of_sight=rel.eos_upstream,
            relevant_objects=rel.risk_objects.ids,
            dropped_objects={k: tuple(v) for k, v in rel.dropped.items()},
            corrupt_objects=rel.corrupt,
            unplaced_objects=rel.unplaced,
            t=self.t,
        )
        if chosen is None:
            s, v, a, j = cycle.brake
            w = (cfg.cost.w_t + self.t) / (2 + 2 * self.t)
            cost = float(np.trapezoid(w * j * j, self.t))
            # its residual risk is reported, not used: nothing else was valid
            s_stop, s_pga = self._stop_and_pga(ctx, x0, cycle.overshoots)
            passage = passageway(
                s[None], v[None], s_stop, s_pga, cfg.safety.ego_reaction_time, -cfg.limits.a_min
            )
            p_em, _ = risk_fast(
                s[None], v[None], passage, rel.risk_objects, self.gaps,
                *self._risk_mode(rel.p_rel, P_STOP_ALL), sigma_floor=cfg.risk.sigma_min,
            )  # fmt: skip
            return PlanResult(
                behavior="fail_safe_emergency",
                importance=0,
                targets=np.array([[s[-1], 0.0, 0.0]]),
                target_times=np.array(
                    [self.t[np.argmax(v <= 0)] if np.any(v <= 0) else self.t[-1]]
                ),
                t_pga=None,
                cost=cost,
                p_risk=float(p_em[0]),
                feasible=False,
                s=s,
                v=v,
                a=a,
                j=j,
                **common,
            )
        g, row, traj, k, cost, p_risk, passage = chosen
        t_pga = round(float(self.t[passage.i_pga[k]]), 9) if passage.reaches_pga[k] else None
        return PlanResult(
            behavior=g.kind,
            importance=g.importance,
            targets=g.batch.states[row],
            target_times=g.batch.times[row],
            t_pga=t_pga,
            cost=cost,
            p_risk=p_risk,
            feasible=True,
            s=traj.s[k],
            v=traj.v[k],
            a=traj.a[k],
            j=traj.j[k],
            **common,
        )
