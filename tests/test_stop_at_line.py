"""Stopping at the yield line from slow, creeping states (closed-loop arrival and start-off).

Independent truth: kinematics. A main-road car 30 m before the merge point at v_sl makes every
merge too risky. Before the point of no return (the emergency brake ends before the line plus
its tolerance) the planner must stop there: the trajectory comes to rest, never reverses and
ends before the line. With a margin of 5 cm to that point a regular stop (gentle or fail-safe,
not the emergency brake) must be found.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.longitudinal.candidates import emergency_brake
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.safety.iss import STOP_TOLERANCE

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)
LINE = PLANNER.s_stop_ref + STOP_TOLERANCE


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    st.floats(PLANNER.s_stop_ref - 0.6, LINE),
    st.floats(0.0, 1.5),
    st.floats(-1.5, 1.5),
)
def test_slow_states_at_the_line_stop_before_it(s0, v0, a0):
    lim = PLANNER.config.limits
    x0 = np.array([s0, v0, a0])
    s_brake = float(emergency_brake(x0, PLANNER.t, lim.a_min, lim.jerk_emergency)[0][-1])
    if s_brake > LINE:
        return  # past the point of no return: covered by test_committed.py
    xy = J.ego_route.point_at(np.array([s0]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s0]))[0])
    car = ObjectState("car", -30.0, -1.75, 0.0, J.v_sl, "external", 0.0, sigma_pos=0.3)
    inp = PlanningInput(EgoState(float(xy[0]), float(xy[1]), yaw, v0, a0, 0.0), (car,), 0.99,
                        0.0, 0.0)  # fmt: skip
    res = PLANNER.plan(inp)
    assert res.behavior in ("gentle_stop", "fail_safe", "fail_safe_emergency")
    assert np.all(res.v >= -lim.v_negative_tolerance)
    assert res.v[-1] <= 1e-6 and res.s[-1] <= LINE + 1e-6
    if s_brake < LINE - 0.05:
        assert res.behavior != "fail_safe_emergency", (s0, v0, a0, s_brake, res.rejections)
