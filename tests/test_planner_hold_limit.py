"""The hold limit before the priority lane, and stops that leave the tracker a margin.

Truths: the box entry against the hand geometry of the built-in junction (lane edge y = −3.5 m,
front-left corner of a route-aligned box); the commitment boundary against the jerk-limited
brake's hand kinematics; on a junction with a 2 m yield-line setback, a CAV that overshot the
line's tolerance holds short of the lane instead of merging into a risky gap.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy.optimize import brentq
from shapely.ops import unary_union

from cavplan.behavior.options import Geometry, stop_options
from cavplan.config import PlannerConfig
from cavplan.context.situation import select_context
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.planning.planner import Planner
from cavplan.road.conflict import box_entry
from cavplan.road.geometry import box_corners
from cavplan.road.junction import JunctionParams, build_junction, load_builtin
from cavplan.safety.iss import HOLD_INTRUSION, STOP_MARGIN, STOP_TOLERANCE

J = load_builtin("occluded_yield_junction")
CFG = PlannerConfig()
L, W = CFG.vehicle.length, CFG.vehicle.width


def _corner_y(j, s: float) -> float:
    """y [m] of the front-left corner (the one nearer the main road on the right turn)."""
    p = j.ego_route.point_at(np.array([s]))[0]
    h = float(j.ego_route.heading_at(np.array([s]))[0])
    return float(p[1] + 0.5 * L * np.sin(h) + 0.5 * W * np.cos(h))


def test_box_entry_matches_the_hand_geometry_of_the_corner():
    s_ref = J.s_stop - 0.5 * L
    edge = -J.params.lane_width  # the target lane's south edge
    s_hand = brentq(lambda s: _corner_y(J, s) - edge, s_ref, J.s_exit)
    assert box_entry(J, s_ref, L, W) == pytest.approx(s_hand, abs=0.011)
    # a clearance moves it upstream, by about clearance / (dy/ds) of the corner
    assert box_entry(J, s_ref, L, W, clearance=0.1) < box_entry(J, s_ref, L, W) - 0.05
    # an intrusion: the corner 0.2 m into the lane
    s_in = brentq(lambda s: _corner_y(J, s) - (edge + 0.2), s_ref, J.s_exit)
    assert box_entry(J, s_ref, L, W, clearance=-0.2) == pytest.approx(s_in, abs=0.011)


def test_box_entry_touches_exactly_there():
    s_ref = J.s_stop - 0.5 * L
    s_e = box_entry(J, s_ref, L, W)
    zone = unary_union(J.priority_lanes)

    def touches(s):
        p = J.ego_route.point_at(np.array([s]))[0]
        h = float(J.ego_route.heading_at(np.array([s]))[0])
        box = shapely.Polygon(box_corners(p[0], p[1], h, L, W))
        return box.distance(zone) <= 1e-9

    assert not touches(s_e - 0.02) and touches(s_e + 0.02)


def test_box_entry_without_priority_lanes_is_the_merge_point():
    from dataclasses import replace

    bare = replace(J, priority_lanes=())
    assert box_entry(bare, J.s_stop - 3.0, L, W) == J.s_exit


def test_planner_hold_limit_is_the_lane_entry_but_never_before_the_tolerance():
    p = Planner(J)
    entry = box_entry(J, p.s_stop_ref, L, W, clearance=-HOLD_INTRUSION)
    assert p.s_hold_ref == pytest.approx(max(p.s_stop_ref + STOP_TOLERANCE, entry))
    far = Planner(build_junction(JunctionParams(yield_line_setback=2.0)))
    assert far.s_hold_ref > far.s_stop_ref + STOP_TOLERANCE + 0.5  # room to hold


FAR = build_junction(JunctionParams(yield_line_setback=2.0))
PFAR = Planner(FAR)


def _input(j, s_ego: float, v: float, a: float, car_x: float) -> PlanningInput:
    xy = j.ego_route.point_at(np.array([s_ego]))[0]
    yaw = float(j.ego_route.heading_at(np.array([s_ego]))[0])
    car = ObjectState("car", car_x, -1.75, 0.0, j.v_sl, "external", 0.0, sigma_pos=0.3)
    return PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, v, a, 0.0), (car,), 0.99,
                         0.0, 0.0)  # fmt: skip


@pytest.mark.parametrize("v0", [1.0, 2.0])
def test_committed_exactly_when_the_brake_ends_past_the_hold_limit(v0):
    """Hand kinematics of the brake ramp (as in test_planner_committed.py), against s_hold_ref."""
    lim = PFAR.config.limits
    a, jk = -lim.a_min, lim.jerk_emergency
    tau = a / jk
    v1 = v0 - jk * tau**2 / 2
    dist = v0 * tau - jk * tau**3 / 6 + v1**2 / (2 * a)
    for margin, expected in ((0.02, False), (-0.02, True)):
        s0 = PFAR.s_hold_ref - dist - margin
        ctx = select_context(PFAR.contexts, s0)
        assert PFAR.committed(np.array([s0, v0, 0.0]), ctx) is expected


@pytest.mark.parametrize("past, v0", [(0.4, 0.0), (0.6, 0.3), (0.8, 0.0)])
def test_overshot_cav_holds_short_of_the_lane_instead_of_a_risky_merge(past, v0):
    """Past the line's tolerance but able to stop before the lane: a car 45 m away makes
    every merge too risky, so the CAV must stop (not merge with relaxed risk), and the stop
    must end short of the lane."""
    s0 = PFAR.s_stop_ref + past
    res = PFAR.plan(_input(FAR, s0, v0, 0.0, -45.0))
    assert not res.past_pnr and not res.risk_relaxed
    assert res.behavior in ("gentle_stop", "fail_safe", "fail_safe_emergency")
    assert res.v[-1] <= 1e-6 and res.s[-1] <= PFAR.s_hold_ref + 1e-6
    assert res.p_risk <= PFAR.config.risk.p_risk_max


def test_overshot_cav_merges_once_the_road_is_free():
    s0 = PFAR.s_stop_ref + 0.6
    res = PFAR.plan(_input(FAR, s0, 0.0, 0.0, -400.0))
    assert res.behavior == "merge" and not res.risk_relaxed
    assert res.p_risk <= PFAR.config.risk.p_risk_max


def _geo(j, p):
    return Geometry(p.s_stop_ref, j.s_exit, j.s_pga, 4.0, j.v_sl)


@pytest.mark.parametrize("d_line, v0, a0", [(3.0, 2.0, -0.5), (1.5, 1.2, -0.3), (0.8, 0.8, 0.0)])
def test_stops_leave_the_tracker_its_margin(d_line, v0, a0):
    """Approaching the line, the fixed-target stops end STOP_MARGIN short of the tolerance,
    every stop ends at rest within it, and (near the line) free stops aim at the margin too."""
    p = Planner(J)
    s0 = p.s_stop_ref - d_line
    aim = p.s_stop_ref + STOP_TOLERANCE - STOP_MARGIN
    for kind in ("gentle_stop", "fail_safe"):
        groups = stop_options(np.array([s0, v0, a0]), _geo(J, p), CFG, kind)
        fixed = groups[0].batch.states[:, -1, :]
        assert np.all(fixed[:, 0] <= aim + 1e-9)
        ends = np.concatenate([g.batch.states[:, -1, :] for g in groups])
        assert np.all(ends[:, 0] <= p.s_stop_ref + STOP_TOLERANCE + 1e-9)
        assert np.all(ends[:, 1] == 0.0)
        if len(groups) > 1:  # free stops: two of them end just short of the aim
            free = np.concatenate([g.batch.states[:, -1, 0] for g in groups[1:]])
            assert np.any((free <= aim + 1e-9) & (free >= aim - 0.05 * (aim - s0) - 1e-9))


def test_inside_the_margin_free_stops_use_the_tolerance():
    p = Planner(J)
    s0 = p.s_stop_ref + STOP_TOLERANCE - 0.5 * STOP_MARGIN
    groups = stop_options(np.array([s0, 0.2, 0.0]), _geo(J, p), CFG, "fail_safe")
    ends = np.concatenate([g.batch.states[:, -1, 0] for g in groups if g.batch.size])
    assert ends.size and np.all(ends <= p.s_stop_ref + STOP_TOLERANCE + 1e-9)
    assert np.all(ends >= s0)  # never backwards


def _box_at_intrusion(depth: float) -> np.ndarray:
    """The CAV's state (x, y, yaw, v) on its route where its front-left corner is ``depth``
    [m] into the target lane (past its south edge y = −3.5 m), at rest."""
    s_ref = J.s_stop - 0.5 * L
    s = brentq(lambda s: _corner_y(J, s) - (-J.params.lane_width + depth), s_ref, J.s_exit)
    p = J.ego_route.point_at(np.array([s]))[0]
    h = float(J.ego_route.heading_at(np.array([s]))[0])
    return np.array([p[0], p[1], h, 0.0])


@pytest.mark.parametrize("depth, brakes", [(0.02, False), (0.1, True), (0.45, True)])
def test_drivers_pass_a_corner_at_the_lane_edge_but_brake_for_one_in_the_lane(depth, brakes):
    from cavplan.sim import traffic as tr
    from cavplan.sim.episode import PASS_INTRUSION, _ego_obstacle

    assert (depth > PASS_INTRUSION) is brakes
    x = _box_at_intrusion(depth)
    s_cav = float(J.target_lane.centre.to_frenet(x[None, :2])[0][0])
    cars = tr.spawn(J.target_lane, [s_cav - 40.0], [J.v_sl], J.v_sl)
    obstacle = _ego_obstacle(x, J.target_lane, L, W, cars, s_cav)
    assert (obstacle is not None) is brakes
    if brakes:  # the obstacle's rear is the intruding corner, at rest
        assert obstacle[0] - 0.5 * L < s_cav + 0.5 * L and obstacle[1] == pytest.approx(0.0)


@pytest.mark.parametrize("index", [306, 474])
def test_campaign_episodes_that_crept_to_the_tolerance_now_hold(index):
    """Campaign episodes (seed 0) where a stop that ended at the line's tolerance (306: creeping
    at 0.1 m/s; 474: a fail-safe stop after a p_rel crash under 50 % loss) made the CAV count as
    committed and merge at p_risk up to 0.88 and 0.29: now it holds, then merges within
    p_risk,max, without a collision."""
    from cavplan.studies.campaign import run_job

    row = run_job((0, index, "full"))
    assert row["outcome"] == "merged" and not row["collision"]
    assert row["risk_relaxed_cycles"] == 0
