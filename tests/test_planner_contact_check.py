"""The contact check past the point of no return (Planner._contact_check, road.conflict).

A committed CAV takes the least risky merge when no class of Algorithm 1 has a valid
candidate; it must not take one that drives into a vehicle it sees. Campaign episode 1252
(fault "missing") did: stopped with a corner 0.2 m on the target lane, beside a car that had
braked for it, it turned into that car's side.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from cavplan.config import PlannerConfig
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.longitudinal.candidates import emergency_brake
from cavplan.planning.planner import Planner
from cavplan.road.conflict import FOOTPRINT_STEP, contacts, lane_footprint
from cavplan.road.geometry import box_corners
from cavplan.road.junction import load_builtin
from cavplan.studies import campaign as cm

J = load_builtin("occluded_yield_junction")
CFG = PlannerConfig()
L, W = CFG.vehicle.length, CFG.vehicle.width
MARGIN = CFG.safety.contact_margin
HALF_BAND = 0.5 * CFG.safety.other_width + MARGIN


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(J, CFG)


def _ego_box(s: float):
    xy = J.ego_route.point_at(np.array([s]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s]))[0])
    return shapely.polygons(box_corners(xy[0], xy[1], yaw, L, W))


def _lane_rect(mu: float, length: float):
    """The vehicle's box on the target lane grown by the margin on every side (mu: route
    coordinates of the lane)."""
    s_lane = np.array([mu + J.target_offset])
    xy = J.target_lane.centre.point_at(s_lane)[0]
    yaw = float(J.target_lane.centre.heading_at(s_lane)[0])
    return shapely.polygons(box_corners(xy[0], xy[1], yaw, length + 2 * MARGIN, 2 * HALF_BAND))


def test_footprint_equals_polygon_overlap():
    """On the straight target lane the table's interval test is exact: it agrees with the
    polygon intersection of the CAV's box (at the table's sample nearest to s) and the
    vehicle's box grown by the margin, for random positions before, in and past the table."""
    s_from = 140.0
    table = lane_footprint(J, s_from, L, W, HALF_BAND)
    s_tab = table[0]
    rng = np.random.default_rng(7)
    n_meet = 0
    for _ in range(1500):
        s = float(rng.uniform(s_from - 5.0, J.s_pga + 15.0))
        length = float(rng.uniform(3.5, 6.0))
        mu = float(rng.uniform(140.0, 185.0))
        got = bool(contacts(np.array([[s]]), table, L, np.array([[mu]]), np.array([length]),
                            MARGIN)[0])  # fmt: skip
        if s < s_tab[0]:
            s_box = s
        elif s > s_tab[-1]:
            s_box = s
        else:
            s_box = float(s_tab[int(np.rint((s - s_tab[0]) / FOOTPRINT_STEP))])
        truth = bool(shapely.intersects(_ego_box(s_box), _lane_rect(mu, length)))
        assert got == truth, (s, mu, length)
        n_meet += got
    assert 100 < n_meet < 1400  # both outcomes well sampled


def test_footprint_before_the_conflict_zone_is_empty():
    """Up to where the box first comes within the band, the table says no overlap."""
    s, lo, hi = lane_footprint(J, 140.0, L, W, HALF_BAND)
    dist = shapely.distance(
        [_ego_box(q) for q in s[::20]],
        shapely.buffer(shapely.linestrings(J.target_lane.centre.xy), HALF_BAND, cap_style="flat"),
    )
    assert np.array_equal(np.isnan(lo[::20]), dist > 0.0)
    assert np.array_equal(np.isnan(lo), np.isnan(hi))
    assert np.all(lo[~np.isnan(lo)] <= hi[~np.isnan(hi)])


def _on_route(s: float, v: float = 0.0) -> EgoState:
    xy = J.ego_route.point_at(np.array([s]))[0]
    return EgoState(float(xy[0]), float(xy[1]), float(J.ego_route.heading_at(np.array([s]))[0]), v)


def _car(x: float, v: float, name: str = "car") -> ObjectState:
    """A car centred on the target lane at map x [m] (the lane runs along +x there)."""
    y = float(J.target_lane.centre.point_at(np.array([200.0]))[0][1])
    return ObjectState(name, x, y, 0.0, v, "ego", 0.0, sigma_pos=0.2, sigma_v=0.2)


def test_committed_cav_does_not_drive_into_a_car_alongside(planner):
    """Episode 1252's situation: at rest at s = 147.56 m, past s_hold_ref, a car beside the
    CAV's intruding corner. Every merge meets it, the emergency brake (standing still) does
    not: the CAV holds. Without the car it merges."""
    inp = PlanningInput(_on_route(147.56), (_car(-7.5, 0.0),), 0.0, 0.0)
    res = planner.plan(inp)
    assert res.past_pnr
    assert res.behavior == "fail_safe_emergency"
    assert np.ptp(res.s) < 1e-6
    alone = planner.plan(PlanningInput(_on_route(147.56), (), 0.0, 0.0))
    assert alone.past_pnr and alone.behavior == "merge"


def test_a_rule_violator_on_the_opposite_lane_is_not_a_contact(planner):
    """A car on the opposite lane heading the target lane's way (a rule violator: the risk
    model projects it onto the target lane) is where the CAV's box never goes: it does not
    freeze a committed CAV that is at rest with a corner in the lane (review case)."""
    y = float(J.opposite_lane.centre.point_at(np.array([100.0]))[0][1])
    for x, v in ((-7.5, 0.0), (0.0, 0.0), (3.0, 1.0)):
        car = ObjectState("wrong", x, y, 0.0, v, "ego", 0.0, sigma_pos=0.2, sigma_v=0.2)
        inp = PlanningInput(_on_route(147.56), (car,), 0.0, 0.0)
        rel = planner.prepare(inp).relevant
        assert rel.violators == ("wrong",)
        assert not planner.contact(planner.plan(inp).s[None, :], rel)[0]
        assert planner.plan(inp).behavior == "merge", (x, v)


def test_contact_check_keeps_the_least_risky_merge_when_braking_meets_too(planner):
    """A CAV standing well inside the lane with a car closing in from behind: standing still
    meets the car (mean prediction), so stopping is no way out and the merge is kept."""
    x0 = _on_route(156.0)
    car = _car(-25.0, 8.0)
    inp = PlanningInput(x0, (car,), 0.0, 0.0)
    rel = planner.prepare(inp).relevant
    brake = emergency_brake(np.array([156.0, 0.0, 0.0]), planner.t, -4.0, 10.0)[0]
    assert planner.contact(brake[None, :], rel)[0]
    res = planner.plan(inp)
    assert res.past_pnr and res.behavior == "merge"


def test_committed_plans_avoid_contact_when_the_brake_does(planner):
    """Safety property over random committed situations (CAV between s_hold_ref and the
    lane, 0–3 m/s; 1–3 observed cars on the target lane, standing or driving): whenever the
    emergency brake keeps clear of every car's mean prediction, so does the chosen plan."""
    rng = np.random.default_rng(11)
    checked = 0
    for k in range(60):
        s = float(rng.uniform(planner.s_hold_ref + 0.05, J.s_exit - 1.0))
        v = float(rng.uniform(0.0, 3.0))
        cars = tuple(
            _car(float(rng.uniform(-30.0, 8.0)), float(rng.choice([0.0, rng.uniform(0, 9)])),
                 f"c{i}")
            for i in range(int(rng.integers(1, 4)))
        )  # fmt: skip
        inp = PlanningInput(_on_route(s, v), cars, 0.0, 0.0)
        c = planner.prepare(inp)
        x0, ctx, rel = c.x0, c.context, c.relevant
        if not planner.committed(x0, ctx):
            continue
        lim = planner.config.limits
        brake = emergency_brake(x0, planner.t, lim.a_min, lim.jerk_emergency)[0]
        if planner.contact(brake[None, :], rel)[0]:
            continue
        res = planner.plan(inp)
        assert not planner.contact(res.s[None, :], rel)[0], (k, s, v, cars)
        checked += 1
    assert checked >= 20


def test_episode_1252_merges_without_collision():
    """The campaign episode that collided on de902eb: now merged, no collision."""
    row = cm.run_job((0, 1252, "full"))
    assert not row["collision"]
    assert row["outcome"] == "merged"
