"""ExtractObjectsForRiskModel under corrupt input (cavplan.environment.relevance, rule 1 and the
pair rule): each case is one a hostile review found bolder than the clean input (issue 26 §1),
planned on the built-in junction and judged against the same scene with the field intact.

Truths: the clean scene's decision (it stops, or stays behind a standing car) must hold when a
field is corrupt; the object is counted (corrupt or unplaced), never silently gone.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from cavplan.config import PlannerConfig, RiskParams
from cavplan.environment.objects import EgoState, LanePrediction, ObjectState, PlanningInput
from cavplan.planning.planner import InvalidPlanningInput, Planner
from cavplan.risk.model import envelope_mass
from cavplan.road import load_builtin

J = load_builtin("occluded_yield_junction")
P = Planner(J, PlannerConfig())
ROUTE, TL = J.ego_route, J.target_lane.centre
S_MERGE = J.s_exit + J.target_offset  # the merge point on the target lane [m]


def ego_at(s0: float, v: float = 5.0) -> EgoState:
    x, y = ROUTE.point_at(np.array([s0]))[0]
    return EgoState(float(x), float(y), float(ROUTE.heading_at(np.array([s0]))[0]), v, 0.0, 0.0)


def on_target(s: float, d: float = 0.0, yaw=None, v=None, src="ego", id="car", **kw):
    x, y = TL.from_frenet(np.array([s]), np.array([d]))[0]
    h = float(TL.heading_at(np.array([s]))[0]) if yaw is None else yaw
    return ObjectState(id, float(x), float(y), h, J.v_sl if v is None else v, src, 0.0, **kw)


def plan(ego, objs, planner=P, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return planner.plan(PlanningInput(ego, tuple(objs), 1.0, 0.0, 0.0, **kw))


def enters_lane(res) -> bool:
    return res.t_pga is not None or float(np.max(res.s)) > P.s_hold_ref


NEAR_LINE = J.s_stop - 10.0


def test_a_car_25_m_upstream_stops_the_cav():
    """The reference scene of the cases below: the CAV 10 m before the line stops for it."""
    assert not enters_lane(plan(ego_at(NEAR_LINE), [on_target(S_MERGE - 25.0)]))


@pytest.mark.parametrize("yaw", [math.nan, math.inf])
def test_unknown_heading_keeps_a_standing_lead_car(yaw):
    """A standing car 15 m ahead on the ego lane, heading unknown: it stays a lead vehicle (it
    was dropped as behind_or_oncoming, since yaw 0 is not the route's heading there), and the
    plan stays behind it as with the heading known."""
    s0, sl = 120.0, 135.0
    x, y = ROUTE.point_at(np.array([sl]))[0]
    h = float(ROUTE.heading_at(np.array([sl]))[0])
    clean = plan(ego_at(s0, 8.0), [ObjectState("lead", float(x), float(y), h, 0.0, "ego", 0.0)])
    bad = plan(ego_at(s0, 8.0), [ObjectState("lead", float(x), float(y), yaw, 0.0, "ego", 0.0)])
    assert float(np.max(clean.s)) < sl and float(np.max(bad.s)) <= float(np.max(clean.s)) + 1e-6
    assert bad.corrupt_objects == ("lead",) and not bad.dropped_objects


@pytest.mark.parametrize("field,val", [("x", math.nan), ("y", math.inf), ("x", 2e6)])
def test_an_ego_object_without_position_may_stand_right_ahead(field, val):
    """An ego object without a usable position may be the standing car right ahead: the CAV
    brakes (it drove on past a standing car at s = 135 m before), and the virtual vehicle stands
    at the merge point."""
    s0, sl = 120.0, 135.0
    x, y = ROUTE.point_at(np.array([sl]))[0]
    kw = dict(x=float(x), y=float(y))
    kw[field] = val
    lead = ObjectState("lead", kw["x"], kw["y"], 0.0, 0.0, "ego", 0.0)
    res = plan(ego_at(s0, 8.0), [lead])
    assert res.unplaced_objects == ("lead",)
    assert float(np.max(res.s)) < sl
    assert res.end_of_sight <= 0.0


@pytest.mark.parametrize(
    "ego_estimate",
    [
        dict(d=0.0, yaw=math.pi),  # reversed heading: wrong_direction
        dict(d=-1.9, yaw=None),  # off the lane
        dict(d=1.9, yaw=math.pi),  # on the opposite lane, its way: rational_driver
    ],
)
def test_a_pair_whose_ego_estimate_is_dropped_keeps_the_external_one(ego_estimate):
    """An external car 25 m upstream and an ego estimate within the 2 m gate that the lane rules
    drop: the external estimate goes on alone (it was dropped as its duplicate: merge)."""
    ext = on_target(S_MERGE - 25.0, src="external", id="car_ext")
    ego = on_target(S_MERGE - 25.0, src="ego", id="car_ego", **ego_estimate)
    res = plan(ego_at(NEAR_LINE), [ext, ego])
    assert not enters_lane(res)
    assert "car_ext" in res.relevant_objects and "duplicate" not in res.dropped_objects


@pytest.mark.parametrize("source", ["radar", "Ego", None, 3])
def test_an_unknown_source_is_a_corrupt_field(source):
    res = plan(ego_at(NEAR_LINE), [on_target(S_MERGE - 25.0, src=source)])
    assert not enters_lane(res) and res.corrupt_objects == ("car",)


@pytest.mark.parametrize(
    "t,mu",
    [
        (np.array([0.0, 5e-324]), np.array([0.0, 1e5])),  # a time base that breaks the speed
        (np.linspace(100.0, 110.0, 6), None),  # absolute times: it does not cover the present
        (np.linspace(0.0, 10.0, 6), np.full(6, -9e5)),  # it does not start where the car is
    ],
)
def test_a_broken_prediction_is_replaced_by_the_reachable_set(t, mu):
    s = S_MERGE - 25.0
    mu = s + J.v_sl * (t - t[0]) if mu is None else mu + (s if mu[0] == 0.0 else 0.0)
    pred = LanePrediction(J.target_lane.name, t, mu, np.full(t.size, 0.5))
    res = plan(ego_at(NEAR_LINE), [on_target(s, prediction=pred)])
    assert not enters_lane(res) and res.corrupt_objects == ("car",)


@pytest.mark.parametrize("ts", [-1.0, -1e12, -math.inf])
def test_an_old_time_stamp_is_no_reason_to_drop(ts):
    """Older than max_object_age (or not finite): it may be anywhere it could have gone since,
    the reachable set over its age (it was dropped as stale: merge)."""
    car = on_target(S_MERGE - 25.0)
    car = ObjectState(car.id, car.x, car.y, car.yaw, car.v, "ego", ts)
    res = plan(ego_at(NEAR_LINE), [car])
    assert not enters_lane(res) and res.corrupt_objects == ("car",)


@pytest.mark.parametrize("dist", [60.0, 80.0, 100.0])
def test_an_unknown_speed_may_be_a_speeders(dist):
    """A car at 20 m/s (above the rational cap) stops the CAV; with its speed NaN the worst case
    is any speed up to SPEED_BOUND, not the rational driver's cap (that merged at 100 m)."""
    s0 = J.s_stop - 10.0
    clean = plan(ego_at(s0), [on_target(S_MERGE - dist, v=20.0)])
    bad = plan(ego_at(s0), [on_target(S_MERGE - dist, v=math.nan)])
    assert not enters_lane(bad) or enters_lane(clean)


def test_the_oracle_too_sees_an_unplaced_object_as_the_unobserved_lane():
    oracle = Planner(J, PlannerConfig(risk=RiskParams(virtual_vehicle=False)))
    car = on_target(S_MERGE - 25.0)
    assert not enters_lane(plan(ego_at(NEAR_LINE), [car], oracle))
    gone = ObjectState(car.id, math.nan, car.y, car.yaw, car.v, "external", 0.0)
    res = plan(ego_at(NEAR_LINE), [gone], oracle)
    assert not enters_lane(res) and res.unplaced_objects == ("car",)


@pytest.mark.parametrize(
    "field,val",
    [("v", "8"), ("length", "4.5"), ("x", np.array([-25.0])), ("v", 1 + 0j), ("v", True),
     ("timestamp", None), ("sigma_pos", "0.5")],
)  # fmt: skip
def test_wrong_types_in_an_object_are_corrupt_fields(field, val):
    car = on_target(S_MERGE - 25.0)
    res = plan(ego_at(NEAR_LINE), [ObjectState(**{**car.__dict__, field: val})])
    assert not enters_lane(res)
    assert "car" in res.corrupt_objects + res.unplaced_objects


@pytest.mark.parametrize(
    "change",
    [dict(t_now="0"), dict(p_rel="1"), dict(p_rel=None), dict(external_timestamp="0"),
     dict(objects=(None,)), dict(ego=None)],
)  # fmt: skip
def test_wrong_types_in_the_input_raise_nothing_but_invalid_input(change):
    base = dict(ego=ego_at(NEAR_LINE), objects=(on_target(S_MERGE - 25.0),), p_rel=1.0,
                t_now=0.0, external_timestamp=0.0)  # fmt: skip
    inp = PlanningInput(**{**base, **change})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            res = P.plan(inp)
    except InvalidPlanningInput:
        assert "t_now" in change or "ego" in change
        return
    assert not enters_lane(res)


def test_envelope_of_an_unbounded_region_with_unknown_sigma_and_nan():
    """[a, ∞) with σ = ∞ has mass ½ (it was NaN); a NaN σ counts as ∞; a NaN end as no evidence
    of a free lane (mass 1)."""
    one = np.array([1.0])
    assert envelope_mass(one, np.array([np.inf]), np.zeros(1), np.inf)[0] == pytest.approx(0.5)
    assert envelope_mass(one, 5 * one, np.zeros(1), np.nan)[0] == pytest.approx(
        envelope_mass(one, 5 * one, np.zeros(1), np.inf)[0]
    )
    assert envelope_mass(np.array([np.nan]), 5 * one, np.zeros(1), 1.0)[0] == 1.0
