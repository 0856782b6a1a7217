"""Property tests of the whole planner (Algorithm 1) on random and absurd planning inputs.

Hypothesis draws the ego anywhere on the built-in junction's route (biased towards the yield
junction), 0-6 objects on the target lane, the opposite lane, the ego lane or anywhere, with
random sources, ages (stale, fresh, future), predictions, reliabilities and external-source
states, plus absurd values (NaN/inf fields, NaN p_rel, huge speeds). The truths are the
constraints of paper eq. 11 as stated in docs/design.md §2 and planning/constraints.py, checked
here on the returned arrays point by point: the speed-limit profile is rebuilt in this file from the
route's curvature samples (validated against hand values in test_safety.py), and the emergency
fallback is checked against its physical contract (it only brakes).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cavplan.config import PlannerConfig, SamplingParams
from cavplan.context.speed_limits import constant_curve_profile
from cavplan.environment.objects import EgoState, LanePrediction, ObjectState, PlanningInput
from cavplan.planning.planner import InvalidPlanningInput, Planner
from cavplan.road import load_builtin

JUNCTION = load_builtin("occluded_yield_junction")
CONFIG = PlannerConfig()
PLANNER = Planner(JUNCTION, CONFIG)
# denser sampling: enough risk-evaluated merge candidates (> one chunk of 64) for the cost
# pruning to cut in, which the default density rarely produces
DENSE = Planner(
    JUNCTION,
    PlannerConfig(sampling=SamplingParams(merge_v_pnr=8, merge_v_pga=6, merge_times=12)),
)
ROUTE = JUNCTION.ego_route
TARGET = JUNCTION.target_lane.centre
OPPOSITE = JUNCTION.opposite_lane.centre
LIM = CONFIG.limits
V_MAX, _ = constant_curve_profile(
    ROUTE.s, JUNCTION.v_sl, ROUTE.kappa, LIM.a_perp_max, merge_gap=10.0
)
from cavplan.planning.constraints import speed_grace  # noqa: E402  (the definition of the ramp)

ABSURD = [math.nan, math.inf, -math.inf, 1e12, -1e12]

SETTINGS = dict(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def unit(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


# --------------------------------------------------------------------------- strategies


@st.composite
def ego_states(draw, allow_invalid: bool = True, merge_region: bool = False):
    """(EgoState, t_now, kind, s_on_route): kind in normal | nonfinite | negative_v | far_off."""
    kinds = ["normal"] * 17 + (["nonfinite", "negative_v", "far_off"] if allow_invalid else [])
    kind = draw(st.sampled_from(kinds))
    s = draw(st.one_of(unit(0.0, ROUTE.length - 1e-6), unit(115.0, 175.0)))
    if merge_region:
        s = draw(unit(JUNCTION.s_stop - 22.0, JUNCTION.s_pga))
    d = draw(unit(-1.5, 1.5))
    if kind == "far_off":
        d = draw(st.sampled_from([-1.0, 1.0])) * draw(unit(15.0, 300.0))
    x, y = (float(c) for c in ROUTE.from_frenet(np.array([s]), np.array([d]))[0])
    yaw = float(ROUTE.heading_at(np.array([s]))[0]) + draw(unit(-0.3, 0.3))
    v = draw(unit(0.0, 12.0))
    a = draw(st.one_of(unit(-5.0, 3.0), unit(-0.3, 0.3)))
    t_now = draw(unit(0.0, 1e4))
    if kind == "negative_v":
        v = -draw(unit(1e-3, 50.0))
    vals = dict(x=x, y=y, yaw=yaw, v=v, a=a)
    if kind == "nonfinite":
        field = draw(st.sampled_from([*vals, "t_now"]))
        bad = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        if field == "t_now":
            t_now = bad
        else:
            vals[field] = bad
    return EgoState(**vals, timestamp=t_now), t_now, kind, s


@st.composite
def objects(draw, t_now: float, idx: int):
    place = draw(st.sampled_from(["target", "target", "opposite", "ego_lane", "anywhere"]))
    lateral = draw(unit(-1.2, 1.2))
    if place == "target":
        s = draw(unit(0.0, TARGET.length))
        path = TARGET
    elif place == "opposite":
        s = draw(unit(0.0, OPPOSITE.length))
        path = OPPOSITE
    elif place == "ego_lane":
        s = draw(unit(0.0, ROUTE.length))
        path = ROUTE
    if place == "anywhere":
        x, y = draw(unit(-250.0, 200.0)), draw(unit(-200.0, 50.0))
        yaw = draw(unit(-math.pi, math.pi))
    else:
        x, y = (float(c) for c in path.from_frenet(np.array([s]), np.array([lateral]))[0])
        yaw = float(path.heading_at(np.array([s]))[0]) + draw(unit(-0.6, 0.6))
        if draw(st.integers(0, 9)) == 0:
            yaw += math.pi  # wrong way
    speed = draw(st.one_of(unit(0.0, 15.0), unit(0.0, 15.0), unit(15.0, 1e8)))
    prediction = None
    if place == "target" and draw(st.booleans()):
        n = draw(st.integers(2, 12))
        horizon = draw(unit(0.5, 12.0))
        tp = np.linspace(0.0, horizon, n)
        prediction = LanePrediction(
            lane=draw(st.sampled_from([JUNCTION.target_lane.name, "ego", "unknown"])),
            t=tp,
            mu=s + speed * tp,
            sigma=draw(unit(0.05, 3.0)) + draw(unit(0.0, 1.0)) * tp,
        )
    fields = dict(
        x=x,
        y=y,
        yaw=yaw,
        v=speed,
        timestamp=t_now + draw(unit(-1.5, 0.3)),
        length=draw(unit(2.0, 15.0)),
        width=draw(unit(1.0, 3.0)),
        sigma_pos=draw(unit(0.0, 5.0)),
        sigma_v=draw(unit(0.0, 3.0)),
    )
    if draw(st.integers(0, 7)) == 0:  # absurd field values
        field = draw(st.sampled_from(sorted(fields)))
        fields[field] = draw(st.sampled_from([*ABSURD, -1.0, 0.0]))
    if prediction is not None and draw(st.integers(0, 5)) == 0:
        prediction = LanePrediction(
            prediction.lane, prediction.t, np.full(prediction.t.size, math.nan), prediction.sigma
        )
    return ObjectState(
        id=f"obj{idx}",
        source=draw(st.sampled_from(["ego", "external"])),
        cls=draw(st.sampled_from(["car", "truck", "bicycle"])),
        prediction=prediction,
        **fields,
    )


@st.composite
def planning_inputs(draw, allow_invalid: bool = True, merge_region: bool = False):
    ego, t_now, kind, s = draw(ego_states(allow_invalid, merge_region))
    t_ref = t_now if math.isfinite(t_now) else 0.0
    n_obj = draw(st.integers(0, 6))
    objs = tuple(draw(objects(t_ref, i)) for i in range(n_obj))
    p_rel = draw(st.one_of(unit(0.0, 1.0), unit(0.9, 1.0), st.sampled_from([*ABSURD, -0.5, 1.5])))
    ext = draw(
        st.one_of(
            st.none(),
            unit(-1.5, 0.2).map(lambda dt: t_ref + dt),
            st.sampled_from([math.nan, math.inf]),
        )
    )
    inp = PlanningInput(ego=ego, objects=objs, p_rel=p_rel, t_now=t_now, external_timestamp=ext)
    return inp, kind, s


# --------------------------------------------------------------------------- the property


def check_plan(
    inp: PlanningInput, kind: str, s_gen: float, record: bool = True, planner: Planner = PLANNER
):
    """Plan and check the result; returns it (or None if the input was rejected)."""
    try:
        res = planner.plan(inp)
    except InvalidPlanningInput:
        if record:
            event("rejected")
        assert kind in ("nonfinite", "negative_v", "far_off"), f"rejected a {kind} ego"
        return None
    assert kind != "nonfinite", "a non-finite ego state was planned from"
    if record:
        event(f"{res.context}/{res.behavior}")
    g = PLANNER.t.size
    for name in ("t", "s", "v", "a", "j"):
        arr = getattr(res, name)
        assert arr.shape == (g,), name
        assert np.all(np.isfinite(arr)), name
    if kind == "normal":
        assert res.s[0] == pytest.approx(s_gen, abs=1e-6)
    else:
        s_proj, _ = ROUTE.to_frenet(np.array([[inp.ego.x, inp.ego.y]]))
        assert res.s[0] == pytest.approx(float(s_proj[0]), abs=1e-6)
    v0 = max(inp.ego.v, 0.0)
    a0 = min(max(inp.ego.a, LIM.a_min), LIM.a_max)
    assert res.v[0] == pytest.approx(v0, abs=1e-9)
    t = PLANNER.t
    if res.behavior == "fail_safe_emergency":
        assert not res.feasible
        assert np.all(res.a >= LIM.a_min - 1e-9)
        assert np.all(res.a <= max(a0, 0.0) + 1e-9)
        assert np.all(res.v >= 0.0)
        # it only brakes: once a positive a0 is ramped down (jerk limit), v never increases
        braking = t >= max(a0, 0.0) / LIM.jerk_emergency - 1e-12
        assert np.all(np.diff(res.v[braking]) <= 1e-12)
        assert np.all(res.v <= v0 + max(a0, 0.0) ** 2 / (2 * LIM.jerk_emergency) + 1e-9)
        return res
    assert res.feasible
    assert np.all(res.a >= LIM.a_min - 1e-6) and np.all(res.a <= LIM.a_max + 1e-6)
    assert np.all(res.v >= -0.05)
    v_lim = V_MAX(res.s)
    excess = max(0.0, v0 - float(V_MAX(np.array([res.s[0]]))[0]))
    grace = speed_grace(t, excess)
    bad = np.flatnonzero(res.v > v_lim + 0.05 + grace)
    assert bad.size == 0, (res.behavior, t[bad], res.s[bad], res.v[bad], v_lim[bad])
    assert math.isfinite(res.p_risk) and 0.0 <= res.p_risk <= 1.0
    assert res.risk_relaxed or res.p_risk <= CONFIG.risk.p_risk_max + 1e-12
    return res


@settings(max_examples=1000, **SETTINGS)
@given(planning_inputs())
def test_plan_always_returns_a_valid_trajectory(case):
    """plan() raises InvalidPlanningInput only for a non-finite / negative-speed / far-off ego;
    otherwise every returned trajectory is finite on the grid, starts at the ego, and satisfies
    a_min ≤ a ≤ a_max, v ≥ 0, v ≤ v_max(s) (+ grace ramp) and p_risk ≤ p_risk,max at every grid
    point — or is the emergency brake, which only decelerates."""
    check_plan(*case)


@settings(max_examples=250, **SETTINGS)
@given(
    st.one_of(planning_inputs(allow_invalid=False), planning_inputs(False, merge_region=True)),
    st.sampled_from(["default", "dense"]),
)
def test_cost_pruning_is_exact(case, which):
    """exhaustive=True (risk of every candidate) and the pruned default choose the same
    behaviour with the same cost: pruning by the risk-free cost lower bound is exact."""
    inp, kind, s_gen = case
    planner = PLANNER if which == "default" else DENSE
    fast = check_plan(inp, kind, s_gen, planner=planner)
    full = planner.plan(inp, exhaustive=True)
    assert fast is not None
    if "pruned_by_cost" in fast.rejections:
        event("pruning happened")
    assert full.behavior == fast.behavior
    assert full.cost == pytest.approx(fast.cost, rel=1e-12, abs=1e-12)
    assert full.p_risk == pytest.approx(fast.p_risk, abs=1e-12)


def test_cost_pruning_is_exact_where_it_prunes():
    """Seeded merge-region inputs on the dense planner: pruning really cuts candidates (≥ 20 of
    120 cycles) and each pruned cycle equals the exhaustive one (behaviour, cost, trajectory)."""
    rng = np.random.default_rng(11)
    pruned = 0
    for _ in range(120):
        s0 = rng.uniform(JUNCTION.s_stop - 22.0, JUNCTION.s_pga)
        x, y = ROUTE.point_at(np.array([s0]))[0]
        yaw = float(ROUTE.heading_at(np.array([s0]))[0])
        ego = EgoState(float(x), float(y), yaw, float(rng.uniform(0, 9)), float(rng.uniform(-1, 1)))
        inp = PlanningInput(ego=ego, p_rel=float(rng.uniform(0.95, 1)), external_timestamp=0.0)
        fast = DENSE.plan(inp)
        if "pruned_by_cost" not in fast.rejections:
            continue
        pruned += 1
        full = DENSE.plan(inp, exhaustive=True)
        assert full.behavior == fast.behavior
        assert full.cost == pytest.approx(fast.cost, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(full.s, fast.s, atol=1e-9)
    assert pruned >= 20


@settings(max_examples=80, **SETTINGS)
@given(
    ego_states(allow_invalid=False),
    st.sampled_from(["x", "y", "yaw", "v", "a", "t_now"]),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_non_finite_ego_raises_invalid_planning_input(ego_case, field, bad):
    """Any NaN/inf in the ego state or the clock raises InvalidPlanningInput, nothing else."""
    ego, t_now, _, _ = ego_case
    vals = dict(x=ego.x, y=ego.y, yaw=ego.yaw, v=ego.v, a=ego.a)
    if field == "t_now":
        t_now = bad
    else:
        vals[field] = bad
    inp = PlanningInput(ego=EgoState(**vals, timestamp=ego.timestamp), t_now=t_now)
    with pytest.raises(InvalidPlanningInput):
        PLANNER.plan(inp)


def test_examples_reach_the_interesting_branches():
    """Sanity of the generator: merging, stopping and fallback situations all occur."""
    rng = np.random.default_rng(7)
    behaviours = set()
    for s in np.linspace(100.0, 170.0, 36):
        x, y = ROUTE.point_at(np.array([s]))[0]
        yaw = float(ROUTE.heading_at(np.array([s]))[0])
        inp = PlanningInput(
            ego=EgoState(float(x), float(y), yaw, float(rng.uniform(0, 9)), 0.0),
            p_rel=1.0,
            external_timestamp=0.0,
        )
        behaviours.add(check_plan(inp, "normal", float(s), record=False).behavior)
    assert "fail_safe_emergency" in behaviours
    assert len(behaviours) >= 3


# --------------------------------------------------------------------------- completeness


def admissible_witness(s0, v0, a0, a_target, v_goal, jerk=10.0, dt=1e-3):
    """A hand-built trajectory: ramp a to a_target (|jerk| ≤ 10), hold it until v nears v_goal,
    ramp a back to 0 and hold the speed. Euler-integrated on a 1 ms grid, sampled on the
    planner grid."""
    n = int(round(PLANNER.t[-1] / dt))
    s, v, a = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    s[0], v[0], a[0] = s0, v0, a0
    direction = -np.sign(a_target)
    for i in range(n):
        margin = a[i] ** 2 / (2 * jerk)
        a_des = a_target if (v[i] - v_goal) * direction > margin else 0.0
        a[i + 1] = a[i] + np.clip(a_des - a[i], -jerk * dt, jerk * dt)
        v[i + 1] = v[i] + 0.5 * (a[i] + a[i + 1]) * dt
        s[i + 1] = s[i] + 0.5 * (v[i] + v[i + 1]) * dt
    k = np.round(PLANNER.t / dt).astype(int)
    return s[k], v[k], a[k]


def satisfies_constraints(s, v, a, v0) -> bool:
    """Eq. 11 on the grid with the tolerances and the grace ramp of planning/constraints.py."""
    t = PLANNER.t
    grace = speed_grace(t, max(0.0, v0 - float(V_MAX(np.array([s[0]]))[0])))
    return bool(
        np.all(a >= LIM.a_min)
        and np.all(a <= LIM.a_max)
        and np.all(v >= 0.0)
        and np.all(v <= V_MAX(s) + LIM.v_tolerance + grace)
    )


# (s0, v0, a0) of an ego on the empty road, and (a_target, v_goal) of an admissible witness
COMPLETENESS_CASES = [
    pytest.param(200.0, 0.0, 0.0, 1.0, 3.0, id="standstill-main-road"),
    pytest.param(20.0, 2.0, 0.0, 1.0, 4.0, id="slow-minor-road"),
    pytest.param(250.0, 3.7, -1.6, 1.0, 0.0, id="decelerating-main-road"),
    pytest.param(8.5, 9.0, -0.7, -2.0, 8.2, id="slightly-above-limit"),
    pytest.param(7.5, 8.1, 2.0, -1.0, 8.2, id="accelerating-near-limit"),
    pytest.param(110.7, 7.7, -1.95, -3.0, 4.15, id="approaching-s-curve"),
    pytest.param(100.0, 0.0, 0.0, 1.0, 3.0, id="standstill-before-s-curve"),
]


@pytest.mark.parametrize(("s0", "v0", "a0", "a_target", "v_goal"), COMPLETENESS_CASES)
def test_completeness_witnesses_are_admissible(s0, v0, a0, a_target, v_goal):
    """The hand-built witnesses of the next test satisfy every constraint (so a valid option
    exists); the context has no yield line there, so p_risk = 0 for any trajectory."""
    s, v, a = admissible_witness(s0, v0, a0, a_target, v_goal)
    assert satisfies_constraints(s, v, a, v0)
    ctx = next(c for c in PLANNER.contexts if c.contains(s0))
    assert ctx.constraints.s_stop is None


def _plan_on_route(s0, v0, a0):
    x, y = ROUTE.point_at(np.array([s0]))[0]
    yaw = float(ROUTE.heading_at(np.array([s0]))[0])
    ego = EgoState(float(x), float(y), yaw, v0, a0)
    return PLANNER.plan(PlanningInput(ego=ego, p_rel=1.0, external_timestamp=0.0))


@pytest.mark.parametrize(("s0", "v0", "a0", "a_target", "v_goal"), COMPLETENESS_CASES)
def test_no_emergency_brake_when_an_admissible_trajectory_exists(s0, v0, a0, a_target, v_goal):
    """Empty road, ego within its limits: a valid option exists (witness above), so Algorithm 1
    must not fall back to the emergency brake."""
    res = _plan_on_route(s0, v0, a0)
    assert res.behavior != "fail_safe_emergency", res.rejections
