"""Single-track vehicle model of the simulation (issue 3) against closed-form motion."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.vehicle.model import (
    VehicleModel,
    lateral_acceleration,
    min_turning_radius,
    step,
    yaw_rate,
)

P = VehicleModel()


def _run(x0, u, T, dt=0.01):
    x = np.array(x0, dtype=float)
    for _ in range(int(round(T / dt))):
        x = step(x, np.array(u, dtype=float), dt, P)
    return x


@pytest.mark.parametrize(("v", "delta"), [(4.0, 0.2), (8.0, 0.05), (12.0, -0.1)])
def test_steady_cornering_is_the_closed_form_circle(v, delta):
    """Constant v and δ (a = δ_cmd settled): a circle of radius R = l(1 + (v/v_char)²)/|δ|,
    travelled at v — position after 5 s equals the analytic point on that circle."""
    x = _run([0, 0, 0, v, delta, 0], [delta, 0.0], 5.0)
    r = P.wheelbase * (1 + (v / P.v_char) ** 2) / delta  # signed, left positive
    phi = v * 5.0 / r
    expect = np.array([r * np.sin(phi), r * (1 - np.cos(phi))])
    np.testing.assert_allclose(x[:2], expect, atol=1e-6)
    assert x[2] == pytest.approx(phi, abs=1e-9)
    assert lateral_acceleration(v, delta, P) == pytest.approx(v * v / r)
    assert yaw_rate(v, delta, P) == pytest.approx(v / r)


def test_acceleration_lag_is_first_order():
    """a(t) = a_cmd (1 − e^{−t/τ_a}) for a step command; v is its integral (closed form)."""
    T, a_cmd = 1.0, 1.5
    x = _run([0, 0, 0, 5.0, 0, 0], [0.0, a_cmd], T)
    tau = P.tau_a
    assert x[5] == pytest.approx(a_cmd * (1 - np.exp(-T / tau)), abs=1e-7)
    assert x[3] == pytest.approx(5.0 + a_cmd * (T - tau * (1 - np.exp(-T / tau))), abs=1e-7)


def test_steering_rate_and_angle_limits():
    """A steering step larger than the limits: δ grows at most at δ̇_max and stops at δ_max."""
    x = np.array([0, 0, 0, 5.0, 0, 0.0])
    deltas = []
    for _ in range(200):
        x = step(x, np.array([2.0, 0.0]), 0.01, P)
        deltas.append(x[4])
    rates = np.diff(np.concatenate([[0.0], deltas])) / 0.01
    assert np.all(rates <= P.delta_rate_max + 1e-9)
    assert max(deltas) == pytest.approx(P.delta_max)


def test_braking_stops_and_does_not_reverse():
    """Full braking from 5 m/s: v reaches 0 and stays there, the position stops growing."""
    x = _run([0, 0, 0, 5.0, 0, 0], [0.0, -10.0], 5.0)
    assert x[3] == 0.0 and x[5] == 0.0
    y = step(x, np.array([0.0, -10.0]), 0.01, P)
    assert y[0] == pytest.approx(x[0])


def test_batch_equals_single_and_rejects_nan():
    """Vectorised over a batch; a NaN state is an error, not garbage."""
    xs = np.array([[0, 0, 0, 4.0, 0.1, 0], [1, 2, 0.5, 8.0, -0.05, 1.0]])
    us = np.array([[0.1, 0.5], [-0.05, -1.0]])
    batch = step(xs, us, 0.01, P)
    for i in range(2):
        np.testing.assert_allclose(batch[i], step(xs[i], us[i], 0.01, P))
    with pytest.raises(ValueError):
        step(np.array([0, 0, np.nan, 1, 0, 0]), np.zeros(2), 0.01, P)


def test_min_turning_radius_is_the_tightest_circle_driven():
    """At full lock δ_max and walking pace the model drives a circle of radius l/δ_max
    (2.8 m / 0.55 = 5.09 m) up to the (v/v_char)² term; any speed drives a wider one."""
    r_min = min_turning_radius(P)
    assert r_min == pytest.approx(2.8 / 0.55)
    for v in (0.5, 3.0, 8.0):
        x = _run([0, 0, 0, v, P.delta_max, 0], [P.delta_max, 0.0], 2.0)
        # the centre of the circle is (0, R): the distance to it is R
        radius = float(np.hypot(x[0], x[1] - r_min * (1 + (v / P.v_char) ** 2)))
        assert radius == pytest.approx(r_min * (1 + (v / P.v_char) ** 2), rel=1e-6)
        assert radius >= r_min
