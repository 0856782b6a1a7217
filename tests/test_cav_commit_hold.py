"""Commitment under a loss of L_ext (``EnvironmentParams.commit_hold``).

Past the comfort point of no return a stop before the lane needs more jerk than the comfort
bound allows. A merge decided there with L_ext keeps the last usable L_ext when it is lost by
age (an MEC outage) instead of braking hard to a stop and merging from there; not when the
ego's view contradicted it (ghosts, offsets, missed objects). Checked: the comfort point
against numerical integration of the jerk-limited stop; the held list's age limit in the
object selection; the hold's rule on stubbed plans; closed-loop campaign episodes where
L_ext is lost just there, against the same episodes with the hold off (which brake with the
emergency ramp and leave the comfort bound).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cavplan.config import EnvironmentParams, PlannerConfig
from cavplan.context.situation import select_context
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.environment.relevance import extract_relevant_objects
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode
from cavplan.studies import campaign as cm

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)


def _ego_input(s: float, v: float, a: float, objects=(), t=0.0, stamp=None, held=False):
    xy = J.ego_route.point_at(np.array([s]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s]))[0])
    return PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, v, a, t), tuple(objects),
                         1.0, t, stamp, held)  # fmt: skip


def _comfort_stop_distance(v0: float, a0: float, jerk: float, a_min: float) -> float:
    """Distance [m] of the stop that ramps a down at ``jerk`` to ``a_min`` and holds it, by
    numerical integration (an independent check of the closed-form brake)."""

    def f(t, x):
        return [x[1], x[2], -jerk if x[2] > a_min else 0.0]

    def stopped(t, x):
        return x[1]

    stopped.terminal, stopped.direction = True, -1
    sol = solve_ivp(f, (0.0, 60.0), [0.0, v0, a0], events=stopped, max_step=1e-3, rtol=1e-9)
    return float(sol.y[0, -1])


@pytest.mark.parametrize("v0,a0", [(4.2, 0.0), (3.0, 0.5), (6.0, -1.0), (1.5, 0.0)])
def test_comfort_point_of_no_return_matches_the_integrated_comfort_stop(v0, a0):
    lim = PLANNER.config.limits
    d = _comfort_stop_distance(v0, a0, lim.jerk_max, lim.a_min)
    if a0 == 0.0:  # a ramp only: d = (2/3) v0 √(2 v0 / j)
        assert d == pytest.approx(2 / 3 * v0 * np.sqrt(2 * v0 / lim.jerk_max), rel=1e-3)
    for margin, expected in ((0.03, False), (-0.03, True)):
        s0 = PLANNER.s_hold_ref - d - margin
        assert PLANNER.comfort_committed(_ego_input(s0, v0, a0)) is expected, (margin, s0)
    # just past it the emergency ramp (10 m/s³) can still stop short: not yet committed
    s_past = PLANNER.s_hold_ref - d + 0.03
    ctx = select_context(PLANNER.contexts, s_past)
    assert not PLANNER.committed(np.array([s_past, v0, a0]), ctx)


def test_comfort_commitment_only_in_the_merge_context_before_the_pga():
    assert not PLANNER.comfort_committed(_ego_input(20.0, 8.0, 0.0))  # far upstream: a lane
    assert not PLANNER.comfort_committed(_ego_input(J.s_pga + 1.0, 8.0, 0.0))


def test_a_held_list_stays_in_use_up_to_max_external_age_plus_commit_hold():
    """A car on the target lane from an L_ext 3 s old: beyond max_external_age (2 s) unless
    held; held, it counts up to 2 + 4 s, not beyond."""
    env = EnvironmentParams()
    car = ObjectState("car", -30.0, -1.75, 0.0, J.v_sl, "external", 0.0, sigma_pos=0.3)
    assert env.max_external_age + env.commit_hold == pytest.approx(6.0)
    for age, held, used in ((1.0, False, True), (3.0, False, False), (3.0, True, True),
                            (5.9, True, True), (6.1, True, False)):  # fmt: skip
        inp = _ego_input(140.0, 4.0, 0.0, (car,), t=age, stamp=0.0, held=held)
        rel = extract_relevant_objects(J, 140.0, inp, PLANNER.t, PLANNER.config)
        assert rel.use_external is used, (age, held)
        assert ("car" in rel.risk_objects.ids) is used, (age, held)


def _run(index: int, commit_hold: float | None = None):
    scn = cm.planner_scenario(cm.sample_scenario(0, index), "full")
    if commit_hold is None:
        planner = cm.make_planner("full")
    else:
        env = EnvironmentParams(commit_hold=commit_hold)
        planner = Planner(J, PlannerConfig(environment=env))
    ep = run_episode(scn, index, planner, record_frames=False)
    return scn, ep, episode_metrics(ep, planner)


# campaign episodes (seed 0) in which an MEC outage ends L_ext a few metres before the yield
# line at about 4 m/s
@pytest.mark.parametrize("index", [8, 144, 304, 328])
def test_loss_of_l_ext_past_the_comfort_point_keeps_the_merge_within_the_comfort_bound(index):
    scn, ep, m = _run(index)
    held = [p for p in ep.plans if p.held]
    assert m["outcome"] == "merged" and not m["collision"]
    assert held and all(p.behavior in ("merge", "follow_to_pga") for p in held)
    assert m["fail_safe_cycles"] == 0 and m["emergency_cycles"] == 0
    assert m["planned_jerk_max_all"] <= PLANNER.config.limits.jerk_max + 1e-9
    # no list sent after the outage began: held cycles end by its start + 2 s + 4 s (and the
    # held list is the one before it, on which the plan stays external)
    env = EnvironmentParams()
    assert scn.mec_fault == "outage"
    assert max(p.t for p in held) <= scn.fault_start + env.max_external_age + env.commit_hold
    assert min(p.t for p in held) >= scn.fault_start
    assert all(p.use_external for p in held)


def test_without_the_hold_the_same_loss_brakes_beyond_the_comfort_bound():
    """Episode 8 with the hold off: the CAV brakes with the emergency ramp (jerk 10 m/s³;
    since the hold limit, it then holds before the lane and merges from there within the
    bound) and reaches the PGA more than 2 s later than with the hold."""
    _, ep, m = _run(8, commit_hold=0.0)
    assert not any(p.held for p in ep.plans)
    assert m["emergency_cycles"] > 0 and m["planned_jerk_max_all"] > 1.5
    _, _, held = _run(8)
    assert held["t_pga"] < m["t_pga"] - 2.0


@pytest.mark.parametrize("index", [56, 225, 209, 287])
def test_a_list_the_ego_contradicted_is_not_held(index):
    """Ghosts (56, 225: objects the ego cannot confirm, maybe misplaced ones), an offset (209)
    and missed objects (287): the ego's view contradicted L_ext just before it became
    unusable, so that list may be wrong where the ego cannot see; no cycle holds it, and the
    episode runs exactly as with the hold off."""
    scn, ep, m = _run(index)
    assert scn.mec_fault in ("ghost", "offset", "missing")
    assert not any(p.held for p in ep.plans) and not m["collision"]
    _, ep0, m0 = _run(index, commit_hold=0.0)
    assert m["t_pga"] == m0["t_pga"] and np.array_equal(ep.s, ep0.s)


def _plan(behavior: str, use_external: bool):
    from types import SimpleNamespace

    return SimpleNamespace(behavior=behavior, use_external=use_external)


def test_suspect_evidence_from_before_the_held_list_was_sent_prevents_the_hold():
    """The hold's rule in isolation (stubbed plans): a list stamped 10.0 s, lost by age at
    12.05 s, the CAV past the comfort point: held, unless the ego's view contradicted L_ext
    from 8.0 s (stamp − max_external_age) on; a contradiction before that does not count.
    Before the comfort point, or after a stop, nothing is held."""
    from cavplan.sim.cav import CavStack

    scn = cm.planner_scenario(cm.sample_scenario(0, 8), "full")
    s_in = PLANNER.s_hold_ref - 3.0  # 4.2 m/s needs 6.6 m for a comfort stop
    car = ObjectState("car", -60.0, -1.75, 0.0, J.v_sl, "external", 10.0, sigma_pos=0.3)

    def hold(t_suspect, prev=("merge", True), s=s_in):
        cav = CavStack(scn, PLANNER, tracker=None)
        cav.usable, cav.plan, cav.t_suspect = ((car,), 10.0, 0.99), _plan(*prev), t_suspect
        inp = _ego_input(s, 4.2, 0.0, (), t=12.05, stamp=10.0)
        plan, held = cav._hold(_plan("fail_safe", False), inp, ())
        return held is not None

    assert hold(-np.inf) and hold(7.9)
    assert not hold(8.0) and not hold(9.9) and not hold(11.0)
    assert not hold(-np.inf, prev=("gentle_stop", True))
    assert not hold(-np.inf, prev=("merge", False))
    assert not hold(-np.inf, s=PLANNER.s_hold_ref - 9.0)
