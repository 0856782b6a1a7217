"""Tests of ``cavplan.road.centreline``: smoothed map centre lines with a bounded deviation.

The truths are independent of the module: analytic circles (κ = 1/R) and lines, the geometry of
a rounded corner (an arc of radius R deviates R(1/cos(θ/2) − 1)), shapely's Hausdorff distance on
densified lines, circumcircle (Menger) curvature of the returned points, scipy's own smoothing
spline, and ReferencePath.offset's own check for a radius below the offset.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline, make_smoothing_spline
from shapely.geometry import LineString

from cavplan.road import ReferencePath, wrap_angle
from cavplan.road.centreline import (
    CORRIDOR_FRACTION,
    MAX_DEVIATION,
    RadiusViolation,
    _SplineFit,
    min_radius_violation,
    smooth_centreline,
    to_path,
)

RNG_SEED = 20261221


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance [m] of two polylines, shapely, segments densified 50×."""
    return float(shapely.hausdorff_distance(LineString(a), LineString(b), densify=0.02))


def circle_vertices(radius: float, step_deg: float, sweep_deg: float) -> np.ndarray:
    """Vertices ON a circle about the origin every ``step_deg``, counter-clockwise from (R, 0)."""
    theta = np.radians(np.arange(0.0, sweep_deg + 1e-9, step_deg))
    return radius * np.column_stack([np.cos(theta), np.sin(theta)])


def menger_curvature(xy: np.ndarray) -> np.ndarray:
    """Signed curvature [1/m] of the circle through each interior point and its neighbours."""
    a, b, c = xy[:-2], xy[1:-1], xy[2:]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ab, bc, ca = (np.hypot(*(q - p).T) for p, q in ((a, b), (b, c), (c, a)))
    return 2.0 * cross / (ab * bc * ca)


def right_angle_corner(leg: float = 20.0, vertices_per_leg: int = 1) -> np.ndarray:
    """East along y = 0 to the origin, then north: two straight legs meeting at 90°."""
    u = np.linspace(-leg, 0.0, vertices_per_leg + 1)
    north = np.column_stack(
        [np.zeros(vertices_per_leg), np.linspace(0.0, leg, vertices_per_leg + 1)[1:]]
    )
    return np.vstack([np.column_stack([u, np.zeros_like(u)]), north])


# --------------------------------------------------------------------------- coarse circles


@pytest.mark.parametrize(
    ("radius", "step_deg", "bound", "pin_ends"),
    [
        (15.0, 23.0, MAX_DEVIATION, False),  # chords 6.0 m, sagitta 0.30 m: half of it is 0.15
        (12.5, 23.0, MAX_DEVIATION, False),  # chords 5.0 m (the coarse map of the brief)
        (15.0, 10.0, MAX_DEVIATION, False),
        (25.0, 10.0, MAX_DEVIATION, False),
        (15.0, 10.0, MAX_DEVIATION, True),
        (25.0, 10.0, MAX_DEVIATION, True),
        # R = 25 m at 23°: sagitta 0.50 m, so no circle is within 0.2 m of both the vertices and
        # the chord middles; 0.3 m > 0.25 m is
        (25.0, 23.0, 0.3, False),
    ],
)
def test_coarse_circle_gets_its_curvature_back(radius, step_deg, bound, pin_ends):
    """Vertices on a circle every 10° or 23°: κ = 1/R within 5 % over the middle 80 %, nowhere
    a spike (κR ∈ [0.6, 1.1]) and the result within the bound (shapely Hausdorff)."""
    poly = circle_vertices(radius, step_deg, 270.0 if step_deg == 10.0 else 276.0)
    res = smooth_centreline(poly, bound, pin_ends=pin_ends)
    n = res.s.size
    middle = slice(n // 10, n - n // 10)
    np.testing.assert_allclose(res.kappa[middle] * radius, 1.0, atol=0.05)
    assert 0.6 <= np.min(res.kappa * radius) and np.max(res.kappa * radius) <= 1.1
    assert hausdorff(res.xy, poly) <= bound + 1e-6
    assert res.deviation <= bound
    # the smoothest fit within the bound uses most of it
    assert res.deviation >= 0.9 * bound
    if pin_ends:
        np.testing.assert_array_equal(res.xy[[0, -1]], poly[[0, -1]])


def test_coarse_circle_with_pinned_ends_keeps_the_bound_and_the_end_points():
    """Pinning the ends of a 23° circle (half sagitta 0.75 × bound) still keeps every point
    within the bound; the ends are the input's exactly."""
    poly = circle_vertices(15.0, 23.0, 276.0)
    res = smooth_centreline(poly, pin_ends=True)
    np.testing.assert_array_equal(res.xy[[0, -1]], poly[[0, -1]])
    assert hausdorff(res.xy, poly) <= MAX_DEVIATION + 1e-6


# --------------------------------------------------------------------------- lines and corners


def test_straight_line_with_uneven_spacing_stays_straight():
    """Collinear vertices unevenly spaced (0.3 m to tens of m): every sample within 1e-9 m of
    the line, κ ≈ 0, heading the line's, length the line's."""
    rng = np.random.default_rng(RNG_SEED)
    u = np.sort(np.concatenate([[0.0, 180.0], rng.uniform(0.0, 180.0, 15), [40.0, 40.3]]))
    direction = np.array([np.cos(0.7), np.sin(0.7)])
    origin = np.array([-12.0, 31.0])
    res = smooth_centreline(origin + u[:, None] * direction)
    normal = np.array([-direction[1], direction[0]])
    assert np.max(np.abs((res.xy - origin) @ normal)) < 1e-9
    assert np.max(np.abs(res.kappa)) < 1e-6
    np.testing.assert_allclose(res.heading, 0.7, atol=1e-9)
    assert res.s[-1] == pytest.approx(180.0, abs=1e-9)


@pytest.mark.parametrize("vertices_per_leg", [1, 10])
def test_right_angle_corner_is_rounded_within_the_bound(vertices_per_leg):
    """Two 20 m legs at 90°: deviation ≤ bound, and the tightest radius at least 0.8 × that of
    the circular arc that deviates by the bound, R = bound / (1/cos 45° − 1)."""
    poly = right_angle_corner(20.0, vertices_per_leg)
    res = smooth_centreline(poly)
    arc_radius = MAX_DEVIATION / (1.0 / np.cos(np.pi / 4) - 1.0)
    assert 1.0 / np.max(np.abs(res.kappa)) >= 0.8 * arc_radius
    assert hausdorff(res.xy, poly) <= MAX_DEVIATION + 1e-6
    assert res.deviation >= 0.9 * MAX_DEVIATION  # not smoothed less than the bound allows
    # the ripple of the rounding (it swings out a few cm first) dies out along the legs
    far = np.hypot(*res.xy.T) > 8.0
    assert np.max(np.abs(res.kappa[far])) < 1e-3
    assert np.max(np.min(np.abs(res.xy[far]), axis=1)) < 1e-3


def test_u_turn_of_two_corners_keeps_its_straight_ends():
    """10 m east, 3 m north, 10 m west: both corners rounded as a lone right angle is (radius
    ≥ 0.8 × the arc's), the ends still heading east and west, within the bound."""
    poly = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 3.0], [0.0, 3.0]])
    res = smooth_centreline(poly)
    arc_radius = MAX_DEVIATION / (1.0 / np.cos(np.pi / 4) - 1.0)
    assert 1.0 / np.max(np.abs(res.kappa)) >= 0.8 * arc_radius
    np.testing.assert_allclose(res.heading[[0, -1]], [0.0, np.pi], atol=1e-3)
    assert hausdorff(res.xy, poly) <= MAX_DEVIATION + 1e-6


def test_kink_at_a_lanelet_joint_no_longer_breaks_the_lane_boundaries():
    """Two lanelets whose centre lines meet with a 0.3 m zig at 40° (0.19 m side step, then a
    5° kink): from_polyline's κ spikes so that offset(±1.68 m) fails; the smoothed centre line
    offsets fine and stays within the bound."""
    lanelet_a = np.column_stack([np.arange(0.0, 31.0, 5.0), np.zeros(7)])
    zig = lanelet_a[-1] + 0.3 * np.array([np.cos(np.radians(40.0)), np.sin(np.radians(40.0))])
    heading_b = np.radians(5.0)
    lanelet_b = zig + np.arange(0.3, 31.0, 5.0)[:, None] * [np.cos(heading_b), np.sin(heading_b)]
    poly = np.vstack([lanelet_a, zig, lanelet_b])
    raw = ReferencePath.from_polyline(poly)
    with pytest.raises(ValueError, match="exceeds the radius of curvature"):
        raw.offset(-1.68)  # the right boundary of a 3.36 m lane
    assert min_radius_violation(raw, 1.68) is not None
    res = smooth_centreline(poly)
    path = to_path(res)
    for d in (1.68, -1.68):
        path.offset(d)
    assert min_radius_violation(res, 1.68) is None
    assert hausdorff(res.xy, poly) <= MAX_DEVIATION + 1e-6


# --------------------------------------------------------------------------- random polylines


@st.composite
def polylines(draw):
    """3-40 vertices 1-6 m apart, heading changes of at most 30° per vertex."""
    n = draw(st.integers(3, 40))
    steps = np.array(draw(st.lists(st.floats(1.0, 6.0), min_size=n - 1, max_size=n - 1)))
    turns = np.radians(draw(st.lists(st.floats(-30.0, 30.0), min_size=n - 2, max_size=n - 2)))
    heading = draw(st.floats(-np.pi, np.pi)) + np.concatenate([[0.0], np.cumsum(turns)])
    start = np.array(draw(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))))
    offsets = steps[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    return start + np.vstack([np.zeros(2), np.cumsum(offsets, axis=0)])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    poly=polylines(),
    bound=st.floats(0.05, 0.5),
    spacing=st.floats(0.1, 1.0),
    pin_ends=st.booleans(),
)
def test_random_polylines_stay_within_the_bound(poly, bound, spacing, pin_ends):
    """Symmetric Hausdorff distance (shapely) ≤ bound, and ≤ the reported deviation; end
    points within the bound (exact if pinned); finite heading and κ; s strictly increasing;
    samples at most ``spacing`` apart; κ = dψ/ds."""
    res = smooth_centreline(poly, bound, spacing, pin_ends=pin_ends)
    event("linear fallback" if res.smoothing_length == 0.0 else "spline")
    h = hausdorff(res.xy, poly)
    assert h <= bound + 1e-6
    assert h <= res.deviation + 1e-3 * bound
    assert res.deviation <= bound
    ends = np.hypot(*(res.xy[[0, -1]] - poly[[0, -1]]).T)
    assert np.all(ends <= (1e-9 if pin_ends else bound))
    assert np.all(np.isfinite(res.heading)) and np.all(np.isfinite(res.kappa))
    assert res.s[0] == 0.0 and np.all(np.diff(res.s) > 0.0)
    assert np.max(np.hypot(*np.diff(res.xy, axis=0).T)) <= spacing + 1e-12
    np.testing.assert_allclose(res.s[1:], np.cumsum(np.hypot(*np.diff(res.xy, axis=0).T)))
    to_path(res)  # accepted by ReferencePath


# --------------------------------------------------------------------------- analytic outputs


def test_kappa_and_heading_match_the_returned_points():
    """κ equals the circumcircle curvature of consecutive returned points and the heading the
    direction of the central chord, on a coarse road with curves and a kink."""
    rng = np.random.default_rng(RNG_SEED + 1)
    s = np.arange(0.0, 300.0, 2.5)
    heading = np.cumsum(2.5 * 0.04 * np.sin(2 * np.pi * s / 120)) + np.radians(
        rng.normal(0, 1, s.size)
    )
    heading[60:] += np.radians(8.0)
    poly = np.vstack(
        [[0.0, 0.0], np.cumsum(2.5 * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0)]
    )
    res = smooth_centreline(poly)
    assert np.max(np.abs(res.kappa)) > 0.04  # it does bend
    np.testing.assert_allclose(menger_curvature(res.xy), res.kappa[1:-1], atol=2e-4)
    chord = res.xy[2:] - res.xy[:-2]
    along = wrap_angle(np.arctan2(chord[:, 1], chord[:, 0]) - res.heading[1:-1])
    np.testing.assert_allclose(along, 0.0, atol=1e-4)


def test_penalised_spline_kernel_equals_scipy_smoothing_spline():
    """With cubic B-splines knotted at the data sites and no pins, the kernel's normal equations
    give scipy.interpolate.make_smoothing_spline's fit for the same λ and weights."""
    rng = np.random.default_rng(RNG_SEED + 2)
    x = np.sort(rng.uniform(0.0, 20.0, 40))
    y = np.column_stack([np.sin(x / 3.0), np.cos(x / 5.0)]) + rng.normal(0.0, 0.05, (40, 2))
    w = rng.uniform(0.5, 2.0, 40)
    t = np.concatenate([[x[0]] * 3, x, [x[-1]] * 3])
    for lam in (1e-3, 0.1, 10.0):
        fit = _SplineFit.assemble(t, 3, x, w, y)
        ours = BSpline(t, fit.coefficients(lam), 3)(x)
        theirs = np.column_stack([make_smoothing_spline(x, y[:, j], w, lam=lam)(x) for j in (0, 1)])
        np.testing.assert_allclose(ours, theirs, atol=1e-8)


# --------------------------------------------------------------------------- inputs


def test_map_coordinates_far_from_the_origin_give_the_same_curve():
    """The same polyline shifted to UTM-like coordinates (450 km E, 5400 km N): the same samples
    (shifted) and curvature, to the rounding of the input."""
    poly = circle_vertices(15.0, 23.0, 276.0)
    shift = np.array([4.5e5, 5.4e6])
    a, b = smooth_centreline(poly), smooth_centreline(poly + shift)
    np.testing.assert_allclose(b.xy - shift, a.xy, atol=1e-6)
    np.testing.assert_allclose(b.kappa, a.kappa, atol=1e-7)


def test_repeated_points_are_dropped():
    """Duplicated consecutive vertices give exactly the result of the polyline without them."""
    poly = circle_vertices(20.0, 15.0, 120.0)
    doubled = np.repeat(poly, [1, 2, 1, 3, 1, 1, 1, 1, 2], axis=0)
    a, b = smooth_centreline(poly), smooth_centreline(doubled)
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.kappa, b.kappa)


def test_two_points_give_the_segment_resampled():
    """Two points: the straight segment at ≤ spacing, κ = 0, deviation 0, ends exact."""
    res = smooth_centreline([[1.0, 1.0], [1.0, 1.0], [4.0, 5.0]], spacing=0.3)
    assert res.s[-1] == pytest.approx(5.0)
    assert np.max(np.diff(res.s)) <= 0.3 + 1e-12
    np.testing.assert_array_equal(res.xy[[0, -1]], [[1.0, 1.0], [4.0, 5.0]])
    np.testing.assert_allclose(res.heading, np.arctan2(4.0, 3.0))
    np.testing.assert_array_equal(res.kappa, 0.0)
    assert res.deviation == 0.0


def test_three_points_work():
    """Three points with a 30° turn at s = 4 m: rounded there within the bound, the end
    headings those of the two segments."""
    poly = np.array([[0.0, 0.0], [4.0, 0.0], [4.0 + 4.0 * np.cos(0.52), 4.0 * np.sin(0.52)]])
    res = smooth_centreline(poly)
    assert res.smoothing_length > 0.0
    assert hausdorff(res.xy, poly) <= MAX_DEVIATION + 1e-6
    assert res.s[np.argmax(res.kappa)] == pytest.approx(res.s[-1] / 2, abs=0.2)
    np.testing.assert_allclose(res.heading[[0, -1]], [0.0, 0.52], atol=0.02)


@pytest.mark.parametrize(
    "xy",
    [
        [[0.0, 0.0], [np.nan, 1.0], [2.0, 2.0]],
        [[0.0, 0.0], [np.inf, 1.0]],
        [[1.0, 2.0]],
        [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]],
        [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]],
    ],
)
def test_bad_polylines_raise(xy):
    with pytest.raises(ValueError):
        smooth_centreline(xy)


@pytest.mark.parametrize(
    ("bound", "spacing"), [(-0.1, 0.25), (np.nan, 0.25), (0.2, 0.0), (0.2, np.inf)]
)
def test_bad_parameters_raise(bound, spacing):
    with pytest.raises(ValueError):
        smooth_centreline([[0.0, 0.0], [5.0, 0.0], [9.0, 2.0]], bound, spacing)


def test_corridor_narrows_the_bound():
    """A lane narrowing to about 1.2 m: the bound is CORRIDOR_FRACTION × its narrowest width
    (shapely's distance between the two bounds) and the result keeps it."""
    x = np.linspace(0.0, 60.0, 13)
    centre = np.column_stack([x, 3.0 * np.sin(x / 10.0)])
    centre[6, 1] += 0.8  # a bump the wide bound would smooth away
    half = 1.0 - 0.4 * np.exp(-(((x - 30.0) / 5.0) ** 2))  # the lane narrows to 1.2 m at x = 30
    left, right = centre + [0.0, 1.0] * half[:, None], centre - [0.0, 1.0] * half[:, None]
    width = LineString(left).distance(LineString(right))
    res = smooth_centreline(centre, corridor=(left, right))
    assert res.bound == pytest.approx(min(MAX_DEVIATION, CORRIDOR_FRACTION * width))
    assert res.bound < MAX_DEVIATION
    assert hausdorff(res.xy, centre) <= res.bound + 1e-6


# --------------------------------------------------------------------------- radius check


def arc_path(radius: float, straight: float, sweep: float, spacing: float = 0.05) -> ReferencePath:
    """Exact samples: east along a straight, a left arc of ``radius``, then straight on."""
    s1 = np.arange(0.0, straight, spacing)
    a = np.arange(0.0, sweep, spacing / radius)
    s3 = np.arange(0.0, straight + 1e-9, spacing)
    xy = np.vstack(
        [
            np.column_stack([s1, np.zeros_like(s1)]),
            np.column_stack([straight + radius * np.sin(a), radius * (1.0 - np.cos(a))]),
            [straight + radius * np.sin(sweep), radius * (1.0 - np.cos(sweep))]
            + s3[:, None] * [np.cos(sweep), np.sin(sweep)],
        ]
    )
    kappa = np.concatenate([np.zeros(s1.size), np.full(a.size, 1.0 / radius), np.zeros(s3.size)])
    heading = np.concatenate([np.zeros(s1.size), a, np.full(s3.size, sweep)])
    s = np.concatenate([s1, straight + radius * a, straight + radius * sweep + s3])
    return ReferencePath.from_samples(xy, heading, kappa, s=s)


def test_min_radius_violation_names_the_lanelet_and_s():
    """A 1.2 m arc in lanelet 123 (s = 10..11.9 m) with half width 1.75 m is reported there;
    the same path with half width 1.0 m passes, and ReferencePath.offset agrees with both."""
    path = arc_path(1.2, 10.0, np.pi / 2)
    arc_end = 10.0 + 1.2 * np.pi / 2
    spans = [(101, 0.0, 10.0 - 1e-6), (123, 10.0 - 1e-6, arc_end), ("exit", arc_end, path.length)]
    found = min_radius_violation(path, 1.75, spans)
    assert isinstance(found, RadiusViolation)
    assert found.lanelet_id == 123
    assert 10.0 <= found.s <= arc_end
    assert found.radius == pytest.approx(1.2)
    assert found.half_width == 1.75
    assert str(found).startswith("lanelet 123 at s = ")
    assert "radius 1.20 m, tighter than half the lane width 1.75 m" in str(found)
    with pytest.raises(ValueError):
        path.offset(1.75)
    assert min_radius_violation(path, 1.0, spans) is None
    path.offset(1.0)
    path.offset(-1.0)


def test_min_radius_violation_on_a_smoothed_sharp_corner():
    """A 90° corner rounded within 0.2 m bends far tighter than a 3.5 m lane allows: reported at
    the corner (s ≈ 20 m) in the lanelet that holds it; per-sample half widths work too."""
    res = smooth_centreline(right_angle_corner(20.0, 4))
    spans = [(7, 0.0, 15.0), (8, 15.0, 25.0), (9, 25.0, 40.0)]
    found = min_radius_violation(res, 1.75, spans)
    assert found is not None and found.lanelet_id == 8
    assert found.s == pytest.approx(res.s[-1] / 2, abs=0.3)
    assert found.radius < 1.75
    assert min_radius_violation(res, np.full(res.s.size, 0.3)) is None
    assert min_radius_violation(res, 1.75) == RadiusViolation(found.s, found.radius, 1.75, None)
    with pytest.raises(ValueError):
        min_radius_violation(res, -1.0)


def test_min_radius_violation_names_a_bend_tighter_than_the_vehicle_turns():
    """A 4 m arc in lanelet 123 fits a 3.5 m lane (half width 1.75 m) but not a car whose
    minimum turning radius is 5.09 m: reported there, with that radius; a 6 m arc passes; an arc
    tighter than both is reported as too tight for the lane (its offset lines fail first)."""

    def spans(r):  # the straight is lanelet 101, the quarter arc of radius r lanelet 123
        return [(101, 0.0, 10.0 - 1e-6), (123, 10.0 - 1e-6, 10.0 + r * np.pi / 2)]

    path = arc_path(4.0, 10.0, np.pi / 2)
    assert min_radius_violation(path, 1.75, spans(4.0)) is None
    found = min_radius_violation(path, 1.75, spans(4.0), turning_radius=5.09)
    assert found is not None and found.lanelet_id == 123
    assert found.radius == pytest.approx(4.0) and found.turning_radius == 5.09
    assert str(found).startswith("lanelet 123 at s = ")
    assert str(found).endswith(
        "radius 4.00 m, tighter than the vehicle's minimum turning radius 5.09 m"
    )
    assert min_radius_violation(arc_path(6.0, 10.0, np.pi / 2), 1.75, spans(6.0), 5.09) is None
    both = min_radius_violation(arc_path(1.2, 10.0, np.pi / 2), 1.75, spans(1.2), 5.09)
    assert str(both).endswith("radius 1.20 m, tighter than half the lane width 1.75 m")
    with pytest.raises(ValueError):
        min_radius_violation(path, 1.75, turning_radius=-1.0)
