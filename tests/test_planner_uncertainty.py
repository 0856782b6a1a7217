"""Uncertainty and corrupt input never make the planner bolder (issue 26 §1), as properties.

Hypothesis draws planning inputs on the built-in junction (the generators of
test_planner_properties.py) and planner configurations among the documented options (the
paper's S_C without the comfort bound, other bounds, the set-based mode, the t2t_ci baseline,
the oracle without a virtual vehicle, no commitment hold, p_risk,max 0 and 1). The truths:

- no exception but the documented InvalidPlanningInput (for an ego state that cannot be planned
  from), and no numpy warning, for any input and configuration;
- p_risk of every candidate is non-decreasing when any object's σ_pos or σ_v grows (the σ rule
  of cavplan.risk.model and the pair rule of cavplan.environment.relevance), checked on the
  identical candidate sets of both plans (candidates depend on the means only);
- corrupting one field of one object (NaN, ±inf, out of range, a future time stamp) never turns
  a plan that does not enter the priority lane into one that does.

CI runs a small profile; ``CAVPLAN_PROPERTY_EXAMPLES=5000`` runs the closing note's figures.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from functools import cache

import numpy as np
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from cavplan.config import (
    EnvironmentParams,
    LimitParams,
    PlannerConfig,
    RiskParams,
)
from cavplan.environment.objects import EgoState, LanePrediction, ObjectState, PlanningInput
from cavplan.planning.planner import InvalidPlanningInput, Planner
from test_planner_properties import JUNCTION, SETTINGS, check_plan, planning_inputs

EXAMPLES = int(os.environ.get("CAVPLAN_PROPERTY_EXAMPLES", "40"))
ROUTE = JUNCTION.ego_route
S_HOLD = Planner(JUNCTION, PlannerConfig()).s_hold_ref

CONFIGS = {
    "paper": PlannerConfig(),
    "no_comfort_bound": PlannerConfig(limits=LimitParams(jerk_max=None)),
    "jerk_3": PlannerConfig(limits=LimitParams(jerk_max=3.0)),
    "set_based": PlannerConfig(risk=RiskParams(mode="set_based")),
    "t2t_ci": PlannerConfig(environment=EnvironmentParams(fusion="t2t_ci")),
    "oracle": PlannerConfig(risk=RiskParams(virtual_vehicle=False)),
    "no_hold": PlannerConfig(environment=EnvironmentParams(commit_hold=0.0)),
    "p_risk_0": PlannerConfig(risk=RiskParams(p_risk_max=0.0)),
    "p_risk_1": PlannerConfig(risk=RiskParams(p_risk_max=1.0)),
}
# the σ property holds for the paper's parallel use; t2t_ci fuses a pair into a new mean
MONOTONE = [k for k in CONFIGS if k != "t2t_ci"]
# the properties of §2 and §3 count only examples they apply to (assume() filters the rest)
FILTERED = dict(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                           HealthCheck.filter_too_much],
)  # fmt: skip


@cache
def planner(name: str) -> Planner:
    return Planner(JUNCTION, CONFIGS[name])


def plan_quietly(p: Planner, inp: PlanningInput, **kw):
    """plan() with every numpy warning an error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return p.plan(inp, **kw)


def enters_lane(res) -> bool:
    """The plan enters the priority lane: it reaches the PGA (a merge, or following into the
    lane), or its box reaches the lane within the horizon (``Planner.s_hold_ref``)."""
    return res.t_pga is not None or float(np.max(res.s)) > S_HOLD


# --------------------------------------------------------------------------- 1. no exception


@settings(max_examples=EXAMPLES, **SETTINGS)
@given(
    st.one_of(planning_inputs(), planning_inputs(merge_region=True)),
    st.sampled_from(sorted(CONFIGS)),
    st.booleans(),
)
def test_no_exception_or_warning_for_any_input_and_configuration(case, name, held):
    """Every documented configuration plans every drawn input (held or not) without a warning;
    the only exception is InvalidPlanningInput, for the invalid ego states; the result passes
    the checks of test_planner_properties.check_plan where the configuration is the paper's."""
    inp, kind, s_gen = case
    inp = dataclasses.replace(inp, held=held)
    event(name)
    try:
        res = plan_quietly(planner(name), inp)
    except InvalidPlanningInput:
        assert kind in ("nonfinite", "negative_v", "far_off")
        return
    for arr in (res.s, res.v, res.a, res.j):
        assert np.all(np.isfinite(arr))
    assert math.isfinite(res.p_risk) and 0.0 <= res.p_risk <= 1.0
    if name == "paper" and not held:
        check_plan(inp, kind, s_gen, record=False)


def test_committed_cav_without_the_comfort_bound_plans():
    """LimitParams(jerk_max=None) (the paper's S_C) with a CAV committed to its merge and a car
    that makes every merge risky: plan() returns a trajectory (it raised TypeError)."""
    p = planner("no_comfort_bound")
    s0 = p.s_stop_ref - 3.0
    x, y = ROUTE.point_at(np.array([s0]))[0]
    yaw = float(ROUTE.heading_at(np.array([s0]))[0])
    ego = EgoState(float(x), float(y), yaw, 8.0, 0.0, 0.0)
    tl = JUNCTION.target_lane.centre
    s_car = JUNCTION.s_exit + JUNCTION.target_offset - 12.0
    cx, cy = tl.point_at(np.array([s_car]))[0]
    car = ObjectState("car", float(cx), float(cy), float(tl.heading_at(np.array([s_car]))[0]),
                      JUNCTION.v_sl, "ego", 0.0)  # fmt: skip
    inp = PlanningInput(ego, (car,), 1.0, 0.0, 0.0)
    x0, _ = p._initial_state(inp)
    assert p.committed(x0, p.prepare(inp).context)
    res = plan_quietly(p, inp)
    assert res.past_pnr and np.all(np.isfinite(res.s))


# --------------------------------------------------------------------------- 2. σ rule


def _first_pass_risk(res) -> dict[int, np.ndarray]:
    return {
        int(c.importance[0]): c.p_risk for c in res.candidates or () if c.pass_name == "algorithm1"
    }


@settings(max_examples=EXAMPLES, **FILTERED)
@given(planning_inputs(False, merge_region=True), st.sampled_from(MONOTONE), st.data())
def test_p_risk_never_falls_when_a_sigma_grows(case, name, data):
    """Grow σ_pos and/or σ_v of one valid object (×1 to ×10⁶, or + up to 100 m) of an ego near
    the yield junction: the p_risk of every candidate (exhaustive evaluation) is at least what it
    was, and a plan that did not enter the priority lane still does not. Only examples with a
    valid object and a candidate with a passageway count."""
    inp, _, _ = case
    valid = [i for i, o in enumerate(inp.objects) if o.is_finite()]
    assume(valid)
    i = data.draw(st.sampled_from(valid))
    o = inp.objects[i]
    grow = data.draw(st.sampled_from(["sigma_pos", "sigma_v", "both"]))
    factor = data.draw(st.floats(1.0, 1e6))
    extra = data.draw(st.floats(0.0, 100.0))
    upd = {}
    if grow in ("sigma_pos", "both"):
        upd["sigma_pos"] = o.sigma_pos * factor + extra
    if grow in ("sigma_v", "both"):
        upd["sigma_v"] = o.sigma_v * factor + extra
    wider = dataclasses.replace(inp, objects=(*inp.objects[:i], dataclasses.replace(o, **upd),
                                              *inp.objects[i + 1 :]))  # fmt: skip
    p = planner(name)
    base = plan_quietly(p, inp, exhaustive=True, keep_candidates=True)
    more = plan_quietly(p, wider, exhaustive=True, keep_candidates=True)
    rb, rm = _first_pass_risk(base), _first_pass_risk(more)
    compared = 0
    for level, pb in rb.items():
        pm = rm.get(level)
        if pm is None or pm.shape != pb.shape:
            continue
        both = np.isfinite(pb) & np.isfinite(pm)
        assert np.all(pm[both] >= pb[both] - 1e-12), (level, np.min(pm[both] - pb[both]))
        compared += int(both.sum())
    assume(compared)
    event("merge" if enters_lane(base) else "no merge")
    if not enters_lane(base) and not base.past_pnr:
        assert not enters_lane(more), (base.behavior, more.behavior)


# --------------------------------------------------------------------------- 3. corruption

BAD = {
    "x": [math.nan, math.inf, -math.inf, 1e12],
    "y": [math.nan, math.inf, 1e12],
    "yaw": [math.nan, math.inf],
    "v": [math.nan, math.inf, -math.inf, 1e12],
    "timestamp": [math.nan, math.inf, -math.inf, "future"],
    "length": [math.nan, 0.0, -1.0, math.inf],
    "width": [math.nan, 0.0, -1.0],
    "sigma_pos": [math.nan, -1.0, math.inf],
    "sigma_v": [math.nan, -1.0, math.inf],
    "coast": [math.nan, -1.0],
    "source": ["radar", None],
    "prediction": ["absolute times", "not at the object"],
}


@settings(max_examples=EXAMPLES, **FILTERED)
@given(planning_inputs(False, merge_region=True), st.sampled_from(MONOTONE), st.data())
def test_a_corrupt_field_never_turns_a_stop_into_a_merge(case, name, data):
    """Corrupt one field of one valid object of an ego near the yield junction: if the plan did
    not enter the priority lane before, it does not now; the object is counted as corrupt or
    unplaced. Only examples with a valid object and a base plan that does not enter the lane
    (and is not committed) count."""
    inp, _, _ = case
    valid = [i for i, o in enumerate(inp.objects) if o.is_finite()]
    assume(valid)
    p = planner(name)
    base = plan_quietly(p, inp)
    assume(not (enters_lane(base) or base.past_pnr))
    i = data.draw(st.sampled_from(valid))
    field = data.draw(st.sampled_from(sorted(BAD)))
    bad = data.draw(st.sampled_from(BAD[field]))
    o = inp.objects[i]
    if bad == "future":
        bad = inp.t_now + 5.0
    elif field == "prediction":
        tp = np.linspace(0.0, 8.0, 5)
        mu = np.full(5, -9e5) if bad == "not at the object" else 100.0 + 10.0 * tp
        bad = LanePrediction(JUNCTION.target_lane.name, tp + (100.0 if "times" in bad else 0.0),
                             mu, np.full(5, 0.5))  # fmt: skip
    worse = dataclasses.replace(o, **{field: bad})
    inp2 = dataclasses.replace(inp, objects=(*inp.objects[:i], worse, *inp.objects[i + 1 :]))
    res = plan_quietly(p, inp2)
    event(f"corrupt {field}")
    assert not enters_lane(res), (field, bad, base.behavior, res.behavior)
    counted = o.id in res.corrupt_objects or o.id in res.unplaced_objects
    dropped = any(o.id in v for v in res.dropped_objects.values())
    # never silently gone (a broken prediction along a lane the object is not on is not used,
    # so it is no corrupt field there)
    assert counted or dropped or field == "prediction"
    if o.id not in sum(base.dropped_objects.values(), ()) and field != "prediction":
        # an object the base used is not dropped for its corrupt field
        assert counted or "external_unused" in res.dropped_objects


def test_a_very_uncertain_car_is_no_free_gap():
    """The reported case: on merge_behind (a gentle stop) car1 with σ_pos = 1000 m made the CAV
    merge (p_risk 0.035); with timestamp NaN, width 0, coast −1 or v NaN it was dropped and the
    CAV merged. Now none of them enters the lane, and each corrupt one is counted."""
    from cavplan.planning.snapshot import SNAPSHOT_DIR, load_snapshot

    snap = load_snapshot(SNAPSHOT_DIR / "merge_behind.yaml")
    j = snap.build_junction()
    inp = snap.to_planning_input(j)
    p = Planner(j)
    assert not enters_lane(plan_quietly(p, inp))
    for field, val in [("sigma_pos", 1000.0), ("sigma_pos", 1e155), ("sigma_pos", 1e300),
                       ("timestamp", math.nan), ("width", 0.0), ("coast", -1.0),
                       ("v", math.nan), ("x", math.nan), ("sigma_v", math.inf)]:  # fmt: skip
        objs = tuple(
            dataclasses.replace(o, **{field: val}) if o.id == "car1" else o for o in inp.objects
        )
        res = plan_quietly(p, dataclasses.replace(inp, objects=objs))
        assert not enters_lane(res), (field, val, res.behavior)
        if field != "sigma_pos":
            assert ("car1" in res.corrupt_objects) or ("car1" in res.unplaced_objects)
