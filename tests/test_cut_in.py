"""Vehicles on the other lanes of the target lane's direction (cavplan.environment.cut_in, its
use in cavplan.environment.relevance and cavplan.sim.sensing).

Truths: the geometry against hand-computed offsets on straight lanes; the rule's monotonicity
(closer to the target lane or faster toward it never makes a vehicle less relevant); a plan on
a two-lane priority road against the same plan without the vehicle (a rational one keeping its
lane) and against the same vehicle on the target lane (one predicted to enter).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavplan.config import PlannerConfig
from cavplan.environment.cut_in import (
    CutInGeometry,
    cut_in_detections,
    cut_in_geometry,
    entering,
    join_s,
)
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.environment.relevance import extract_relevant_objects
from cavplan.planning.planner import Planner
from cavplan.road.junction import _make_lane
from junction_checks import W, straight_path, two_lane_junction

J = two_lane_junction()
PLANNER = Planner(J, PlannerConfig())
S_MERGE = J.s_exit + J.target_offset  # the merge point on the target lane [m]
TL, PL = J.target_lane, J.parallel_lanes[0]


def test_the_junction_has_its_lanes_where_built():
    """Parallel lane 3.5 m left of the target lane, the mirrored opposite lane beyond it."""
    (_, d_par), (_, d_opp) = (TL.centre.to_frenet(ln.centre.point_at(np.array([100.0])))
                              for ln in (PL, J.opposite_lane))  # fmt: skip
    assert d_par[0] == pytest.approx(W, abs=0.01)
    assert d_opp[0] == pytest.approx(2 * W, abs=0.01)
    assert PL.name == "parallel1"


def test_geometry_is_the_hand_computed_one():
    """Target lane y = 0, own lane y = 3.5 (both eastbound, 3.5 m wide); a 1.8 m wide car at
    y = 2.8 heading −0.1 rad at 10 m/s: 0.7 m toward the target lane, its near side
    2.8 − 0.9 − 1.75 = 0.15 m from the target lane's edge, 10 sin 0.1 m/s toward it."""
    tl, own = (
        _make_lane(straight_path(0.0), W, "target"),
        _make_lane(straight_path(W), W, "parallel1"),
    )
    g = cut_in_geometry(tl, own, np.array([[10.0, 2.8]]), np.array([-0.1]), np.array([10.0]),
                        np.array([1.8]))  # fmt: skip
    assert g.toward[0] == pytest.approx(0.7, abs=1e-6)
    assert g.gap[0] == pytest.approx(0.15, abs=1e-6)
    assert g.v_lat[0] == pytest.approx(10 * np.sin(0.1), abs=1e-9)
    assert g.s_target[0] == pytest.approx(260.0, abs=1e-6)
    # mirrored: the own lane on the right of the target lane
    right = _make_lane(straight_path(-W), W, "parallel1")
    m = cut_in_geometry(tl, right, np.array([[10.0, -2.8]]), np.array([0.1]), np.array([10.0]),
                        np.array([1.8]))  # fmt: skip
    assert (m.toward[0], m.gap[0], m.v_lat[0]) == pytest.approx((g.toward[0], g.gap[0],
                                                                 g.v_lat[0]))  # fmt: skip


@pytest.mark.parametrize(
    ("toward", "gap", "v_lat", "expected"),
    [
        (0.0, 0.85, 0.0, False),  # centred on its lane
        (0.5, 0.35, 0.0, False),  # drifting, within cut_in_offset
        (0.7, 0.15, 0.0, True),  # past cut_in_offset
        (0.1, -0.1, 0.0, True),  # its box reaches into the target lane (a narrow road)
        (0.0, 0.85, 0.3, True),  # 0.85 m at 0.3 m/s: 2.8 s ≤ 3 s
        (0.0, 0.85, 0.25, False),  # 3.4 s
        (0.0, 0.85, -1.0, False),  # moving away
    ],
)
def test_entering_rule_cases(toward, gap, v_lat, expected):
    g = CutInGeometry(*(np.array([q]) for q in (0.0, 0.0, toward, gap, v_lat, 0.0)))
    assert bool(entering(g, 0.6, 3.0)[0]) is expected


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-2.0, 2.0), st.floats(-1.0, 3.0), st.floats(-3.0, 3.0),
    st.floats(0.0, 2.0), st.floats(0.0, 2.0), st.floats(0.0, 2.0),
)  # fmt: skip
def test_closer_or_faster_toward_the_target_lane_is_never_less_relevant(
    toward, gap, v_lat, more_toward, less_gap, more_v
):
    a = CutInGeometry(*(np.array([q]) for q in (0.0, 0.0, toward, gap, v_lat, 0.0)))
    b = CutInGeometry(*(np.array([q]) for q in (0.0, 0.0, toward + more_toward, gap - less_gap,
                                                v_lat + more_v, 0.0)))  # fmt: skip
    assert not (entering(a, 0.6, 3.0)[0] and not entering(b, 0.6, 3.0)[0])
    assert not (entering(a, 0.6)[0] and not entering(b, 0.6)[0])


def test_a_detection_leaving_its_lane_toward_the_target_lane_is_on_the_target_lane():
    lanes = (TL, J.opposite_lane, J.ego_lane, PL)
    xy = np.array([[-30.0, W], [-30.0, W - 0.5], [-30.0, W - 0.7], [-30.0, W + 0.7]])
    yaw = np.zeros(4)
    from cavplan.environment.lanes import assign_lanes

    idx, s, cos = assign_lanes(lanes, xy, yaw)
    assert list(idx) == [3, 3, 3, 3]
    idx, s, cos = cut_in_detections(lanes, idx, s, cos, xy, yaw, np.full(4, 1.8), 0.6)
    assert list(idx) == [3, 3, 0, 3]  # only the one 0.7 m toward the target lane moved
    assert s[2] == pytest.approx(float(TL.centre.to_frenet(xy[2:3])[0][0]))


def _ego(s0: float = J.s_stop - 10.0, v: float = 5.0) -> EgoState:
    x, y = J.ego_route.point_at(np.array([s0]))[0]
    return EgoState(float(x), float(y), float(J.ego_route.heading_at(np.array([s0]))[0]), v,
                    0.0, 0.0)  # fmt: skip


def _car(lane, s: float, d: float = 0.0, dyaw: float = 0.0, **kw) -> ObjectState:
    x, y = lane.centre.from_frenet(np.array([s]), np.array([d]))[0]
    yaw = float(lane.centre.heading_at(np.array([s]))[0]) + dyaw
    return ObjectState("car", float(x), float(y), yaw, J.v_sl, "ego", 0.0, **kw)


def _plan(objs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return PLANNER.plan(PlanningInput(_ego(), tuple(objs), 1.0, 0.0, 0.0))


def _enters(res) -> bool:
    return res.t_pga is not None or float(np.max(res.s)) > PLANNER.s_hold_ref


def _reasons(objs) -> dict:
    t = np.arange(0.0, 10.01, 0.1)
    rel = extract_relevant_objects(J, J.s_stop - 10.0, PlanningInput(_ego(), tuple(objs), 1.0,
                                   0.0, 0.0), t, PlannerConfig())  # fmt: skip
    return rel.dropped


S_PAR = float(PL.centre.to_frenet(TL.centre.point_at(np.array([S_MERGE - 25.0])))[0][0])


def test_a_car_keeping_the_other_lane_does_not_stop_the_cav_one_cutting_in_does():
    """The reference: a car 25 m before the merge point on the target lane stops the CAV; the
    same car on the other lane is a rational driver keeping its lane (dropped, the plan is the
    empty road's); drifting 0.8 m toward the target lane, heading 0.15 rad toward it, or with
    a corrupt σ it is predicted to enter and stops the CAV."""
    assert not _enters(_plan([_car(TL, S_MERGE - 25.0)]))
    empty = _plan([])
    assert _enters(empty)
    keeps = _plan([_car(PL, S_PAR)])
    assert _reasons([_car(PL, S_PAR)]) == {"other_lane": ["car"]}
    np.testing.assert_allclose(keeps.s, empty.s)
    for cut in (_car(PL, S_PAR, d=-0.8), _car(PL, S_PAR, dyaw=-0.15),
                _car(PL, S_PAR, sigma_pos=float("nan"))):  # fmt: skip
        assert "other_lane" not in _reasons([cut])
        assert not _enters(_plan([cut]))


def test_a_car_on_the_other_lane_heading_the_wrong_way_is_dropped_as_such():
    assert _reasons([_car(PL, S_PAR, dyaw=np.pi)]) == {"wrong_direction": ["car"]}


def test_a_car_on_a_lane_that_joins_the_target_lane_ahead_is_predicted_to_enter():
    """The other lane ends in the target lane 30–80 m past the merge point (a lane drop: its
    centre moves from y = 3.5 m to 0): a car centred on it 25 m before the merge point, not
    drifting, must still change — it stops the CAV like a car on the target lane; on the
    straight two-lane road the same car does not (the first test above)."""
    x = np.linspace(-250.0, 150.0, 801)
    y = np.interp(x, [-250.0, 50.0, 100.0, 150.0], [W, W, 0.0, 0.0])
    jd = two_lane_junction(parallel_xy=np.column_stack([x, y]))
    lane = jd.parallel_lanes[0]
    assert np.isfinite(join_s(jd.target_lane, lane))
    planner = Planner(jd, PlannerConfig())
    s_merge = jd.s_exit + jd.target_offset
    s_par = float(lane.centre.to_frenet(jd.target_lane.centre.point_at([s_merge - 25.0]))[0][0])
    car = _car(lane, s_par)
    ego = EgoState(*_ego_pose(jd), 5.0, 0.0, 0.0)
    t = np.arange(0.0, 10.01, 0.1)
    rel = extract_relevant_objects(jd, jd.s_stop - 10.0, PlanningInput(ego, (car,), 1.0, 0.0,
                                   0.0), t, PlannerConfig())  # fmt: skip
    assert "other_lane" not in rel.dropped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = planner.plan(PlanningInput(ego, (car,), 1.0, 0.0, 0.0))
    assert res.t_pga is None and float(np.max(res.s)) <= planner.s_hold_ref


def _ego_pose(j, s0=None):
    s0 = j.s_stop - 10.0 if s0 is None else s0
    x, y = j.ego_route.point_at(np.array([s0]))[0]
    return float(x), float(y), float(j.ego_route.heading_at(np.array([s0]))[0])
