"""Decisions of Algorithm 1 on the shipped snapshots (the paper's merge categories).

Each expectation is computed by hand from the snapshot's numbers: a car at target-lane position
s_c [m] with speed v_c [m/s] reaches the merge point (target-lane s = s_exit + offset) at
(s_merge − s_c)/v_c.
"""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.planning.planner import Planner
from cavplan.planning.snapshot import load_snapshot, resolve


def _plan(name: str, exhaustive: bool = False):
    snap = load_snapshot(resolve(f"builtin:{name}"))
    junction = snap.build_junction()
    planner = Planner(junction, snap.planner_config())
    result = planner.plan(snap.to_planning_input(junction), exhaustive=exhaustive)
    return snap, junction, planner, result


def _arrival(junction, obj, s_target_ego: float) -> float:
    """Time [s] a constant-speed car reaches ego-route position s_target_ego (hand formula)."""
    return (s_target_ego + junction.target_offset - obj.s) / obj.v


def test_empty_main_road_merges_without_stopping():
    """Empty main road, reliable external perception: merge (I = 2) and never stand still."""
    _, j, _, r = _plan("merge_empty")
    assert r.behavior == "merge" and r.importance == 2 and r.use_external
    assert r.t_pga is not None and r.t_pga <= 10.0
    assert np.min(r.v) > 1.0
    assert r.p_risk <= 0.05
    i = int(np.argmin(np.abs(r.t - r.t_pga)))
    assert r.s[i] >= j.s_pga - 1e-6


def test_merge_before_a_far_car():
    """One car far upstream: the CAV reaches the PGA before the car reaches the merge point."""
    snap, j, _, r = _plan("merge_before")
    (car,) = snap.objects
    assert r.behavior == "merge"
    assert r.t_pga < _arrival(j, car, j.s_exit)


def test_merge_into_the_gap():
    """Two cars with a wide gap: the CAV merges after the first has passed the PGA and before
    the second reaches the merge point."""
    snap, j, _, r = _plan("merge_gap")
    first, second = sorted(snap.objects, key=lambda o: -o.s)
    assert r.behavior == "merge"
    assert _arrival(j, first, j.s_pga) < r.t_pga < _arrival(j, second, j.s_exit)


def test_car_in_the_conflict_window_stop_or_merge_behind():
    """A car arriving in the conflict window: the CAV either stops at the yield line or reaches
    the PGA only after the car has passed it."""
    snap, j, planner, r = _plan("merge_behind")
    (car,) = snap.objects
    if r.behavior == "merge":
        assert r.t_pga > _arrival(j, car, j.s_pga)
    else:
        assert r.behavior in ("gentle_stop", "fail_safe")
        assert np.max(r.s) <= planner.s_stop_ref + 0.05
        assert r.p_risk == 0.0


def _plan_stop_yield(ego_s: float | None = None, jerk_max: float | None = 1.5):
    snap = load_snapshot(resolve("builtin:stop_yield"))
    if ego_s is not None:
        snap = snap.model_copy(update={"ego": snap.ego.model_copy(update={"s": ego_s})})
    junction = snap.build_junction()
    cfg = snap.planner_config()
    cfg = cfg.model_copy(update={"limits": cfg.limits.model_copy(update={"jerk_max": jerk_max})})
    planner = Planner(junction, cfg)
    return snap, planner, planner.plan(snap.to_planning_input(junction))


def test_dense_platoon_stops_at_the_yield_line():
    """A dense platoon, the paper's S_C (no comfort bound on jerk): gentle stop (I = 1) ending
    at standstill with the front at the line."""
    _, planner, r = _plan_stop_yield(jerk_max=None)
    assert r.behavior == "gentle_stop" and r.importance == 1
    assert r.v[-1] == pytest.approx(0.0, abs=1e-6)
    assert r.s[-1] == pytest.approx(planner.s_stop_ref, abs=0.05)
    assert r.rejections.get("risk", 0) > 0  # merges existed and were rejected by the risk model


def test_comfort_bound_turns_a_too_short_stop_into_the_fail_safe():
    """The same snapshot with |j| ≤ J = 1.5 m/s³: from v0 = 4.2 m/s and a = 0, no stop within
    the bound fits in the 6.87 m to the line — the shortest one (jerk −J then +J, by hand:
    v0 = J t₁², d = v0 t₁) needs v0^1.5/√J = 7.03 m. So the stop is the fail-safe (I = 0),
    still at the line; 2 m further back (8.87 m) the minimum-jerk stop, whose jerk peaks at
    1.5 v0³/d² = 1.41 m/s³, is a gentle stop within the bound."""
    snap, planner, r = _plan_stop_yield()
    d = planner.s_stop_ref - snap.ego.s
    v0, J = snap.ego.v, 1.5
    assert d < v0**1.5 / np.sqrt(J)  # the hand bound: no jerk-bounded stop exists
    assert r.behavior == "fail_safe" and r.importance == 0
    assert r.rejections.get("jerk", 0) > 0
    assert r.s[-1] == pytest.approx(planner.s_stop_ref, abs=0.05)
    snap, planner, r = _plan_stop_yield(ego_s=snap.ego.s - 2.0)
    d = planner.s_stop_ref - snap.ego.s
    assert 1.5 * v0**3 / d**2 < J
    assert r.behavior == "gentle_stop" and r.importance == 1
    assert np.max(np.abs(r.j)) <= J + 1e-6
    assert r.s[-1] == pytest.approx(planner.s_stop_ref, abs=0.05)


def test_low_reliability_does_not_merge_into_unseen_space():
    """p_rel = 0.6 < p_rel_min: L_ext is dropped, the ego sees only ~17 m past the house, so
    the hidden lane may hold a car anywhere behind that edge and the CAV does not merge."""
    _, _, _, r = _plan("low_prel")
    assert not r.use_external and r.p_rel_used == 1.0
    assert r.end_of_sight < 30.0
    assert r.behavior != "merge"


def test_low_reliability_at_the_yield_line_merges_when_it_sees():
    """Standing at the yield line the ego's own sensors see far past the house: with no car in
    sight it merges, on its own perception."""
    snap = load_snapshot(resolve("builtin:low_prel"))
    junction = snap.build_junction()
    planner = Planner(junction, snap.planner_config())
    moved = snap.model_copy(
        update={"ego": snap.ego.model_copy(update={"s": planner.s_stop_ref, "v": 0.0})}
    )
    r = planner.plan(moved.to_planning_input(junction))
    assert r.end_of_sight >= 60.0
    assert r.behavior == "merge"


@pytest.mark.parametrize(
    "name", ["merge_empty", "merge_before", "merge_gap", "merge_behind", "stop_yield", "low_prel"]
)
def test_pruning_is_exact_on_snapshots(name):
    """The cost-ordered risk evaluation returns what evaluating every candidate returns."""
    _, _, _, fast = _plan(name)
    _, _, _, full = _plan(name, exhaustive=True)
    assert fast.behavior == full.behavior
    assert fast.cost == pytest.approx(full.cost, rel=1e-12)
    np.testing.assert_allclose(fast.s, full.s)
