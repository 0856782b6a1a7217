"""Replanning in a loop with ideal tracking: the CAV executes one grid step (0.1 s) of each
plan and plans again from the state it reached. This checks what a single cycle cannot: that
the decisions of consecutive cycles fit together (no livelock, no emergency braking on a free
road, the fail-safe only when needed)."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.planning.planner import Planner
from cavplan.road import load_builtin

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)


def _cars(*spec: tuple[float, float]):
    """Cars at target-lane s₀ [m] with constant speed v [m/s], seen by the external source."""
    centre = J.target_lane.centre

    def objects(t: float) -> tuple[ObjectState, ...]:
        out = []
        for i, (s_target0, v) in enumerate(spec):
            s = s_target0 + v * t
            if 0.0 < s < centre.length - 1.0:
                x, y = centre.point_at(np.array([s]))[0]
                yaw = float(centre.heading_at(np.array([s]))[0])
                out.append(ObjectState(f"car{i}", float(x), float(y), yaw, v, "external", t))
        return tuple(out)

    return objects


def _car(s_target0: float, v: float):
    return _cars((s_target0, v))


def replan(s0, v0, objects=lambda t: (), p_rel=0.98, horizon=40.0, a0=0.0):
    """(t, s, v, a, behaviour) per cycle until 20 m past the PGA or the time is up."""
    s, v, a = s0, v0, a0
    out = []
    for k in range(int(horizon / 0.1)):
        t = k * 0.1
        x, y = J.ego_route.point_at(np.array([s]))[0]
        yaw = float(J.ego_route.heading_at(np.array([s]))[0])
        inp = PlanningInput(EgoState(float(x), float(y), yaw, v, a, t), objects(t), p_rel, t, t)
        r = PLANNER.plan(inp)
        out.append((t, s, v, a, r.behavior))
        s, v, a = float(r.s[1]), float(r.v[1]), float(r.a[1])
        if s > J.s_pga + 20.0:
            break
    return out


def _t_pga(hist):
    return next(h[0] for h in hist if h[1] >= J.s_pga)


def test_free_road_merges_without_emergency_or_standstill():
    """Empty main road, external perception: from the approach to the main road with no
    emergency braking, never at rest, and the executed a and v stay within the limits."""
    hist = replan(0.0, 8.0)
    behaviours = {h[4] for h in hist}
    assert "fail_safe_emergency" not in behaviours
    assert hist[-1][1] > J.s_pga
    assert min(h[2] for h in hist) > 3.0
    assert all(-4.0 - 1e-6 <= h[3] <= 2.0 + 1e-6 for h in hist)
    in_curve = [h[2] for h in hist if 121.0 <= h[1] <= J.s_exit]
    assert max(in_curve) <= np.sqrt(1.45 * 12.5) + 0.05


def test_unreliable_external_source_slows_at_the_line_then_merges():
    """p_rel below the threshold: the CAV relies on its own sensors, slows down towards the yield
    line until it can see past the house, and merges later than with the external source."""
    free = replan(120.0, 4.2)
    blind = replan(120.0, 4.2, p_rel=0.6)
    assert "fail_safe_emergency" not in {h[4] for h in blind}
    assert _t_pga(blind) > _t_pga(free) + 1.0
    near_line = [h[2] for h in blind if abs(h[1] - PLANNER.s_stop_ref) < 3.0]
    assert min(near_line) < 2.0


@pytest.mark.parametrize("s_target0", [115.0, 125.0, 135.0])
def test_car_in_the_conflict_window_is_let_through(s_target0):
    """A car on the main road that would reach the PGA together with the undisturbed CAV (hand
    kinematics: (s_PGA + offset − s₀)/v within 2 s of the free arrival): the CAV gives way — it
    reaches the PGA only after the car has passed it, later than on the free road."""
    v = 8.0
    t_free = _t_pga(replan(120.0, 4.2))
    t_car_pga = (J.s_pga + J.target_offset - s_target0) / v
    assert abs(t_car_pga - t_free) < 2.5  # the scenario really is a conflict
    hist = replan(120.0, 4.2, _car(s_target0, v))
    assert "fail_safe_emergency" not in {h[4] for h in hist}
    assert _t_pga(hist) > t_car_pga
    assert _t_pga(hist) > t_free


@pytest.mark.parametrize(
    ("s0", "v0", "a0", "cars"),
    [
        pytest.param(108.68, 8.02, 0.0, (), id="just-before-the-curve-at-v_sl"),
        pytest.param(11.35, 2.0, -3.13, (), id="strong-initial-deceleration"),
        pytest.param(119.03, 4.30, -3.02, (), id="decelerating-into-the-curve"),
        pytest.param(157.3, 0.0, 0.0, (), id="at-rest-just-before-the-exit"),
        pytest.param(
            70.17, 5.87, 0.0, ((-29.0, 4.76), (62.9, 5.19), (75.3, 6.75)), id="waiting-in-traffic"
        ),
    ],
)
def test_no_emergency_brake_in_situations_found_by_review(s0, v0, a0, cars):
    """States a closed-loop sweep once drove into the emergency brake (or a standstill that
    never ended) although valid options existed; the loop must now reach the main road."""
    hist = replan(s0, v0, _cars(*cars), p_rel=0.99, a0=a0)
    assert "fail_safe_emergency" not in {h[4] for h in hist}
    assert hist[-1][1] > J.s_pga
