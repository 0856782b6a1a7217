"""Baseline tracking controller against closed forms.

Lateral: on a straight road, with a fast actuator, small errors obey the linear ODE
d'' + k_ψ d' + k_d d = 0 in arc length (the law's design equation), whose solution from
(d0, d'0 = 0) is the damped oscillation written below. Longitudinal: a constant-acceleration
plan is followed, with the actuator lag compensated by the lead, within centimetres.
"""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.control.baseline import BaselineParams, acceleration_command, steering_command
from cavplan.road.junction import load_builtin
from cavplan.road.path import wrap_angle
from cavplan.vehicle.model import VehicleModel, param_vector, step_fast

J = load_builtin("occluded_yield_junction")
ROUTE = J.ego_route


def _lateral_run(d0: float, v: float, model: VehicleModel, p: BaselineParams, s0=5.0, n=1500):
    xy = ROUTE.point_at(np.array([s0]))[0]
    psi = float(ROUTE.heading_at(np.array([s0]))[0])
    normal = np.array([-np.sin(psi), np.cos(psi)])
    x = np.array([*(xy + d0 * normal), psi, v, 0.0, 0.0])
    vp = param_vector(model)
    s_prev, out = s0, []
    for _ in range(n):
        s, d = ROUTE.to_frenet_near(x[:2], s_prev)
        s_prev = s
        dpsi = float(wrap_angle(x[2] - np.interp(s, ROUTE.s, ROUTE.heading)))
        out.append((s, d))
        delta = steering_command(s, d, dpsi, float(x[3]), ROUTE, model, p)
        x = step_fast(x, np.array([delta, 0.0]), 0.01, vp)
    return np.array(out)


@pytest.mark.parametrize("d0", [0.1, -0.2, 0.3])
def test_straight_road_error_decays_like_the_design_ode(d0):
    p = BaselineParams()
    # a fast actuator (τ = 10 ms: one physics step, still within RK4's stability region)
    fast = VehicleModel(tau_delta=0.01, delta_rate_max=50.0, tau_a=0.01, v_char=1e6)
    res = _lateral_run(d0, 5.0, fast, p)
    u = res[:, 0] - res[0, 0]
    wn = np.sqrt(p.k_d)
    zeta = p.k_psi / (2.0 * wn)
    assert zeta < 1.0  # the default gains are under-damped
    wd = wn * np.sqrt(1.0 - zeta**2)
    d_ref = d0 * np.exp(-zeta * wn * u) * (np.cos(wd * u) + zeta * wn / wd * np.sin(wd * u))
    assert np.max(np.abs(res[:, 1] - d_ref)) <= 0.05 * abs(d0)
    assert abs(res[-1, 1]) < 0.01 * abs(d0)


def test_s_curve_is_tracked_within_centimetres_at_the_curve_speed():
    """Default actuator lag and rate limit, 4.2 m/s through the S-curve (its speed limit):
    the reference point stays within 0.15 m of the route."""
    res = _lateral_run(0.0, 4.2, VehicleModel(), BaselineParams(), s0=110.0, n=1400)
    assert res[-1, 0] > J.s_exit + 5.0
    assert np.max(np.abs(res[:, 1])) < 0.15


def test_longitudinal_loop_matches_an_independent_integration():
    """Plan with a ramp to 0.8 m/s² (a replanned trajectory starting from a = 0). The same
    loop — a_cmd = a_plan(t + lead) + k_v (v_plan − v) + k_s (s_plan − s), first-order drive
    lag τ_a — integrated by scipy's adaptive RK45 as an ODE must give the state the simulator
    (controller at 100 Hz, compiled RK4 vehicle) reaches after 3 s."""
    from scipy.integrate import solve_ivp

    model, p = VehicleModel(), BaselineParams()
    t = np.linspace(0.0, 10.0, 101)
    a_plan = np.full_like(t, 0.8)
    a_plan[0] = 0.0
    v_plan = 3.0 + np.concatenate([[0.0], np.cumsum(0.5 * (a_plan[1:] + a_plan[:-1]) * 0.1)])
    s_plan = 50.0 + np.concatenate([[0.0], np.cumsum(0.5 * (v_plan[1:] + v_plan[:-1]) * 0.1)])
    xy = ROUTE.point_at(np.array([50.0]))[0]
    x = np.array([xy[0], xy[1], np.pi / 2, 3.0, 0.0, 0.0])
    vp = param_vector(model)
    dt = 0.01
    for k in range(300):
        s = 50.0 + (x[1] - xy[1])  # straight northwards
        a_cmd = acceleration_command(k * dt, s, float(x[3]), t, s_plan, v_plan, a_plan, p)
        x = step_fast(x, np.array([0.0, a_cmd]), dt, vp)

    # integrate step by step with the held command (the controller samples at 100 Hz)
    y = np.array([50.0, 3.0, 0.0])
    for k in range(300):
        a_cmd = (np.interp(k * dt + p.a_lead, t, a_plan)
                 + p.k_v * (np.interp(k * dt, t, v_plan) - y[1])
                 + p.k_s * (np.interp(k * dt, t, s_plan) - y[0]))  # fmt: skip
        sol = solve_ivp(
            lambda tt, z, u=a_cmd: [z[1], z[2], (u - z[2]) / model.tau_a],
            (0.0, dt), y, rtol=1e-10, atol=1e-12,
        )  # fmt: skip
        y = sol.y[:, -1]
    assert 50.0 + (x[1] - xy[1]) == pytest.approx(y[0], abs=1e-6)
    assert x[3] == pytest.approx(y[1], abs=1e-6)
    assert x[5] == pytest.approx(y[2], abs=1e-6)
    # and the plan is tracked: within 0.15 m and 0.1 m/s after 3 s despite the 0.25 s lag
    assert abs(y[0] - np.interp(3.0, t, s_plan)) < 0.15
    assert abs(y[1] - np.interp(3.0, t, v_plan)) < 0.1
