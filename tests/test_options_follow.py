"""Behind a lead vehicle on the ego lane (paper Sec. III-C, eq. 4): follow options, N_t = 2."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.planning.planner import Planner
from cavplan.road import load_builtin

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)
L_EGO = PLANNER.config.vehicle.length


def _pose(s: float) -> tuple[float, float, float]:
    x, y = J.ego_route.point_at(np.array([s]))[0]
    return float(x), float(y), float(J.ego_route.heading_at(np.array([s]))[0])


def _input(s_ego: float, v_ego: float, s_lead: float, v_lead: float) -> PlanningInput:
    ego = EgoState(*_pose(s_ego), v_ego, 0.0, 0.0)
    lead = ObjectState("lead", *_pose(s_lead), v_lead, "ego", 0.0, length=4.5)
    return PlanningInput(ego, (lead,), p_rel=0.98, t_now=0.0, external_timestamp=0.0)


@pytest.mark.parametrize(
    ("s_ego", "v_ego", "gap", "v_lead"),
    [(135.0, 4.0, 12.0, 3.0), (138.0, 3.0, 9.0, 2.0), (132.0, 4.2, 15.0, 4.2), (60.0, 8.0, 30, 6)],
)
def test_follow_keeps_behind_the_lead_vehicle(s_ego, v_ego, gap, v_lead):
    """Whatever the planner chooses, the ego's front never reaches the lead vehicle's rear, with
    the lead vehicle moving at constant speed as predicted (hand kinematics, not the planner's
    prediction); in the merge context the options are the follow options (N_t = 2)."""
    s_lead = s_ego + gap
    r = PLANNER.plan(_input(s_ego, v_ego, s_lead, v_lead))
    lead_rear = s_lead + v_lead * r.t - 0.5 * 4.5
    assert np.all(r.s + 0.5 * L_EGO <= lead_rear + 1e-6)
    if r.context == "merge":
        assert r.behavior in ("follow_to_pga", "follow_and_stop", "gentle_stop", "fail_safe",
                              "fail_safe_emergency")  # fmt: skip
        if r.behavior.startswith("follow"):
            assert r.targets.shape == (2, 3)
    else:
        assert r.behavior in ("follow", "lane_keep", "curve", "recovery")


def test_dynamic_speed_limit_behind_the_lead_vehicle():
    """Eq. 4: where the ego is within s⁺ of the predicted lead position its speed does not exceed
    the lead vehicle's; checked on the chosen trajectory with a constant-speed lead."""
    s_ego, v_lead = 60.0, 5.0
    s_lead = s_ego + 25.0
    r = PLANNER.plan(_input(s_ego, 8.0, s_lead, v_lead))
    assert r.behavior != "fail_safe_emergency"
    mu = s_lead + v_lead * r.t
    # s⁺ at equal speeds (hand formula of D_end): reaction distance plus the braking difference
    s_plus = (
        v_lead * PLANNER.config.safety.ego_reaction_time
        + v_lead**2 / (2 * 4.0)
        - v_lead**2 / (2 * PLANNER.config.safety.other_brake_lead)
    )
    close = r.s >= mu - max(s_plus, 0.0)
    assert np.all(r.v[close] <= v_lead + PLANNER.config.limits.v_tolerance + 1e-9)
