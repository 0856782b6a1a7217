"""d_Lane (paper eqs. 14-15) against hand-computed box offsets."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.metrics.lane_keeping import d_lane
from cavplan.road import ReferencePath, load_builtin
from cavplan.road.geometry import box_corners

L, W = 4.8, 1.9


def _straight_lane(width=3.5):
    x = np.linspace(0.0, 100.0, 401)
    left = ReferencePath.from_polyline(np.stack([x, np.full_like(x, width / 2)], 1))
    right = ReferencePath.from_polyline(np.stack([x, np.full_like(x, -width / 2)], 1))
    return left, right


def test_corner_order_and_geometry():
    """Corners FL, FR, RR, RL of a box heading east at the origin."""
    c = box_corners(0.0, 0.0, 0.0, L, W)
    np.testing.assert_allclose(
        c, [[2.4, 0.95], [2.4, -0.95], [-2.4, -0.95], [-2.4, 0.95]], atol=1e-12
    )


@pytest.mark.parametrize("offset", [0.0, 0.3, -0.5, 0.8, 1.2])
def test_straight_lane_offset_by_hand(offset):
    """Box centred at lateral offset o on a 3.5 m lane, aligned: d_Lane = 3.5/2 − 0.95 − |o|
    (negative once it leaves the lane)."""
    left, right = _straight_lane()
    val = d_lane(50.0, offset, 0.0, left, right, L, W)
    assert val == pytest.approx(1.75 - 0.95 - abs(offset), abs=1e-6)


def test_yawed_box_by_hand():
    """Box at the lane centre rotated by 5°: the farthest corner is at
    (L/2)·sin 5° + (W/2)·cos 5° from the centre line."""
    left, right = _straight_lane()
    psi = np.deg2rad(5.0)
    val = d_lane(50.0, 0.0, psi, left, right, L, W)
    expect = 1.75 - (2.4 * np.sin(psi) + 0.95 * np.cos(psi))
    assert val == pytest.approx(expect, abs=1e-6)


def test_on_the_junction_route_centre_is_positive():
    """A box on the built-in ego route's centre, aligned with it, is on the lane everywhere
    except where the 12.5 m curve makes the rear corners cut inside: positive margin ≥ 0.2 m on
    the straight parts and a vectorised call over many poses."""
    j = load_builtin("occluded_yield_junction")
    s = np.linspace(10.0, 110.0, 50)
    xy = j.ego_route.point_at(s)
    yaw = j.ego_route.heading_at(s)
    vals = d_lane(xy[:, 0], xy[:, 1], yaw, j.ego_lane.left, j.ego_lane.right, L, W)
    assert vals.shape == (50,)
    np.testing.assert_allclose(vals, 1.75 - 0.95, atol=1e-3)


# a 20 m curve; a tight turn like tier4's (its lane 2.75 m wide)
@pytest.mark.parametrize(("radius", "width"), [(20.0, 3.5), (5.0, 2.75)])
def test_box_on_the_centre_line_of_a_circular_lane_by_hand(radius, width):
    """A lane turning left on a circle of radius R (boundaries: exact circles R ∓ w/2), the box
    centred on the centre line, heading along it: the left (inner) corners lie
    √((R − W/2)² + (L/2)²) from the circle's centre, the right (outer) ones
    √((R + W/2)² + (L/2)²), so d_Lane = min of their distances inside the boundaries; on a
    5 m radius the outer corners of a 4.8 m × 1.9 m box leave a 2.75 m lane (−0.04 m)."""
    theta = np.linspace(-0.5 * np.pi, 1.0 * np.pi, 6001)

    def circle(r):
        return ReferencePath.from_polyline(np.stack([r * np.cos(theta), r * np.sin(theta)], 1))

    left, right = circle(radius - width / 2), circle(radius + width / 2)
    inner = np.hypot(radius - W / 2, L / 2) - (radius - width / 2)
    outer = (radius + width / 2) - np.hypot(radius + W / 2, L / 2)
    for a in (0.0, 0.4, 1.3):
        x, y, yaw = radius * np.cos(a), radius * np.sin(a), a + np.pi / 2
        assert d_lane(x, y, yaw, left, right, L, W) == pytest.approx(min(inner, outer), abs=2e-3)
    if radius == 5.0:
        assert min(inner, outer) == pytest.approx(-0.041, abs=1e-3)
