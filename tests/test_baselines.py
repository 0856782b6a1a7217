"""Baseline planners: set-based only, the Autoware-like creeper, the oracle; the campaign's
comparison of planners.

Independent truths: a numpy brute force of the set-based interval test and the Gaussian tail
bound it implies for the risk model; a hand computation of the creeper's sight distance; the
ground truth of the simulator for the oracle; hand-computed result rows for the ratios.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from cavplan.config import PlannerConfig, RiskParams
from cavplan.environment.objects import EgoState, PlanningInput
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.creep import NEAR_LINE, creep_planner
from cavplan.planning.planner import Planner
from cavplan.risk.kernel import risk_fast
from cavplan.risk.model import ObjectPredictions, SafetyGaps, safety_interval
from cavplan.road.junction import load_builtin
from cavplan.safety.iss import Passageway
from cavplan.sim.episode import oracle_objects, run_episode
from cavplan.sim.scenario import BUILTIN
from cavplan.studies import campaign as cm
from cavplan.studies import statistics as cst

GAPS = SafetyGaps(ego_reaction=0.3, ego_brake=4.0, other_reaction=1.0, other_brake_follow=4.0,
                  other_brake_lead=6.0, ego_length=4.8)  # fmt: skip
T = np.arange(101) * 0.1


@pytest.fixture(scope="module")
def junction():
    return load_builtin("occluded_yield_junction")


def _random_case(seed: int, k: int = 300, n_o: int = 5, hidden: bool = True):
    rng = np.random.default_rng(seed)
    g = T.size
    v = np.clip(rng.uniform(0, 10, (k, 1)) + rng.uniform(-1, 1, (k, 1)) * T[None], 0, None)
    s = 120 + rng.uniform(0, 30, (k, 1)) + np.cumsum(v, axis=1) * 0.1
    mu = rng.uniform(60, 200, (n_o, 1)) + rng.uniform(0, 10, (n_o, 1)) * T[None]
    sigma = rng.uniform(0.2, 3, (n_o, 1)) + rng.uniform(0, 0.3, (n_o, 1)) * T[None]
    objs = ObjectPredictions(
        mu=mu, sigma=sigma, v=rng.uniform(0, 12, (n_o, g)), length=rng.uniform(3, 10, n_o),
        ids=tuple(f"o{i}" for i in range(n_o)), hidden=(np.arange(n_o) == n_o - 1) & hidden,
    )  # fmt: skip
    i_pnr = rng.integers(0, 80, k)
    i_pga = np.minimum(i_pnr + rng.integers(0, 40, k), g - 1)
    passage = Passageway(rng.uniform(size=k) < 0.85, np.ones(k, bool), i_pnr, i_pga)
    return s, v, objs, passage


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_set_based_kernel_equals_interval_brute_force(seed):
    """p̃ = 1 iff [μ − kσ, μ + kσ] (hidden: (−∞, μ + kσ]) meets [s − s⁻, s + s⁺] at some grid
    point of the passageway; p_risk (p_rel = 1) is 1 iff any object hits."""
    s, v, objs, passage = _random_case(seed)
    k_set = 3.0
    p, p_t = risk_fast(s, v, passage, objs, GAPS, 1.0, 2.0, k_set)
    window = passage.window(T.size)
    brute = np.zeros_like(p_t)
    for i in range(objs.count):
        s_minus, s_plus = safety_interval(v, objs.v[i][None], objs.length[i], GAPS)
        lo, hi = s - s_minus, s + s_plus
        top, bottom = objs.mu[i] + k_set * objs.sigma[i], objs.mu[i] - k_set * objs.sigma[i]
        hit = lo <= top[None]
        if not objs.hidden[i]:
            hit &= hi >= bottom[None]
        brute[:, i] = np.any(hit & window, axis=1)
    assert np.array_equal(p_t, brute)
    assert np.array_equal(p, np.where(passage.leaves_stop_set, brute.max(axis=1), 0.0))
    assert (p[passage.leaves_stop_set] == 0).sum() >= 5 and (p == 1).sum() >= 5  # both occur


def test_set_based_acceptance_bounds_the_probabilistic_risk():
    """Where the set-based test passes (p = 0), every object's normal mass is below its
    Gaussian tail outside ±kσ, so the probabilistic p_N ≤ 1 − (1 − 2Φ(−k))^N_o."""
    k_set = 2.0
    s, v, objs, passage = _random_case(7, k=2000, n_o=2, hidden=False)
    p_set, _ = risk_fast(s, v, passage, objs, GAPS, 1.0, 2.0, k_set)
    p_prob, _ = risk_fast(s, v, passage, objs, GAPS, 1.0)
    ok = passage.leaves_stop_set & (p_set == 0.0)
    assert ok.sum() > 10
    bound = 1.0 - (1.0 - 2.0 * norm.cdf(-k_set)) ** objs.count
    assert np.all(p_prob[ok] <= bound + 1e-12)
    assert np.any(p_prob[passage.leaves_stop_set & (p_set == 1.0)] > bound)


def test_set_based_planner_ignores_p_rel(junction):
    p = Planner(junction, PlannerConfig(risk=RiskParams(mode="set_based")))
    assert p._risk_mode(0.97, 0.05) == (1.0, 0.05, 3.0)
    assert Planner(junction)._risk_mode(0.97, 0.05) == (0.97, 0.05, 0.0)


def test_creeper_sight_distance_by_hand(junction):
    c = creep_planner(junction)
    s0, pol = c.s_stop_ref, c.policy
    dist = junction.s_pga - s0
    v_go, a = pol.v_go(c), pol.params.a_go
    assert v_go == pytest.approx(2.778)  # Autoware's intersection_velocity, below the curve's
    # from rest: accelerate to v_go over v_go²/(2a), then cruise
    d_acc = v_go**2 / (2 * a)
    t = v_go / a + (dist - d_acc) / v_go if dist > d_acc else math.sqrt(2 * dist / a)
    want = junction.v_sl * 1.1 * (t + pol.params.margin)
    assert pol.required_sight(c, s0, 0.0) == pytest.approx(want, rel=1e-12)
    # already fast: it just drives through
    assert pol.required_sight(c, s0, 2 * v_go) == pytest.approx(
        junction.v_sl * 1.1 * (dist / (2 * v_go) + pol.params.margin)
    )


def test_creeper_phases_along_the_approach(junction):
    c = creep_planner(junction)
    merge = next(x for x in c.contexts if x.kind == "merge")
    curve = next(x for x in c.contexts if x.kind == "curve")
    at = lambda s, v: np.array([s, v, 0.0])  # noqa: E731
    phase, s_creep = (lambda ctx, x: c.policy.phase(c, ctx, x)), c.policy.s_creep(c)
    assert phase(curve, at(100.0, 8.0)) == "go"  # outside the merge context: the paper's
    assert phase(merge, at(s_creep - 5.0, 4.0)) == "approach"
    assert phase(merge, at(s_creep + 1.0, 0.8)) == "creep"
    assert phase(merge, at(c.s_stop_ref - 0.1, 0.0)) == "go"  # at rest at the line
    assert phase(merge, at(c.s_stop_ref + 1.0, 1.0)) == "go"  # past the line


def test_creeper_creeps_then_merges_and_is_slower(junction):
    """Empty road, no MEC: inside the creep zone, until it may go, the CAV never exceeds
    v_creep (+ tolerance); it merges, later than the paper's planner on its own sensors."""
    scn = BUILTIN["no_traffic"].model_copy(update={"external": False})
    c = creep_planner(junction)
    ep = run_episode(scn, 0, c, record_frames=False)
    assert ep.outcome == "merged" and not ep.collision
    go = next(p.t for p in ep.plans if p.behavior == "merge")
    zone = (ep.s >= c.policy.s_creep(c) + NEAR_LINE) & (ep.s <= c.s_stop_ref) & (ep.t < go)
    assert zone.sum() > 100  # it spends time creeping
    assert ep.state[zone, 3].max() <= c.policy.params.v_creep + 0.1
    assert any(p.behavior == "creep" for p in ep.plans)
    paper = Planner(junction)
    t_paper = episode_metrics(run_episode(scn, 0, paper, record_frames=False), paper)["t_pga"]
    t_creep = episode_metrics(ep, c)["t_pga"]
    assert t_creep > t_paper + 2.0


def test_oracle_objects_are_the_ground_truth():
    others = np.array([[1.0, 2.0, 0.3, 8.0, 4.5, 1.8], [-30.0, 1.75, 0.0, 7.0, 5.0, 2.0]])
    objs = oracle_objects(others, ["target1", "opposite2"], 3.2)
    assert [o.id for o in objs] == ["target1", "opposite2"]
    assert [(o.x, o.y, o.yaw, o.v, o.length, o.width) for o in objs] == [
        tuple(r) for r in others.tolist()
    ]
    assert all(o.timestamp == 3.2 and o.source == "ego" for o in objs)
    assert oracle_objects(np.zeros((0, 6)), [], 0.0) == ()


def test_oracle_has_no_virtual_vehicle(junction):
    oracle = cm.make_planner("oracle")
    s = oracle.s_stop_ref - 4.0
    xy = junction.ego_route.point_at(np.array([s]))[0]
    yaw = float(junction.ego_route.heading_at(np.array([s]))[0])
    inp = PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, 3.0), (), 1.0, 0.0, None)
    assert oracle.prepare(inp).relevant.risk_objects.count == 0
    assert "virtual_eos" in Planner(junction).prepare(inp).relevant.risk_objects.ids


@pytest.mark.parametrize("name", ["gap", "behind", "stop"])
def test_oracle_is_at_least_as_fast_as_the_full_planner(junction, name):
    """Knowing every vehicle exactly, the oracle merges without collision and reaches the PGA
    no more than 0.5 s after the paper's planner with L_ext (it samples the same options; its
    constant-speed predictions differ from the MEC's, so it is not faster in every case)."""
    full = Planner(junction)
    oracle = cm.make_planner("oracle")
    scn = BUILTIN[name]
    m_full = episode_metrics(run_episode(scn, 1, full, record_frames=False), full)
    o_scn = cm.planner_scenario(scn, "oracle")
    assert o_scn.perception == "oracle" and not o_scn.external
    m_or = episode_metrics(run_episode(o_scn, 1, oracle, record_frames=False), oracle)
    assert m_or["outcome"] == "merged" and not m_or["collision"]
    assert m_or["t_pga"] <= m_full["t_pga"] + 0.5


def test_t_pga_ratio_and_table_on_hand_rows(tmp_path):
    def row(p, i, t, f="none"):
        return {"planner": p, "index": i, "t_pga": t, "fault": f, "collision": False,
                "t_pga_context": None if t is None else t - 15.0,
                "planned_jerk_max_nominal": 1.2 if p != "creeper" else 1.6,
                "fail_safe_cycles": 1 if i == 1 else 0,
                "outcome": "merged" if t else "timeout", "max_abs_jerk": 1.0,
                "p95_abs_jerk": 0.5, "planned_jerk_max": 1.2, "planned_jerk_max_all": 1.2,
                "emergency_cycles": 0, "min_d_lane": 0.5, "plan_p99_ms": 3.0}  # fmt: skip

    rows = [row("full", 0, 20.0), row("full", 1, 24.0), row("full", 2, None),
            row("oracle", 0, 20.0), row("oracle", 1, 20.0), row("oracle", 2, 22.0),
            row("creeper", 0, 30.0), row("creeper", 1, 30.0), row("creeper", 2, 31.0)]  # fmt: skip
    r = cst.t_pga_ratio(rows, "full", "oracle")
    assert r == {"episodes": 2, "ratio_of_means": 22.0 / 20.0, "mean_ratio": (1.0 + 1.2) / 2}
    agg = cst.aggregate(rows)
    assert agg["ratios"]["full/creeper"]["ratio_of_means"] == pytest.approx(22.0 / 30.0)
    assert "oracle/oracle" not in agg["ratios"]
    # from the merge context: (5 + 9)/2 over (15 + 15)/2
    assert agg["ratios_context"]["full/creeper"]["ratio_of_means"] == pytest.approx(7.0 / 15.0)
    st = agg["planners"]["creeper"]
    assert st["nominal_jerk_over_episodes"] == 3 and st["fail_safe_episodes"] == 1
    assert agg["planners"]["full"]["nominal_jerk_over_episodes"] == 0
    assert st["t_pga_context_mean"] == pytest.approx((15 + 15 + 16) / 3)
    md = cst.table_markdown({"episodes": 3, "seed": 0, **agg})
    assert "| full | 3 | 2 | 0 |" in md and "| full/oracle | 2 | 1.100 | 1.100 |" in md
    assert "| full/creeper | 2 | 0.733 | 0.733 | 0.467 | 0.467 |" in md
    from cavplan.studies.plots import faults_by_planner, t_pga_by_planner

    assert t_pga_by_planner(rows, tmp_path / "t.png").stat().st_size > 1000
    assert faults_by_planner(agg, tmp_path / "f.png").stat().st_size > 1000


def test_creeper_follows_a_vehicle_ahead_without_emergency_braking(junction):
    """The follow scenario (a car ahead on the minor road yields, merges; the CAV follows):
    the creeper follows it to the line instead of braking in emergency, and merges."""
    scn = cm.planner_scenario(BUILTIN["follow"], "creeper")
    c = creep_planner(junction)
    ep = run_episode(scn, 0, c, record_frames=False)
    m = episode_metrics(ep, c)
    assert m["outcome"] == "merged" and not m["collision"]
    assert m["emergency_cycles"] == 0
    assert any(p.behavior.startswith("follow") for p in ep.plans)


def test_workers_rebuild_the_same_planner(junction):
    from cavplan.planning.creep import CreepParams

    c = creep_planner(junction, creep=CreepParams(v_creep=0.5))
    kind, args = c.spec()
    assert kind is Planner and kind(*args).policy.params.v_creep == 0.5
    kind, args = Planner(junction).spec()
    assert kind is Planner and len(args) == 3 and kind(*args).policy == Planner(junction).policy
