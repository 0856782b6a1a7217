"""p_rel (eq. 6): the Beta opinion against numerical integration, and the evidence rules on
hand-built object lists at the junction (consistent lists, ghosts, offsets, missed objects,
stale messages, no view), then in the closed loop with a faulty or dead MEC."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import beta as beta_fn

from cavplan.config import PlannerConfig
from cavplan.environment.objects import ObjectState
from cavplan.environment.reliability import (
    ReliabilityEstimator,
    ReliabilityParams,
    p_rel_from_evidence,
)
from cavplan.road.junction import load_builtin

J = load_builtin("occluded_yield_junction")
P = ReliabilityParams()
P_MIN = PlannerConfig().risk.p_rel_min
EGO_AT_STOP = J.ego_route.point_at(np.array([J.s_stop]))[0]  # sees the main road both ways
EGO_FAR = J.ego_route.point_at(np.array([20.0]))[0]  # far down the minor road: sees nothing


def _car(oid: str, x: float, t: float, source: str = "external", v: float = 8.0) -> ObjectState:
    return ObjectState(oid, x, -1.75, 0.0, v, source, t, sigma_pos=0.4)


def _run(est, cycles, ego_xy, ego_fn, ext_fn, t0=0.0, stamp_lag=0.02):
    out = []
    for k in range(cycles):
        t = t0 + 0.1 * k
        out.append(est.update(t, ego_xy, ego_fn(t), ext_fn(t), t - stamp_lag))
    return np.array(out)


@pytest.mark.parametrize("r,s", [(50, 1), (50, 5), (0, 0), (12.3, 0.7), (80, 20)])
def test_p_rel_is_the_beta_tail_integral(r, s):
    """1 − I_ϑ(α, β) against ∫_ϑ^1 Beta(x; α, β) dx by quadrature; the examples of
    docs/design.md §5."""
    a, b = r + P.base_rate * P.prior_weight, s + (1 - P.base_rate) * P.prior_weight
    tail, _ = quad(lambda x: x ** (a - 1) * (1 - x) ** (b - 1) / beta_fn(a, b), P.threshold, 1)
    assert float(p_rel_from_evidence(r, s)) == pytest.approx(tail, rel=1e-7, abs=1e-12)
    if (r, s) == (50, 1):
        assert float(p_rel_from_evidence(r, s)) == pytest.approx(0.972, abs=1e-3)
    if (r, s) == (50, 5):
        assert float(p_rel_from_evidence(r, s)) == pytest.approx(0.494, abs=1e-3)


def test_consistent_lists_keep_trust_and_free_space_counts():
    """Both lists see the same car (0.5 m apart) or agree that the road is empty: p_rel stays
    above p_rel_min for 30 s, and the evidence is positive in every cycle."""
    est = ReliabilityEstimator(J)
    p = _run(est, 300, EGO_AT_STOP,
             lambda t: (_car("ego1", -30.0 + 8 * (t % 5), t, "ego"),),
             lambda t: (_car("mec1", -30.5 + 8 * (t % 5), t),))  # fmt: skip
    assert p.min() >= P_MIN
    assert est.last.matched == 1 and est.last.negative == 0.0
    est2 = ReliabilityEstimator(J)
    p2 = _run(est2, 300, EGO_AT_STOP, lambda t: (), lambda t: ())
    assert p2.min() >= P_MIN and est2.last.free_space


@pytest.mark.parametrize("fault", ["ghost", "offset", "missed"])
def test_a_discrepancy_in_the_mutual_view_drops_p_rel_below_the_threshold(fault):
    """A ghost (L_ext only), an offset position (4 m) or a missed object (L_ego only) in the
    mutual field of view: p_rel falls below p_rel_min within confirm_cycles + 1 cycles and
    recovers only after many cycles of consistent evidence."""
    est = ReliabilityEstimator(J)
    ego = {
        "ghost": lambda t: (),
        "offset": lambda t: (_car("ego1", -20.0, t, "ego", 0.0),),
        "missed": lambda t: (_car("ego1", -20.0, t, "ego", 0.0),),
    }[fault]
    ext = {
        "ghost": lambda t: (_car("mec9", -20.0, t, v=0.0),),
        "offset": lambda t: (_car("mec1", -16.0, t, v=0.0),),
        "missed": lambda t: (),
    }[fault]
    assert _run(est, 20, EGO_AT_STOP, lambda t: (), lambda t: ())[-1] >= P_MIN
    p = _run(est, P.confirm_cycles + 1, EGO_AT_STOP, ego, ext, t0=2.0)
    assert p[-1] < P_MIN, p
    count = {"ghost": est.last.ghosts, "offset": est.last.offset, "missed": est.last.missed}
    assert count[fault] == 1
    # back to consistent lists: trust returns, but not at once
    back = _run(est, 400, EGO_AT_STOP, lambda t: (), lambda t: (), t0=3.0)
    assert back[:20].max() < P_MIN
    assert back[-1] >= P_MIN


def test_a_silent_source_loses_trust_and_no_view_keeps_the_opinion():
    """Messages stop (the newest gets older than max_age): p_rel falls below p_rel_min within
    a few cycles. Far from the junction (no mutual view) and with fresh, empty messages the
    opinion does not change at all."""
    est = ReliabilityEstimator(J)
    p0 = est.p_rel
    far = _run(est, 100, EGO_FAR, lambda t: (), lambda t: (_car("mec1", -60.0, t),))
    assert np.all(far == p0)  # the car at x = -60 is hidden from the minor road: no evidence
    t = 10.0
    ps = [est.update(t + 0.1 * k, EGO_AT_STOP, (), (), 9.95) for k in range(26)]
    assert min(ps[:20]) >= P_MIN  # still fresh (age ≤ max_age = 2 s)
    assert ps[-1] < P_MIN and est.last.stale


def test_implausible_external_objects_are_negative_evidence():
    est = ReliabilityEstimator(J)
    bad = (
        ObjectState("mec1", -20.0, -1.75, 0.0, 60.0, "external", 0.0),  # 60 m/s
        ObjectState("mec2", -30.0, 40.0, 0.0, 5.0, "external", 0.0),  # off every lane
        ObjectState("mec3", float("nan"), -1.75, 0.0, 5.0, "external", 0.0),
        ObjectState("mec4", -25.0, -1.75, 0.0, 5.0, "external", 0.0, coast=float("nan")),
    )
    est.update(0.0, EGO_AT_STOP, (), bad, 0.0)
    assert est.last.implausible == 4
    assert est.last.negative == pytest.approx(4 * P.w_implausible)
    assert est.p_rel < P_MIN


def test_split_tracks_and_partly_hidden_objects_are_not_evidence_against_the_source():
    """Two ego tracks of one car (a split track) next to one external object, and an external
    car whose rear end is still behind the house, are not counted as misses."""
    est = ReliabilityEstimator(J)
    p = _run(est, 50, EGO_AT_STOP,
             lambda t: (_car("ego1", -20.0, t, "ego", 0.0), _car("ego2", -19.6, t, "ego", 0.0)),
             lambda t: (_car("mec1", -20.2, t, v=0.0),))  # fmt: skip
    assert p.min() >= P_MIN and est.last.missed == 0
    # from s = 140 m the ego sees the main road from x = -18.5 m on: a car centred at -17 m
    # (its rear at -19.25 m hidden) is not a ghost; centred at -10 m (all of it seen) it is
    ego_xy = J.ego_route.point_at(np.array([140.0]))[0]
    for x, ghost in ((-17.0, False), (-10.0, True)):
        est = ReliabilityEstimator(J)
        _run(est, P.confirm_cycles, ego_xy, lambda t: (), lambda t, x=x: (_car("m", x, t, v=0),))
        assert (est.last.ghosts == 1) == ghost, x


def test_a_car_entering_the_mec_fov_is_a_miss_only_once_the_mec_could_have_published_it():
    """An oncoming car (opposite lane, 8 m/s) enters the infrastructure FOV at its east edge
    x = 10 m; L_ext (stamped 0.02 s before each cycle) never has it. Traced back by
    0.02 + ext_init_time = 0.32 s it is inside from x < 10 − 8·0.32 = 7.44 m on, i.e. from the
    cycle at t = 0.6 s (x = 7.2 m); the miss is counted at the confirm_cycles-th such cycle,
    t = 0.8 s, and not before (the FOV test alone would count it at t = 0.5 s)."""
    x_east = float(J.infra_fov.bounds[2])
    assert x_east == pytest.approx(10.0)
    y = float(J.opposite_lane.centre.xy[0, 1])

    def ego(t):
        return (ObjectState("ego1", 12.0 - 8.0 * t, y, np.pi, 8.0, "ego", t, sigma_pos=0.3),)

    est = ReliabilityEstimator(J)
    missed = []
    for k in range(12):
        t = 0.1 * k
        est.update(t, EGO_AT_STOP, ego(t), (), t - 0.02)
        missed.append(est.last.missed)
    first_inside = int(np.ceil((12.0 - (x_east - 8.0 * (0.02 + P.ext_init_time))) / 0.8))
    assert first_inside == 6
    k_count = first_inside + P.confirm_cycles - 1
    assert missed[:k_count] == [0] * k_count
    assert missed[k_count] == 1


def test_a_coasting_ego_track_is_no_evidence_that_the_mec_missed_a_car():
    """The ego's track of a car that turned off coasts on (no measurement for 0.5 s, more than
    ext_init_time) while L_ext, rightly, lacks it: no miss. The same track measured now is a
    miss after confirm_cycles cycles."""
    for coast, miss in ((0.5, 0), (0.0, 1)):
        est = ReliabilityEstimator(J)
        _run(est, P.confirm_cycles, EGO_AT_STOP,
             lambda t, c=coast: (replace(_car("ego1", -20.0, t, "ego", 3.0), coast=c),),
             lambda t: ())  # fmt: skip
        assert est.last.missed == miss, coast


def test_cars_going_opposite_ways_are_not_paired_into_an_offset():
    """L_ego has an oncoming car on the opposite lane, L_ext a car 4 m away on the target lane
    going the other way (and nothing else): within the association gate, but not one car, so
    no offset. The same two with equal headings are an offset at once."""
    y_opp = float(J.opposite_lane.centre.xy[0, 1])
    for yaw_ego, offset in ((np.pi, 0), (0.0, 1)):
        est = ReliabilityEstimator(J)
        ego = (ObjectState("ego1", -10.0, y_opp, yaw_ego, 0.0, "ego", 0.0, sigma_pos=0.3),)
        est.update(0.0, EGO_AT_STOP, ego, (_car("mec1", -8.0, 0.0, v=0.0),), 0.0)
        assert np.hypot(2.0, y_opp + 1.75) < P.assoc_gate
        assert est.last.offset == offset, yaw_ego


@pytest.mark.parametrize(
    "index,cause",
    [(111, "entering the FOV"), (157, "MEC coasting a car that turned off"),
     (292, "ego coasting a car that turned off"), (525, "oncoming car paired across lanes")],
)  # fmt: skip
def test_fault_free_campaign_episodes_keep_trust_in_the_mec(index, cause):
    """Campaign episodes (seed 0) without a fault in which p_rel used to crash below p_rel_min
    (to 0.48, 0.00, 0.00 and 0.33) on false evidence: now it never falls below p_rel_min, and
    the CAV merges without a collision."""
    from cavplan.studies.campaign import run_job

    row = run_job((0, index, "full"))
    assert row["fault"] == "none"
    assert row["p_rel_min"] >= P_MIN, cause
    assert row["outcome"] == "merged" and not row["collision"]


def test_on_a_two_lane_road_a_car_on_the_other_lane_is_compared_along_the_road():
    """A two-lane road (junction_checks.two_lane_junction): an L_ext car on the other lane of
    the target lane's direction is plausible (the MEC tracks that lane), and the same car put
    on the target lane by the ego (its detection mid lane change, 3.5 m to the side) is no
    offset — positions there are compared along the road — but no match either (it earns no
    trust: a lasting one is an offset, see the next test)."""
    from junction_checks import two_lane_junction

    jm = two_lane_junction()
    par, tl = jm.parallel_lanes[0].centre, jm.target_lane.centre
    ego_xy = jm.ego_route.point_at(np.array([jm.s_stop]))[0]

    def at(centre, s, oid, source):
        x, y = centre.point_at(np.array([s]))[0]
        return ObjectState(oid, float(x), float(y), 0.0, 8.0, source, 0.0, sigma_pos=0.4)

    s_t = jm.s_exit + jm.target_offset - 40.0
    s_p = float(par.to_frenet(tl.point_at(np.array([s_t])))[0][0])
    est = ReliabilityEstimator(jm)
    est.update(0.0, ego_xy, (at(tl, s_t, "ego1", "ego"),), (at(par, s_p, "mec1", "external"),),
               0.0)  # fmt: skip
    assert est.last.implausible == 0 and est.last.offset == 0
    assert est.last.negative == 0.0 and est.last.matched == 0


def test_on_a_two_lane_road_a_lasting_lane_offset_is_a_discrepancy():
    """A MEC that puts the target lane's car on the other lane of its direction (an offset
    fault of one lane width) is no match: compared along the road the two agree, but a lane
    change puts a vehicle on either lane only for a moment (``lane_change_time``), so the
    pair earns no trust meanwhile and counts as an offset once it lasts longer."""
    from junction_checks import two_lane_junction

    jm = two_lane_junction()
    par, tl = jm.parallel_lanes[0].centre, jm.target_lane.centre
    ego_xy = jm.ego_route.point_at(np.array([jm.s_stop]))[0]

    def at(centre, s, oid, source, t):
        x, y = centre.point_at(np.array([s]))[0]
        return ObjectState(oid, float(x), float(y), 0.0, 0.0, source, t, sigma_pos=0.4)

    s_t = jm.s_exit + jm.target_offset - 40.0
    s_p = float(par.to_frenet(tl.point_at(np.array([s_t])))[0][0])
    est = ReliabilityEstimator(jm)
    p0 = est.p_rel
    first = None
    for k in range(60):  # 6 s at 10 Hz
        t = 0.1 * k
        est.update(t, ego_xy, (at(tl, s_t, "ego1", "ego", t),),
                   (at(par, s_p, "mec1", "external", t),), t)  # fmt: skip
        assert est.last.matched == 0 and est.last.positive == 0.0
        if first is None:
            first = est.last
    assert first.offset == 0 and first.negative == 0.0  # a lane change's moment: tolerated
    assert est.last.offset == 1  # lasting: an offset
    assert est.p_rel < p0 and est.p_rel < 0.5
