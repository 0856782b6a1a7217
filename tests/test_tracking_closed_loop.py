"""The lateral NMPC in the closed loop: robustness to initial offsets and actuator lag."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import parse_scenario


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(load_builtin("occluded_yield_junction"), PlannerConfig())


@pytest.mark.parametrize(
    "spec",
    [
        "no_traffic:ego_d0=0.3,ego_dpsi0=0.0873",
        "no_traffic:ego_d0=-0.3,ego_dpsi0=-0.0873",
        "no_traffic:ego_d0=0.3,ego_dpsi0=-0.0873",
        "no_traffic:ego_d0=-0.3,ego_dpsi0=0.0873,steer_lag=0.2",
        "gap:steer_lag=0.2",
    ],
)
def test_recovers_from_offsets_and_lag(planner, spec):
    """Starting 0.3 m off the centre line with 5° heading error (and/or a steering actuator
    twice as slow as the controller assumes), the CAV stays on its lane, returns to the
    centre line within 5 s and merges; |a⊥| stays within 1.45 m/s² + 0.05."""
    ep = run_episode(parse_scenario(spec), 0, planner, record_frames=False)
    m = episode_metrics(ep, planner)
    assert m["outcome"] == "merged"
    assert m["min_d_lane"] > 0.1, m
    assert m["max_lat_acc"] <= 1.45 + 0.05
    later = (ep.t > 5.0) & (ep.s < 115.0)  # before the S-curve, after the transient
    assert np.max(np.abs(ep.d[later])) < 0.05
    assert m["nmpc_fallbacks"] <= 0.02 * len(ep.control)


def test_baseline_controller_stays_selectable(planner):
    ep = run_episode(parse_scenario("no_traffic:controller=baseline"), 0, planner,
                     record_frames=False)  # fmt: skip
    m = episode_metrics(ep, planner)
    assert m["outcome"] == "merged" and m["controller"] == "baseline"
    assert ep.control == [] and m["nmpc_p50_ms"] is None


def test_nmpc_tracks_the_plan_closer_than_the_baseline_in_the_s_curve(planner):
    """Both controllers on the same free merge: the NMPC's lateral error in the S-curve is at
    most the baseline's (it previews the curvature over 3 s)."""
    err = {}
    for ctrl in ("nmpc", "baseline"):
        ep = run_episode(parse_scenario(f"no_traffic:controller={ctrl}"), 0, planner,
                         record_frames=False)  # fmt: skip
        curve = (ep.s > 118.0) & (ep.s < 158.0)
        err[ctrl] = float(np.max(np.abs(ep.d[curve])))
    assert err["nmpc"] <= err["baseline"], err


def _moelln_start(problem: int):
    """The shipped derived Moelln scenario's planning problem ``problem`` with its old start
    (junction_checks.moelln_bend_start: the CAV at 8 m/s, wheels straight, where its route
    already bends), its Scenario cut to the first 6 s (the start's transient), and a planner
    on its junction."""
    pytest.importorskip("commonroad")
    from cavplan.sim.commonroad_traffic import case_scenario
    from junction_checks import moelln_bend_start

    case = moelln_bend_start(problem)
    return case, case_scenario(case).model_copy(update={"duration": 6.0}), Planner(case.junction)


def test_a_start_in_a_17_m_bend_at_8_m_s_keeps_the_lane():
    """Moelln problem 1 starts at 8 m/s inside a bend of radius ≈ 17 m (eq. 2: 5.0 m/s), where
    holding the path takes a⊥ ≈ 3.8 m/s². The plan sheds the excess within t_grace and the NMPC
    may hold the path meanwhile: the box stays on its lane (it left it by 0.52 m while the
    NMPC held a⊥ ≤ 1.45 m/s² and braked at −5.6 m/s²)."""
    from cavplan.metrics.episode import lane_margin

    case, scn, planner = _moelln_start(1)
    assert scn.ego_v0 == pytest.approx(8.0)
    assert 1.0 / abs(float(case.junction.ego_route.kappa_at([scn.ego_s0])[0])) < 18.0
    ep = run_episode(scn, 0, planner, record_frames=False)
    assert float(np.min(lane_margin(ep, planner))) > 0.3


def test_a_start_at_8_m_s_into_a_7_m_bend_leaves_the_lane_by_what_the_steering_rate_forces():
    """Moelln problem 3 starts at 8 m/s at the entry of a bend of radius ≈ 7 m (lanelet 54739),
    wheels straight. Independent bound: steering into the bend at the rate limit towards
    δ_max while braking at the vehicle's a_min (the most the car can turn in the first second)
    still takes the box over 1 m out of the lane; the closed loop stays within 0.7 m of that
    (it was 4.5 m out while the NMPC held a⊥ ≤ 1.45 m/s²)."""
    from cavplan.config import PlannerConfig
    from cavplan.metrics.episode import lane_margin
    from cavplan.metrics.lane_keeping import d_lane
    from cavplan.vehicle.model import VehicleModel, step

    case, scn, planner = _moelln_start(3)
    j, car, model = case.junction, PlannerConfig().vehicle, VehicleModel()
    route = j.ego_route
    assert 1.0 / abs(float(route.kappa_at([scn.ego_s0 + 2.0])[0])) < 8.0
    xy = route.point_at([scn.ego_s0])[0]
    x = np.array([*xy, float(route.heading_at([scn.ego_s0])[0]), scn.ego_v0, 0.0, 0.0])
    turn = np.sign(float(route.kappa_at([scn.ego_s0 + 2.0])[0])) * model.delta_max
    best = np.inf
    for _ in range(150):  # 1.5 s
        x = step(x, np.array([turn, model.a_min]), 0.01, model)
        margin = d_lane(x[0], x[1], x[2], j.ego_lane.left, j.ego_lane.right, car.length, car.width)
        best = min(best, float(margin))
    assert best < -1.0
    ep = run_episode(scn, 0, planner, record_frames=False)
    assert float(np.min(lane_margin(ep, planner))) > best - 0.7
