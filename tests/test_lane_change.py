"""The lane-change kinematics (cavplan.sim.lane_change) against hand-computed truth."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.sim.lane_change import (
    lateral_fraction,
    lateral_offset,
    max_lateral_speed,
    pose_between,
)


def test_profile_endpoints_and_midpoint():
    """w = 0 up to the start and 1 from the end on, with zero rate there; w(½) = ½ by the
    symmetry 10/8 − 15/16 + 6/32 = 0.5; w(¼) = 10/64 − 15/256 + 6/1024 = 106/1024."""
    t = np.array([-1.0, 2.0, 3.0, 4.0, 6.0, 9.0])
    w, rate = lateral_fraction(t, 2.0, 4.0)
    np.testing.assert_allclose(w, [0.0, 0.0, 106.0 / 1024.0, 0.5, 1.0, 1.0], atol=1e-15)
    # dw/dt = 30 τ²(1 − τ)²/T: 0 at the ends, 30·(1/16)(9/16)/4 at τ = ¼, 30/16/4 at τ = ½
    np.testing.assert_allclose(rate, [0, 0, 30 * 9 / 256 / 4, 30 / 16 / 4, 0, 0], atol=1e-15)


def test_profile_monotone_and_peak_lateral_speed():
    """The offset moves monotonically from d_from to d_to; its largest speed is the closed form
    (15/8)|Δd|/T at mid-change, and the rate is the derivative of the offset."""
    t = np.linspace(0.0, 4.0, 40001)
    d, dd = lateral_offset(t, 0.0, 4.0, -1.75, 1.81)  # Δd = 3.56 m over 4 s
    assert d[0] == pytest.approx(-1.75) and d[-1] == pytest.approx(1.81)
    assert np.all(np.diff(d) >= 0.0)
    peak = 15.0 / 8.0 * 3.56 / 4.0  # 1.66875 m/s
    assert max_lateral_speed(3.56, 4.0) == pytest.approx(peak)
    assert max_lateral_speed(-3.56, 4.0) == pytest.approx(peak)
    assert float(np.max(dd)) == pytest.approx(peak, rel=1e-9)
    assert t[np.argmax(dd)] == pytest.approx(2.0, abs=1e-3)
    np.testing.assert_allclose(np.gradient(d, t)[1:-1], dd[1:-1], atol=1e-6)
    # the other way round: monotonically decreasing, same peak speed
    d2, dd2 = lateral_offset(t, 0.0, 4.0, 1.81, -1.75)
    assert np.all(np.diff(d2) <= 0.0) and float(np.min(dd2)) == pytest.approx(-peak)


def test_pose_between_straight_parallel_lanes_interpolates_the_offsets():
    """Two straight lanes heading 30° apart by 3.5 m: the pose's lateral offset is
    (1 − w) d_A + w d_B, its position along the lanes that of the reference points, its
    velocity v along the lanes plus dw/dt · 3.5 m across them."""
    h = np.deg2rad(30.0)
    along, across = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
    s = np.array([0.0, 10.0, 20.0, 33.0])
    d_a, d_b = -1.75, 1.75
    a = s[:, None] * along + d_a * across
    b = s[:, None] * along + d_b * across
    w = np.array([0.0, 0.25, 0.5, 1.0])
    rate = np.array([0.0, 0.3, 0.4, 0.0])
    v = np.array([8.0, 8.0, 9.0, 10.0])
    x, y, yaw, speed = pose_between(a, np.full(4, h), b, np.full(4, h), v, w, rate)
    p = np.column_stack([x, y])
    np.testing.assert_allclose(p @ across, (1 - w) * d_a + w * d_b, atol=1e-12)
    np.testing.assert_allclose(p @ along, s, atol=1e-12)
    lateral = rate * (d_b - d_a)
    np.testing.assert_allclose(yaw, h + np.arctan2(lateral, v), atol=1e-12)
    np.testing.assert_allclose(speed, np.hypot(v, lateral), atol=1e-12)
