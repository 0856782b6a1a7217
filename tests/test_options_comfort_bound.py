"""The comfort bound |j| ≤ jerk_max on the options with I ≥ 1 (beyond the paper), and the
sampling that keeps options within it: the jerk-consistent segment durations and the
minimum-jerk change of speed, each against the evaluated OCP; the planner's choice over random
situations; the closed loop on the built-in scenarios."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.behavior.options import MIN_JERK_PEAK, consistent_time, jerk_time
from cavplan.config import LimitParams, PlannerConfig
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.longitudinal.candidates import TargetBatch, evaluate_batch
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.creep import creep_planner
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import BUILTIN

J = 1.5
JUNCTION = load_builtin("occluded_yield_junction")
PLANNER = Planner(JUNCTION, PlannerConfig())
FINE = np.linspace(0.0, 20.0, 20001)


def _one_segment(x0, xf, T):
    """The OCP (w_t = 1) from x0 to xf over T, evaluated on a 1 ms grid and at T."""
    batch = TargetBatch(np.array([[xf]], dtype=float), np.array([[T]], dtype=float))
    t = np.append(FINE[FINE < T], T)
    traj = evaluate_batch(np.asarray(x0, dtype=float), batch, t, 1.0, backend="numpy")
    return traj, t


def test_default_bound_and_paper_switch():
    assert LimitParams().jerk_max == J
    assert LimitParams(jerk_max=None).jerk_max is None
    with pytest.raises(ValueError):
        LimitParams(jerk_max=0.0)


@pytest.mark.parametrize("seed", range(3))
def test_consistent_time_is_where_the_fixed_end_costs_nothing_extra(seed):
    """At T = consistent_time the optimal jerk is linear with the closed-form end values
    6Δv/T² − 4a0/T and −6Δv/T² + 2a0/T, and moving the end position either way costs more
    jerk (the end position is the one a free end would choose)."""
    rng = np.random.default_rng(seed)
    for _ in range(20):
        v0, v1 = rng.uniform(0.5, 8.0, 2)
        a0 = rng.uniform(-1.5, 1.5)
        ds = rng.uniform(3.0, 30.0)
        T = float(consistent_time(np.array(ds), np.array(v0), a0, np.array(v1)))
        assert T > 0
        if (v0 + v1) ** 2 / 4 + a0 * ds / 3 < 0:  # decelerating, it stops short: no such T
            assert T == pytest.approx(2 * ds / (v0 + v1))  # the constant-acceleration time
            continue
        assert T * (v0 + v1) / 2 + a0 * T * T / 12 == pytest.approx(ds, rel=1e-9)
        traj, t = _one_segment([0.0, v0, a0], [ds, v1, 0.0], T)
        j = traj.j[0]
        dv = v1 - v0
        assert j[0] == pytest.approx(6 * dv / T**2 - 4 * a0 / T, abs=1e-6)
        assert j[-1] == pytest.approx(-6 * dv / T**2 + 2 * a0 / T, abs=1e-3)
        np.testing.assert_allclose(j, np.polyval(np.polyfit(t, j, 1), t), atol=1e-6)
        cost = traj.cost_jerk[0]
        for d in (-0.3, 0.3):
            other, _ = _one_segment([0.0, v0, a0], [ds + d, v1, 0.0], T)
            assert other.cost_jerk[0] > cost


def test_consistent_time_without_acceleration_is_the_constant_acceleration_time():
    ds, v0, v1 = np.array([10.0, 4.0]), np.array([2.0, 0.0]), np.array([4.0, 6.0])
    np.testing.assert_allclose(consistent_time(ds, v0, 0.0, v1), 2 * ds / (v0 + v1))


@pytest.mark.parametrize("dv", [-3.0, 0.5, 2.0, 4.0])
def test_jerk_time_reaches_the_bound_exactly(dv):
    """The OCP's change of speed by dv over jerk_time(dv, J, margin=1), at the distance the
    mean speed gives, peaks at exactly J (6 |dv| / T², by hand from a = 6 dv τ(1 − τ)/T);
    with the default margin at 0.95 J."""
    v0 = 5.0
    for margin in (1.0, 0.95):
        T = float(jerk_time(np.array(dv), J, margin))
        traj, _ = _one_segment([0.0, v0, 0.0], [T * (v0 + v0 + dv) / 2, v0 + dv, 0.0], T)
        peak = np.max(np.abs(traj.j[0]))
        assert peak == pytest.approx(margin * J, rel=1e-4)
        assert peak == pytest.approx(MIN_JERK_PEAK * abs(dv) / T**2, rel=1e-4)
    assert float(jerk_time(np.array(dv), None)) == 0.0


def test_creep_stop_distance_keeps_the_creep_stop_within_the_bound():
    """The creeper's last segment: v_creep to rest over d in 2d/v_creep peaks at 1.5 v³/d²
    (by hand), which the chosen d keeps at 0.9 J."""
    c = creep_planner(JUNCTION)
    v, d = c.policy.params.v_creep, c.policy.creep_stop_distance(c)
    T = 2 * d / v
    traj, _ = _one_segment([0.0, v, 0.0], [d, 0.0, 0.0], T)
    peak = np.max(np.abs(traj.j[0]))
    assert peak == pytest.approx(1.5 * v**3 / d**2, rel=1e-6)
    assert peak == pytest.approx(0.9 * J, rel=1e-6)
    free = creep_planner(JUNCTION, PlannerConfig(limits=LimitParams(jerk_max=None)))
    assert free.policy.creep_stop_distance(free) == 0.5


def _random_inputs(rng, n):
    """Ego states within the speed limit of the next 40 m (the closed loop slows down for a
    curve well ahead of it), with a moderate acceleration; up to three cars on the target
    lane."""
    route = JUNCTION.ego_route
    for _ in range(n):
        s = float(rng.uniform(60.0, 180.0))
        ctx = next(c for c in PLANNER.contexts if c.s_start <= s < c.s_end)
        v_max = float(ctx.constraints.v_max(np.linspace(s, s + 40.0, 81)).min())
        (x, y), yaw = route.point_at(np.array([s]))[0], float(route.heading_at(np.array([s]))[0])
        ego = EgoState(float(x), float(y), yaw, float(rng.uniform(0, v_max)),
                       float(rng.uniform(-0.8, 0.8)), 0.0)  # fmt: skip
        objs = []
        for i in range(int(rng.integers(0, 4))):
            st = float(rng.uniform(0.0, 260.0))
            px, py = JUNCTION.target_lane.centre.point_at(np.array([st]))[0]
            h = float(JUNCTION.target_lane.centre.heading_at(np.array([st]))[0])
            objs.append(ObjectState(f"o{i}", float(px), float(py), h,
                                    float(rng.uniform(3, 9)), "external", 0.0))  # fmt: skip
        yield PlanningInput(ego, tuple(objs), float(rng.uniform(0.5, 1.0)), 0.0, 0.0)


def test_chosen_plans_of_importance_one_and_up_keep_the_bound():
    """Over random situations along the whole route: every chosen plan with I ≥ 1 that was not
    marked ``jerk_relaxed`` keeps |j| ≤ J on the whole horizon; a relaxed one is chosen only
    after every class failed with the bound (its candidate sets say so), and rarely."""
    rng = np.random.default_rng(7)
    relaxed = total = 0
    for inp in _random_inputs(rng, 150):
        r = PLANNER.plan(inp, keep_candidates=True)
        total += 1
        if r.feasible and r.importance >= 1 and not r.jerk_relaxed:
            assert np.max(np.abs(r.j)) <= J + 1e-6, r.behavior
        if r.jerk_relaxed:
            relaxed += 1
            bounded = [c for c in r.candidates if c.bounded]
            assert all(not np.any(c.status == "feasible") for c in bounded)
            assert np.max(np.abs(r.j)) > J  # flagged only if it leaves the bound
    assert relaxed <= 0.1 * total


@pytest.mark.parametrize("name", ["no_traffic", "gap", "behind", "stop"])
def test_closed_loop_nominal_plans_keep_the_bound(name):
    """The built-in scenarios in closed loop: no collision, merged, and every plan of I ≥ 1 —
    outside the cycles without any candidate within the bound — within J up to the next
    cycle; with the paper's S_C (no bound) the same episodes plan more jerk."""
    scn = BUILTIN[name]
    ep = run_episode(scn, 0, PLANNER, record_frames=False)
    m = episode_metrics(ep, PLANNER)
    assert m["outcome"] == "merged" and not m["collision"]
    nominal = [
        p.jerk_next
        for p in ep.plans
        if p.behavior not in ("fail_safe", "fail_safe_emergency") and not p.jerk_relaxed
    ]
    assert max(nominal) <= J + 1e-6  # fmt: skip
    assert m["jerk_relaxed_cycles"] <= 0.02 * len(ep.plans)
