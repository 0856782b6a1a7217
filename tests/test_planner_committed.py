"""Past the yield line the CAV is committed: clearing the conflict zone beats braking in it.

Hand set-up: the CAV's centre 0.5 m or more past the yield-line reference (beyond the hold
limit, where its box would reach the target lane) at 1 m/s, a car on the target lane
45 m before the merge point at v_sl — close enough that every merge exceeds p_risk,max.
Before the line the same situation must give a stop.
"""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.longitudinal.candidates import emergency_brake
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.safety.iss import STOP_TOLERANCE

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)


def _input(s_ego: float, v: float, car_x: float) -> PlanningInput:
    xy = J.ego_route.point_at(np.array([s_ego]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s_ego]))[0])
    car = ObjectState("car", car_x, -1.75, 0.0, J.v_sl, "external", 0.0, sigma_pos=0.3)
    return PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, v, 0.0, 0.0), (car,), 0.99,
                         0.0, 0.0)  # fmt: skip


@pytest.mark.parametrize("past", [0.5, 1.0, 2.0, 4.0])
def test_committed_merge_takes_the_least_risky_candidate_that_clears_first(past):
    s0 = PLANNER.s_stop_ref + past
    inp = _input(s0, 1.0, -45.0)
    res = PLANNER.plan(inp, exhaustive=True, keep_candidates=True)
    assert PLANNER.committed(np.array([s0, 1.0, 0.0]), res_ctx(s0))
    assert res.past_pnr and res.risk_relaxed and res.feasible and res.behavior == "merge"
    (merges,) = [c for c in res.candidates if c.pass_name == "risk_relaxed"]  # the least-risk pass
    ok = merges.status == "feasible"
    assert ok.any()
    p_min = float(np.nanmin(merges.p_risk[ok]))
    assert p_min <= res.p_risk <= p_min + PlannerConfig().risk.risk_tie + 1e-12
    assert res.p_risk > PLANNER.config.risk.p_risk_max  # the situation is really a risky one
    # of the equally risky merges (the comfortable ones, |j| within the bound, if any) the one
    # that reaches the PGA first (from the grid: the first time its s reaches s_PGA), which
    # clears the conflict zone soonest
    tied = ok & (merges.p_risk <= p_min + PlannerConfig().risk.risk_tie)
    comfy = np.max(np.abs(merges.trajectories.j), axis=1) <= PLANNER.config.limits.jerk_max
    if (tied & comfy).any():
        tied &= comfy
    s = merges.trajectories.s[tied]
    reach = s >= J.s_pga
    t_reach = np.where(reach.any(axis=1), PLANNER.t[np.argmax(reach, axis=1)], np.inf)
    assert res.t_pga is not None
    assert res.t_pga == pytest.approx(float(t_reach.min()), abs=1e-9)


def res_ctx(s0):
    from cavplan.context.situation import select_context

    return select_context(PLANNER.contexts, s0)


def test_same_situation_before_the_line_stops():
    s0 = PLANNER.s_stop_ref - 3.0
    res = PLANNER.plan(_input(s0, 1.0, -45.0))
    assert not res.past_pnr and not res.risk_relaxed
    assert res.behavior in ("gentle_stop", "fail_safe")
    assert res.p_risk <= PLANNER.config.risk.p_risk_max


def test_not_committed_within_the_stop_tolerance_or_after_the_pga():
    for s0 in (PLANNER.s_stop_ref, PLANNER.s_stop_ref + STOP_TOLERANCE - 0.01, J.s_pga + 0.1):
        assert not PLANNER.committed(np.array([s0, 0.0, 0.0]), res_ctx(s0))


@pytest.mark.parametrize("v0", [1.0, 2.0, 4.0])
def test_committed_exactly_when_the_emergency_brake_ends_past_the_hold_limit(v0):
    """Hand kinematics: from (v0, a0 = 0) the brake ramps to a_min at jerk J, so it travels
    v0 τ − J τ³/6 during the ramp τ = |a_min|/J (if v0 lasts that long) and then
    v1²/(2|a_min|) with v1 = v0 − J τ²/2. Committed iff s0 + that distance > the hold limit
    (where the box would reach the priority lane)."""
    lim = PLANNER.config.limits
    a, jk = -lim.a_min, lim.jerk_emergency
    tau = a / jk
    v1 = v0 - jk * tau**2 / 2
    assert v1 > 0  # the ramp completes for these speeds
    dist = v0 * tau - jk * tau**3 / 6 + v1**2 / (2 * a)
    assert PLANNER.s_hold_ref >= PLANNER.s_stop_ref + STOP_TOLERANCE
    for margin, expected in ((0.02, False), (-0.02, True)):
        s0 = PLANNER.s_hold_ref - dist - margin
        assert PLANNER.committed(np.array([s0, v0, 0.0]), res_ctx(s0)) is expected


def test_past_the_pnr_a_valid_stop_still_beats_a_risky_merge():
    """Review case: 2.7 m before the line at 3.5 m/s, accelerating at 2 m/s², a car 60 m
    away (every merge too risky). The jerk-bounded emergency brake would end past the hold
    limit (past the PNR), but a stop candidate still passes S_C: Algorithm 1 must take it,
    not relax the risk of a merge."""
    lim = PLANNER.config.limits
    x0 = np.array([PLANNER.s_stop_ref - 2.7, 3.5, 2.0])
    s_brake = emergency_brake(x0, PLANNER.t, lim.a_min, lim.jerk_emergency)[0]
    assert s_brake[-1] > PLANNER.s_hold_ref
    s0 = PLANNER.s_stop_ref - 2.7
    xy = J.ego_route.point_at(np.array([s0]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s0]))[0])
    car = ObjectState("car", -30.0, -1.75, 0.0, J.v_sl, "external", 0.0, sigma_pos=0.3)
    inp = PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, 3.5, 2.0, 0.0), (car,), 0.99,
                        0.0, 0.0)  # fmt: skip
    res = PLANNER.plan(inp)
    assert res.past_pnr
    assert res.behavior in ("gentle_stop", "fail_safe") and not res.risk_relaxed
    assert res.s[-1] <= PLANNER.s_stop_ref + STOP_TOLERANCE + 1e-6


def test_hold_limit_is_where_a_corner_is_5_cm_on_the_target_lane():
    """s_hold_ref against the box's corners in the target lane's Frenet frame: 2 cm before
    it every corner is less than HOLD_INTRUSION (5 cm) inside the lane edge, 2 cm after it
    one is more."""
    from cavplan.road.geometry import box_corners
    from cavplan.safety.iss import HOLD_INTRUSION

    car = PLANNER.config.vehicle
    half = 0.5 * J.target_lane.width

    def depth(s: float) -> float:
        xy = J.ego_route.point_at(np.array([s]))[0]
        yaw = float(J.ego_route.heading_at(np.array([s]))[0])
        corners = box_corners(xy[0], xy[1], yaw, car.length, car.width)
        return float(np.max(half - np.abs(J.target_lane.centre.to_frenet(corners)[1])))

    assert HOLD_INTRUSION == 0.05
    assert depth(PLANNER.s_hold_ref - 0.02) < HOLD_INTRUSION < depth(PLANNER.s_hold_ref + 0.02)


def test_a_cav_that_will_overshoot_the_line_holds_before_the_lane():
    """0.05 m before the line's tolerance at 0.8 m/s, braking at 1 m/s²: even the emergency
    brake ends past the tolerance but short of the hold limit, and every merge is too risky
    (a car 45 m away). The CAV is offered the stops to the hold limit and takes one (before,
    only stops to the line were offered, none valid, and it crawled into a risky merge)."""
    s0 = PLANNER.s_stop_ref + STOP_TOLERANCE - 0.05
    x0 = np.array([s0, 0.8, -1.0])
    lim = PLANNER.config.limits
    s_brake = emergency_brake(x0, PLANNER.t, lim.a_min, lim.jerk_emergency)[0]
    assert PLANNER.s_stop_ref + STOP_TOLERANCE < s_brake[-1] < PLANNER.s_hold_ref
    xy = J.ego_route.point_at(np.array([s0]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s0]))[0])
    car = ObjectState("car", -45.0, -1.75, 0.0, J.v_sl, "external", 0.0, sigma_pos=0.3)
    inp = PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, 0.8, -1.0, 0.0), (car,),
                        0.99, 0.0, 0.0)  # fmt: skip
    res = PLANNER.plan(inp)
    assert not res.past_pnr and not res.risk_relaxed and res.feasible
    assert res.behavior in ("gentle_stop", "fail_safe")
    assert res.s[-1] <= PLANNER.s_hold_ref + 1e-6 and np.all(res.v >= -1e-6)
