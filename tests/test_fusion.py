"""Parallel use of L_ego and L_ext against the covariance-intersection baseline, and the
rational-driver rule with its exception for road users clearly violating the rules."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cavplan.config import EnvironmentParams, PlannerConfig
from cavplan.environment.fusion import covariance_intersection, fuse_pair
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.environment.relevance import extract_relevant_objects
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import parse_scenario

J = load_builtin("occluded_yield_junction")
GRID = np.arange(0.0, 10.01, 0.1)


def _random_spd(rng, n=3):
    a = rng.normal(size=(n, n))
    return a @ a.T + 0.1 * np.eye(n)


def test_ci_minimises_the_trace_and_is_consistent():
    """ω from the bounded search is within 1e-4 of the best of a fine grid (independent
    brute force); P⁻¹ is the convex combination; P is no larger than either input in trace;
    and the fused covariance bounds the error of every correlated pair: for joint errors with
    any cross-covariance the CI bound P − E[(x − x̂)(x − x̂)ᵀ] is PSD (Monte Carlo, 6 cases)."""
    rng = np.random.default_rng(0)
    for _ in range(6):
        Pa, Pb = _random_spd(rng), _random_spd(rng)
        xa, xb = rng.normal(size=3), rng.normal(size=3)
        x, P, w = covariance_intersection(xa, Pa, xb, Pb)
        grid = np.linspace(0, 1, 20001)
        tr = [np.trace(np.linalg.inv(g * np.linalg.inv(Pa) + (1 - g) * np.linalg.inv(Pb)))
              for g in grid]  # fmt: skip
        assert np.trace(P) <= min(tr) + 1e-4
        assert np.trace(P) <= min(np.trace(Pa), np.trace(Pb)) + 1e-9
        Ia, Ib = np.linalg.inv(Pa), np.linalg.inv(Pb)
        np.testing.assert_allclose(np.linalg.inv(P), w * Ia + (1 - w) * Ib, rtol=1e-9)
        np.testing.assert_allclose(x, P @ (w * Ia @ xa + (1 - w) * Ib @ xb), rtol=1e-9)
        # consistency under an unknown correlation: the errors of a and b share a component
        La, Lb = np.linalg.cholesky(0.5 * Pa), np.linalg.cholesky(0.5 * Pb)
        z_common = rng.normal(size=(200_000, 3))
        ea = z_common @ La.T + rng.normal(size=(200_000, 3)) @ La.T
        eb = z_common @ Lb.T + rng.normal(size=(200_000, 3)) @ Lb.T  # correlated with ea
        e = (w * Ia @ ea.T + (1 - w) * Ib @ eb.T).T @ P.T
        emp = e.T @ e / e.shape[0]
        assert np.linalg.eigvalsh(P - emp).min() > -0.02 * np.trace(P)


def test_fuse_pair_lies_between_and_an_uninformative_track_changes_nothing():
    a = ObjectState("ego1", -30.0, -1.75, 0.0, 8.0, "ego", 1.0, sigma_pos=0.5, sigma_v=0.5)
    b = ObjectState("mec1", -29.0, -1.75, 0.0, 9.0, "external", 1.0, sigma_pos=0.5, sigma_v=0.5)
    f = fuse_pair(a, b, 1.0)
    assert -30.0 < f.x < -29.0 and 8.0 < f.v < 9.0 and f.timestamp == 1.0
    vague = ObjectState("mec2", -20.0, -1.75, 0.0, 2.0, "external", 1.0, sigma_pos=1e3,
                        sigma_v=1e3)  # fmt: skip
    g = fuse_pair(a, vague, 1.0)
    assert g.x == pytest.approx(a.x, abs=1e-3) and g.v == pytest.approx(a.v, abs=1e-3)
    assert g.sigma_pos == pytest.approx(a.sigma_pos, rel=1e-3)


def _inp(objs, t=0.0):
    ego_xy = J.ego_route.point_at(np.array([140.0]))[0]
    yaw = float(J.ego_route.heading_at(np.array([140.0]))[0])
    return PlanningInput(EgoState(float(ego_xy[0]), float(ego_xy[1]), yaw, 4.0, 0.0, t),
                         tuple(objs), 0.99, t, t)  # fmt: skip


def test_t2t_ci_fuses_a_redundant_pair_that_parallel_use_keeps_as_one_stretch():
    """Parallel use: the pair is one object wherever either estimate puts it — front at the
    foremost mean, extent back to the rearmost (0.8 m at t = 0, then 0.4 m/s apart), the larger
    σ, the faster speed for s⁻ and the slower for s⁺. t2t_ci: one fused estimate between them."""
    ego = ObjectState("ego1", -30.0, -1.75, 0.0, 8.0, "ego", 0.0, sigma_pos=0.6, sigma_v=0.6)
    ext = ObjectState("mec1", -29.2, -1.75, 0.0, 8.4, "external", 0.0, sigma_pos=0.3,
                      sigma_v=0.3)  # fmt: skip
    par = extract_relevant_objects(J, 140.0, _inp([ego, ext]), GRID, PlannerConfig())
    assert par.risk_objects.ids[:1] == ("ego1",) and par.dropped["duplicate"] == ["mec1"]
    ro = par.risk_objects
    np.testing.assert_allclose(ro.extent[0, :20], 0.8 + 0.4 * GRID[:20], atol=1e-9)
    np.testing.assert_allclose(ro.v[0, :20], 8.4)
    np.testing.assert_allclose(ro.v_slow[0, :20], 8.0)
    alone = extract_relevant_objects(J, 140.0, _inp([ego]), GRID, PlannerConfig()).risk_objects
    np.testing.assert_allclose(ro.sigma[0], alone.sigma[0])  # the ego's is the larger σ
    cfg = PlannerConfig(environment=EnvironmentParams(fusion="t2t_ci"))
    ci = extract_relevant_objects(J, 140.0, _inp([ego, ext]), GRID, cfg)
    assert ci.risk_objects.ids[:1] == ("ego1+mec1",)
    assert sorted(ci.dropped["fused"]) == ["ego1", "mec1"]
    # the fused estimate starts between the two and no less certain than the better one
    mu0 = ci.risk_objects.mu[0, 0] + J.target_offset
    s_e = J.target_lane.centre.pose_to_frenet(np.array([[-30.0, -1.75]]), np.array([0.0]))[0][0]
    s_x = J.target_lane.centre.pose_to_frenet(np.array([[-29.2, -1.75]]), np.array([0.0]))[0][0]
    assert s_e - 1e-6 <= mu0 <= s_x + 1e-6
    assert ci.risk_objects.sigma[0, 0] <= par.risk_objects.sigma[0, 0] + 1e-9


def test_t2t_ci_baseline_runs_in_the_closed_loop():
    cfg = PlannerConfig(environment=EnvironmentParams(fusion="t2t_ci"))
    planner = Planner(J, cfg)
    ep = run_episode(parse_scenario("gap:duration=30"), 0, planner, record_frames=False)
    assert ep.outcome == "merged" and not ep.collision


def test_rational_driver_rule_and_its_exception_for_a_rule_violator():
    """On the opposite lane a car driving its lane's way is ignored (rational driver); one
    driving the target lane's way there (overtaking, wrong way) enters the risk model."""
    legal = ObjectState("mec1", -25.0, 1.75, np.pi, 8.0, "external", 0.0)
    wrong = ObjectState("mec2", -25.0, 1.75, 0.0, 12.0, "external", 0.0)
    rel = extract_relevant_objects(J, 140.0, _inp([legal, wrong]), GRID, PlannerConfig())
    assert rel.dropped["rational_driver"] == ["mec1"]
    assert "mec2" in rel.risk_objects.ids and rel.violators == ("mec2",)
    i = rel.risk_objects.ids.index("mec2")
    # no speed-limit assumption for it: its prediction keeps its 12 m/s (> v_sl · tolerance)
    assert rel.risk_objects.v[i, 0] == pytest.approx(12.0, abs=0.5)


@pytest.mark.parametrize("delay", [0.0, 0.2, 0.5])
@pytest.mark.parametrize("stamp", [None, 9.85, 9.6])
def test_virtual_vehicle_lies_inside_the_end_of_sight_by_the_unlisted_time(delay, stamp):
    """Hand computation: the virtual vehicle's centre at t = 0 lies at the target-lane arc length
    of the merge point − the end of sight + v_sl · (unlisted time) − half a car length: the
    infrastructure's 85 m with L_ext in use (unlisted: confirm_delay + its age 10 − stamp), the
    ego's own sight without (unlisted: confirm_delay); it then moves at v_sl."""
    cfg = PlannerConfig().model_copy(
        update={"risk": PlannerConfig().risk.model_copy(update={"confirm_delay": delay})}
    )
    s_ego = 120.0
    xy = J.ego_route.point_at(np.array([s_ego]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s_ego]))[0])
    inp = PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, 5.0), (), 1.0, 10.0, stamp)
    rel = extract_relevant_objects(J, s_ego, inp, GRID, cfg)
    k = rel.risk_objects.ids.index("virtual_eos")
    ego_only = extract_relevant_objects(J, s_ego, replace(inp, external_timestamp=None), GRID,
                                        PlannerConfig())  # fmt: skip
    eos_ego = ego_only.eos_upstream + J.v_sl * PlannerConfig().risk.confirm_delay
    assert eos_ego < 40.0  # the house hides the road: the infrastructure sees farther
    if stamp is None:
        sight = eos_ego - J.v_sl * delay
    else:
        sight = 85.0 - J.v_sl * (delay + 10.0 - stamp)
    assert rel.eos_upstream == pytest.approx(sight)
    s_target = J.s_exit + J.target_offset - sight - 0.5 * cfg.safety.other_length
    assert rel.risk_objects.mu[k, 0] + J.target_offset == pytest.approx(s_target)
    assert rel.risk_objects.mu[k, 10] - rel.risk_objects.mu[k, 0] == pytest.approx(J.v_sl * 1.0)


def test_a_late_external_list_stays_in_use_up_to_max_external_age():
    """L_ext 1.5 s old is used (its object kept, the infrastructure's sight minus 1.5 s of
    v_sl); 2.5 s old it is not (L_ego alone, the object dropped as stale)."""
    s_ego = 120.0
    xy = J.ego_route.point_at(np.array([s_ego]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s_ego]))[0])
    ego = EgoState(float(xy[0]), float(xy[1]), yaw, 5.0)
    for age, used in ((1.5, True), (2.5, False)):
        obj = ObjectState("mec7", -40.0, -1.75, 0.0, 8.0, "external", 10.0 - age)
        rel = extract_relevant_objects(J, s_ego, PlanningInput(ego, (obj,), 1.0, 10.0, 10.0 - age),
                                       GRID, PlannerConfig())  # fmt: skip
        assert rel.use_external is used
        assert ("mec7" in rel.risk_objects.ids) is used
        if used:
            assert rel.eos_upstream == pytest.approx(85.0 - J.v_sl * (0.2 + age))
        else:
            assert "mec7" in rel.dropped["stale"]
