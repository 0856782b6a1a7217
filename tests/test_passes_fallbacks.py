"""What the planner does once Algorithm 1's first pass (every class within the comfort bound)
has no valid candidate: the second chance that releases the initial acceleration first
(against its closed form and on the lane-keeping state of campaign episode 499), and, in the
merge context, no leaving the bound into the lane while the CAV can still stop (property over
the closed loop of the ghost episodes that did so before)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cavplan.behavior.options import release_options
from cavplan.config import LimitParams, PlannerConfig
from cavplan.environment.objects import EgoState, PlanningInput
from cavplan.longitudinal.candidates import evaluate_batch
from cavplan.planning.passes import PASSES
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode
from cavplan.studies import campaign as cm

J = 1.5
JUNCTION = load_builtin("occluded_yield_junction")
CFG = PlannerConfig()
FINE = np.linspace(0.0, 30.0, 30001)


@pytest.mark.parametrize("v0,a0,vt", [(2.73, -1.49, 8.33), (6.0, 1.2, 4.0), (1.0, -0.8, 8.33)])
def test_release_options_release_linearly_then_keep_the_bound(v0, a0, vt):
    """Evaluated by the OCP on a 1 ms grid: the first segment's jerk is the constant −a0/T1
    of the linear release (Δv = a0·T1/2), a reaches 0 at T1 at the planned speed, and the
    whole option keeps |j| ≤ J; rows that would end below rest are not offered."""
    x0 = np.array([100.0, v0, a0])
    groups = release_options(x0, vt, CFG)
    assert len(groups) == 1 and groups[0].kind == "recovery" and groups[0].importance == 1
    b = groups[0].batch
    T1 = b.times[:, 0]
    assert np.all(b.states[:, 0, 1] >= 0.0)
    assert np.allclose(b.states[:, 0, 1], v0 + 0.5 * a0 * T1)
    traj = evaluate_batch(x0, b, FINE, CFG.cost.w_t, backend="numpy")
    for k in range(b.times.shape[0]):
        seg = FINE < T1[k] - 1e-3
        assert np.allclose(traj.j[k, seg], -a0 / T1[k], atol=1e-3)
        i1 = np.searchsorted(FINE, T1[k])
        assert traj.a[k, i1] == pytest.approx(0.0, abs=2e-3)
        assert np.max(np.abs(traj.j[k])) <= J + 1e-6
        assert traj.v[k, -1] == pytest.approx(vt, abs=1e-3)


def test_release_options_need_an_acceleration_and_a_bound():
    assert release_options(np.array([100.0, 3.0, 0.05]), 8.33, CFG) == []
    cfg = PlannerConfig(limits=LimitParams(jerk_max=None))
    assert release_options(np.array([100.0, 3.0, -1.5]), 8.33, cfg) == []
    # braking hard at low speed: every release would end below rest
    assert release_options(np.array([100.0, 0.5, -3.0]), 8.33, CFG) == []


def _input_at(s: float, v: float, a: float) -> PlanningInput:
    route = JUNCTION.ego_route
    (x, y), yaw = route.point_at(np.array([s]))[0], float(route.heading_at(np.array([s]))[0])
    return PlanningInput(EgoState(float(x), float(y), yaw, v, a, 0.0), (), 1.0, 0.0, None)


def test_second_chance_keeps_the_bound_after_the_switch_to_lane_keeping(monkeypatch):
    """Episode 499's cycle at 27.2 s: lane keeping 21 m past the yield line at 2.73 m/s,
    braking at −1.49 m/s² (it had followed a slower car). No lane-keeping or recovery option is
    within the bound (the least needs 1.68 m/s³); the release option is, and is taken. Without
    the second chance the plan leaves the bound."""
    planner = Planner(JUNCTION, CFG)
    inp = _input_at(167.97, 2.7349, -1.4882)
    r = planner.plan(inp, keep_candidates=True)
    assert r.context == "lane_keeping" and r.feasible
    assert r.behavior == "recovery" and not r.jerk_relaxed
    assert np.max(np.abs(r.j)) <= J + 1e-6
    first = [c for c in r.candidates if c.pass_name == "algorithm1"]
    assert not any(np.any(c.status == "feasible") for c in first)
    assert r.pass_name == "second_chance"
    assert any(c.pass_name == "second_chance" and np.any(c.status == "feasible")
               for c in r.candidates)  # fmt: skip
    planner.passes = tuple(p for p in PASSES if p.name != "second_chance")
    r0 = planner.plan(inp)
    assert r0.jerk_relaxed and np.max(np.abs(r0.j)) > J


def _recorded_inputs(index: int, planner: Planner):
    """The planning inputs of campaign episode ``index`` (seed 0, full planner), in order."""
    scn = cm.planner_scenario(cm.sample_scenario(0, index), "full")
    calls = []
    ep = run_episode(scn, index, planner, record_frames=False,
                     recorder=lambda inp, res: calls.append(inp))  # fmt: skip
    return ep, calls


@pytest.mark.parametrize("index", [56, 499])
def test_the_changes_act_only_after_a_failed_first_pass(index, monkeypatch):
    """The campaign's redo rests on this: on every planning input of an episode with a ghost
    (56) and of one that switches to lane keeping while braking (499), the planner with the
    fall-back passes of commit 8e224fd (no second chance, the bound dropped for every
    candidate in the jerk-relaxed pass) gives the same plan wherever the first pass chose,
    and where it did not, the first pass fails there too; and the episode's row counts the
    cycles in which the driven plan came from a later pass."""
    planner = Planner(JUNCTION, CFG)
    ep, inputs = _recorded_inputs(index, planner)
    old = Planner(JUNCTION, CFG)
    old.passes = tuple(  # no second chance, the bound dropped for every candidate
        replace(p, jerk="off") if p.name == "jerk_relaxed" else p
        for p in PASSES if p.name != "second_chance"
    )  # fmt: skip
    later = 0
    for inp in inputs:
        new, was = planner.plan(inp), old.plan(inp)
        assert new.first_pass == was.first_pass
        if new.first_pass:
            assert new.behavior == was.behavior and np.array_equal(new.s, was.s)
        else:
            later += 1
    assert later > 0  # both episodes reach the later passes
    row = cm.run_job((0, index, "full"))
    driven = sum(not p.first_pass for p in ep.plans)
    assert row["fallback_cycles"] == driven > 0 and cm.first_pass_failed(row)
    if index == 499:  # the second chance keeps the bound and shows in no other count
        assert row["jerk_relaxed_cycles"] == row["risk_relaxed_cycles"] == 0
        assert row["emergency_cycles"] == 3  # as in its 8e224fd row


@pytest.mark.parametrize("index", [56, 199])
def test_no_leaving_the_bound_into_the_lane_while_the_cav_can_stop(index):
    """Ghost episodes in which the CAV, braking hard after its view contradicted L_ext, used to
    turn the braking into a merge at up to 9.7 m/s³ while it could still stop short of the
    lane: they reach the fall-back passes there (their first pass fails before the CAV is
    committed), but no plan is then a merge beyond the bound (those cycles brake instead),
    and the episode merges without a collision."""
    scn = cm.planner_scenario(cm.sample_scenario(0, index), "full")
    assert cm.fault_class(cm.sample_scenario(0, index)) == "ghost"
    planner = Planner(JUNCTION, CFG)
    ep = run_episode(scn, index, planner, record_frames=False)
    assert ep.outcome == "merged" and not ep.collision
    free = [p for p in ep.plans if p.context == "merge" and not p.past_pnr
            and p.s < JUNCTION.s_pga and not p.first_pass]  # fmt: skip
    assert free, "the episode no longer reaches the fall-back passes before committing"
    for p in free:
        assert not (p.jerk_relaxed and p.behavior in ("merge", "follow_to_pga")), p.t
        if p.jerk_relaxed:  # a stop: it stays before the lane
            assert float(np.max(p.plan_s)) <= planner.s_hold_ref + 1e-6
    assert any(p.behavior == "fail_safe_emergency" for p in free)  # they brake
