"""Stopping at the yield line from slow, creeping states (closed-loop arrival and start-off).

Independent truth: kinematics. A main-road car 30 m before the merge point at v_sl makes every
merge too risky. Before the point of no return (the emergency brake ends before the line plus
its tolerance) the planner must stop there: the trajectory comes to rest, never reverses and
ends before the line, and its acceleration stays within the limits between the 0.1 s grid
points too (re-solved on a 2 ms grid). With a margin of 5 cm to that point a regular stop
(gentle or fail-safe, not the emergency brake) must be found.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.longitudinal.candidates import emergency_brake
from cavplan.longitudinal.ocp import segment_state, solve_segments
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.safety.iss import STOP_TOLERANCE

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)
LINE = PLANNER.s_stop_ref + STOP_TOLERANCE


def _fine_acceleration_ok(res, x0, lim) -> bool:
    """a(t) of the chosen stop on a 2 ms grid, re-solved from x0 and its target with the OCP's
    segment formulas (a stop has one target): within [a_min, max(a_max, a0)] and v ≥ −tol
    everywhere (up to small tolerances), not only at the planner's 0.1 s grid points."""
    xf = np.asarray(res.targets[0], dtype=float)
    T = float(res.target_times[0])
    c = solve_segments(x0, xf, np.array(T), PLANNER.config.cost.w_t)
    tau = np.linspace(0.0, T, 1 + int(np.ceil(T / 0.002)))
    _, v, a, _ = segment_state(x0, c, tau, PLANNER.config.cost.w_t, T=np.array(T))
    # between the grid points the quintic may exceed the grid tolerances slightly (mm/s,
    # cm/s²), never by the tens of m/s² of a one-step stop from speed
    return bool(
        np.all(a >= lim.a_min - 0.1)
        and np.all(a <= max(lim.a_max, x0[2]) + 0.1)
        and np.all(v >= -0.01)
    )


@settings(max_examples=400, deadline=None, derandomize=True)
@given(
    st.floats(PLANNER.s_stop_ref - 0.6, LINE),
    st.floats(0.0, 5.0),
    st.floats(-1.5, 2.0),
)
def test_slow_states_at_the_line_stop_before_it(s0, v0, a0):
    lim = PLANNER.config.limits
    x0 = np.array([s0, v0, a0])
    s_brake = float(emergency_brake(x0, PLANNER.t, lim.a_min, lim.jerk_emergency)[0][-1])
    xy = J.ego_route.point_at(np.array([s0]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s0]))[0])
    car = ObjectState("car", -30.0, -1.75, 0.0, J.v_sl, "external", 0.0, sigma_pos=0.3)
    inp = PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, v0, a0, 0.0), (car,), 0.99,
                        0.0, 0.0)  # fmt: skip
    res = PLANNER.plan(inp)
    stops = ("gentle_stop", "fail_safe", "fail_safe_emergency")
    if s_brake > PLANNER.s_hold_ref:  # past the point of no return: a stop if a real one
        assert res.past_pnr
        if res.behavior not in stops[:2]:
            return  # a merge, or the emergency brake (which cannot end before the line here)
    elif s_brake > LINE:  # can no longer stop at the line, but still short of the lane: it stops
        assert not res.past_pnr and res.behavior in stops and not res.risk_relaxed
        assert res.v[-1] <= 1e-6 and res.s[-1] <= PLANNER.s_hold_ref + 1e-6
        return
    assert res.behavior in stops
    assert np.all(res.v >= -lim.v_negative_tolerance)
    assert res.v[-1] <= 1e-6 and res.s[-1] <= LINE + 1e-6
    if res.behavior != "fail_safe_emergency":  # the quintic's a(t) between the grid points too
        x_start = np.array([s0, v0, max(a0, 0.0) if v0 <= 1e-3 else a0])
        assert _fine_acceleration_ok(res, x_start, lim), (s0, v0, a0, res.targets,
                                                          res.target_times)  # fmt: skip
    if s_brake < LINE - 0.05:
        assert res.behavior != "fail_safe_emergency", (s0, v0, a0, s_brake, res.rejections)
