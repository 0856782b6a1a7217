"""Tests of ``cavplan.road``: reference paths, the built-in junction and line of sight.

Every test checks the module against an independent truth: analytic circles and straight lines,
hand-derived junction geometry, per-point shapely predicates evaluated in a Python loop, or
geometric facts (distances to circle centres, boundaries of boxes) computed in the test itself.
"""

from __future__ import annotations

import numpy as np
import pydantic
import pytest
from shapely.geometry import LineString, Point, Polygon, box

from cavplan.road import (
    BUILTIN_MAPS,
    JunctionParams,
    ReferencePath,
    build_junction,
    ego_to_target,
    end_of_sight_upstream,
    load_builtin,
    speed_limit_at,
    target_to_ego,
    visible,
    wrap_angle,
)

RNG_SEED = 20240611
FAR = 1e4  # [m] a sensor range that never limits visibility


@pytest.fixture(scope="module")
def junction():
    return build_junction()


def circle_polyline(radius: float, fraction: float, n: int, ccw: bool = True) -> np.ndarray:
    """Vertices of a circle arc of ``fraction`` of a full turn, centred at the origin."""
    theta = np.linspace(0.0, 2.0 * np.pi * fraction, n)
    if not ccw:
        theta = -theta
    return np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])


def exact_arc(radius: float, sweep: float, spacing: float = 0.25) -> ReferencePath:
    """Exact samples of a counter-clockwise arc centred at the origin, starting at (R, 0)."""
    n = int(np.ceil(radius * sweep / spacing)) + 1
    theta = np.linspace(0.0, sweep, n)
    xy = np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])
    return ReferencePath.from_samples(
        xy, theta + np.pi / 2, np.full(n, 1.0 / radius), s=radius * theta
    )


# --------------------------------------------------------------------------- ReferencePath


@pytest.mark.parametrize("ccw", [True, False])
@pytest.mark.parametrize(("radius", "fraction", "n"), [(20.0, 0.75, 1000), (5.0, 0.3, 80)])
def test_circle_polyline_curvature_and_length(radius, fraction, n, ccw):
    """|kappa| = 1/R within 1 % (sign + for counter-clockwise) and length = 2πR·fraction."""
    path = ReferencePath.from_polyline(circle_polyline(radius, fraction, n, ccw))
    interior = (path.s > 1.0) & (path.s < path.length - 1.0)
    sign = 1.0 if ccw else -1.0
    np.testing.assert_allclose(sign * path.kappa[interior], 1.0 / radius, rtol=0.01)
    assert path.length == pytest.approx(2.0 * np.pi * radius * fraction, rel=1e-3)
    assert np.max(np.diff(path.s)) <= 0.25 + 1e-12
    np.testing.assert_allclose(np.diff(path.s), np.diff(path.s)[0], rtol=1e-9)
    # heading of a circle traversed from angle θ is θ ± π/2
    theta = np.arctan2(path.xy[:, 1], path.xy[:, 0])
    dpsi = wrap_angle(path.heading - theta - sign * np.pi / 2)
    assert np.max(np.abs(dpsi[interior])) < 0.01


def test_to_frenet_roundtrip_on_junction_route(junction):
    """Points P(s) + d·N(s), N = left normal of the heading, map back to (s, d) within 1e-6."""
    route = junction.ego_route
    radius = junction.params.turn_radius
    rng = np.random.default_rng(RNG_SEED)
    s = rng.uniform(0.0, route.length, 2000)
    d = rng.uniform(-0.499 * radius, 0.499 * radius, s.size)
    h = route.heading_at(s)
    normal = np.column_stack([-np.sin(h), np.cos(h)])
    pts = route.point_at(s) + d[:, None] * normal
    s_back, d_back = route.to_frenet(pts)
    np.testing.assert_allclose(s_back, s, atol=1e-6)
    np.testing.assert_allclose(d_back, d, atol=1e-6)


def test_to_frenet_against_analytic_geometry(junction):
    """On the exit straight d = y + w/2 and s = s_exit + x; on the right arc d = |p − C| − R."""
    p = junction.params
    route = junction.ego_route
    rng = np.random.default_rng(RNG_SEED + 1)
    x = rng.uniform(1.0, p.main_road_east - 1.0, 200)
    y = rng.uniform(-5.0, 5.0, 200) - p.lane_width / 2
    s, d = route.to_frenet(np.column_stack([x, y]))
    np.testing.assert_allclose(s, junction.s_exit + x, atol=1e-9)
    np.testing.assert_allclose(d, y + p.lane_width / 2, atol=1e-9)
    # right-turn arc: centre on the right of the end pose (0, −w/2, heading east)
    centre = np.array([0.0, -p.lane_width / 2 - p.turn_radius])
    ang = rng.uniform(np.radians(100.0), np.radians(200.0), 200)  # within the 90°..210° arc
    rad = p.turn_radius + rng.uniform(-5.0, 5.0, 200)
    pts = centre + rad[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    s, d = route.to_frenet(pts)
    np.testing.assert_allclose(d, rad - p.turn_radius, atol=1e-3)  # chord sagitta ≤ 6.3e-4 m
    s_arc = junction.s_exit - p.turn_radius * (ang - np.pi / 2)
    np.testing.assert_allclose(s, s_arc, atol=1e-3)


def test_to_frenet_beyond_ends_extends_end_segments():
    """Points before the start / after the end of a straight get s < 0 / s > length."""
    path = ReferencePath.from_polyline([[0.0, 0.0], [10.0, 0.0]])
    s, d = path.to_frenet([[-3.0, 2.0], [14.0, -1.5], [5.0, 0.5]])
    np.testing.assert_allclose(s, [-3.0, 14.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(d, [2.0, -1.5, 0.5], atol=1e-12)


def test_pose_to_frenet_dpsi(junction):
    """dpsi = yaw − heading(s), wrapped to (−π, π], also for yaw given with extra 2π turns."""
    route = junction.ego_route
    rng = np.random.default_rng(RNG_SEED + 2)
    s = rng.uniform(0.0, route.length, 300)
    delta = rng.uniform(-np.pi + 1e-3, np.pi - 1e-3, s.size)
    turns = rng.integers(-3, 4, s.size)
    yaw = route.heading_at(s) + delta + 2.0 * np.pi * turns
    s_back, d_back, dpsi = route.pose_to_frenet(route.point_at(s), yaw)
    np.testing.assert_allclose(s_back, s, atol=1e-6)
    np.testing.assert_allclose(d_back, 0.0, atol=1e-6)
    np.testing.assert_allclose(dpsi, delta, atol=1e-9)
    assert np.all((dpsi > -np.pi) & (dpsi <= np.pi))
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)


def test_offset_of_straight_line():
    """offset(d) of a straight line is the line shifted by d to the left, same length, κ = 0."""
    heading = np.radians(30.0)
    direction = np.array([np.cos(heading), np.sin(heading)])
    path = ReferencePath.from_polyline([[1.0, 2.0], (np.array([1.0, 2.0]) + 40.0 * direction)])
    left = path.offset(2.0)
    normal = np.array([-np.sin(heading), np.cos(heading)])
    np.testing.assert_allclose(left.xy, path.xy + 2.0 * normal, atol=1e-12)
    assert left.length == pytest.approx(40.0, abs=1e-9)
    np.testing.assert_allclose(left.kappa, 0.0, atol=1e-12)


@pytest.mark.parametrize("d", [2.0, -2.0, 5.0])
def test_offset_of_arc_has_radius_r_minus_d(d):
    """A left arc of radius R offset by d (left +) has radius R − d about the same centre."""
    radius, sweep = 10.0, 1.2
    arc = exact_arc(radius, sweep)
    off = arc.offset(d)
    np.testing.assert_allclose(np.hypot(off.xy[:, 0], off.xy[:, 1]), radius - d, atol=1e-12)
    np.testing.assert_allclose(off.kappa, 1.0 / (radius - d), rtol=1e-12)
    assert off.length == pytest.approx((radius - d) * sweep, rel=1e-12)
    with pytest.raises(ValueError):
        arc.offset(radius + 1.0)


def test_interpolation_clips_s():
    """point_at / heading_at / kappa_at clip s to [0, length]."""
    arc = exact_arc(10.0, 1.0)
    np.testing.assert_allclose(arc.point_at([-5.0, 100.0]), arc.xy[[0, -1]], atol=1e-12)
    np.testing.assert_allclose(arc.heading_at([-5.0, 100.0]), arc.heading[[0, -1]])
    np.testing.assert_allclose(arc.kappa_at(3.0), [0.1])


# --------------------------------------------------------------------------- junction


def test_junction_route_geometry(junction):
    """Route: starts heading north on a straight, ends on the target lane centre, R_min = 12.5."""
    p = junction.params
    route = junction.ego_route
    w = p.lane_width
    np.testing.assert_allclose(route.point_at(junction.s_exit)[0], [0.0, -w / 2], atol=1e-12)
    assert route.heading_at(junction.s_exit)[0] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(route.xy[-1], [p.main_road_east, -w / 2], atol=1e-9)
    after = route.s >= junction.s_exit
    np.testing.assert_allclose(route.xy[after, 1], -w / 2, atol=1e-9)
    approach = route.s <= junction.s_curve_start
    np.testing.assert_allclose(route.heading[approach], np.pi / 2, atol=1e-12)
    np.testing.assert_allclose(route.xy[approach, 0], route.xy[0, 0], atol=1e-9)
    assert 1.0 / np.max(np.abs(route.kappa)) == pytest.approx(12.5, abs=1e-6)
    assert np.max(np.diff(route.s)) <= 0.25 + 1e-12
    # exact samples of constant-curvature pieces: chord direction = mean of end headings
    chord = np.arctan2(*np.diff(route.xy, axis=0).T[::-1])
    mean_heading = 0.5 * (route.heading[:-1] + route.heading[1:])
    assert np.max(np.abs(wrap_angle(chord - mean_heading))) < 1e-9
    # arc length equals the hand-computed sum of the pieces
    alpha = np.radians(p.s_curve_left_angle_deg)
    s_exit = p.approach_length + 12.5 * alpha + p.s_curve_straight + 12.5 * (np.pi / 2 + alpha)
    assert junction.s_exit == pytest.approx(s_exit, abs=1e-9)
    assert route.length == pytest.approx(s_exit + p.main_road_east, abs=1e-9)


def test_junction_key_positions(junction):
    """s_curve_start < s_stop < s_exit < s_pga; yield line at y = −w − setback; v_sl = 30/3.6."""
    p = junction.params
    assert junction.s_curve_start < junction.s_stop < junction.s_exit < junction.s_pga
    assert junction.s_curve_start == pytest.approx(p.approach_length)
    assert junction.s_pga == pytest.approx(junction.s_exit + p.pga_after_exit)
    y_stop = junction.ego_route.point_at(junction.s_stop)[0, 1]
    assert y_stop == pytest.approx(-p.lane_width - p.yield_line_setback, abs=1e-9)
    # the yield line lies on the right arc: y = y_c + R cos(h) with the centre (0, −w/2 − R)
    cos_h = (y_stop + p.lane_width / 2 + p.turn_radius) / p.turn_radius
    s_expected = junction.s_exit - p.turn_radius * np.arccos(cos_h)
    assert junction.s_stop == pytest.approx(s_expected, abs=1e-9)
    assert junction.v_sl == pytest.approx(30.0 / 3.6)
    np.testing.assert_allclose(speed_limit_at(junction, [0.0, 100.0, 250.0]), 30.0 / 3.6)


def test_house_clear_of_lanes_and_road(junction):
    """The house intersects neither the ego route, the ego lane polygon nor the main road."""
    p = junction.params
    main_road = box(-p.main_road_west, -p.lane_width, p.main_road_east, p.lane_width)
    assert not junction.house.intersects(junction.ego_lane.polygon)
    assert not junction.house.intersects(LineString(junction.ego_route.xy))
    assert not junction.house.intersects(main_road)
    assert junction.ego_lane.polygon.is_valid
    assert junction.ego_lane.polygon.area == pytest.approx(
        junction.ego_route.length * p.minor_lane_width, rel=1e-3
    )


def test_lanes(junction):
    """Target lane runs west→east at y = −w/2, opposite east→west at +w/2; boundaries ±w/2."""
    p = junction.params
    w = p.lane_width
    tgt, opp = junction.target_lane, junction.opposite_lane
    np.testing.assert_allclose(
        tgt.centre.xy[[0, -1]], [[-p.main_road_west, -w / 2], [p.main_road_east, -w / 2]]
    )
    np.testing.assert_allclose(
        opp.centre.xy[[0, -1]], [[p.main_road_east, w / 2], [-p.main_road_west, w / 2]]
    )
    np.testing.assert_allclose(tgt.left.xy[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(tgt.right.xy[:, 1], -w, atol=1e-12)
    np.testing.assert_allclose(opp.left.xy[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(opp.right.xy[:, 1], w, atol=1e-12)
    assert tgt.polygon.equals(box(-p.main_road_west, -w, p.main_road_east, 0.0))
    # ego lane boundaries are at distance w_minor/2 from the route (right arc: |p − C| = R ± w/2)
    centre = np.array([0.0, -w / 2 - p.turn_radius])
    on_arc = (junction.ego_route.s > junction.s_exit - 20.0) & (
        junction.ego_route.s < junction.s_exit
    )
    half = p.minor_lane_width / 2
    r_left = np.hypot(*(junction.ego_lane.left.xy[on_arc] - centre).T)
    r_right = np.hypot(*(junction.ego_lane.right.xy[on_arc] - centre).T)
    np.testing.assert_allclose(r_left, p.turn_radius + half, atol=1e-9)
    np.testing.assert_allclose(r_right, p.turn_radius - half, atol=1e-9)
    assert junction.priority_lanes[0].equals(
        box(-p.main_road_west, -w, junction.s_pga - junction.s_exit, 0.0)
    )
    assert junction.infra_fov.equals(box(-p.infra_fov_length, -w, 10.0, w))


def test_ego_target_offset(junction):
    """ego_to_target/target_to_ego are inverse; for s ≥ s_exit both name the same world point."""
    rng = np.random.default_rng(RNG_SEED + 3)
    s_ego = rng.uniform(junction.s_exit, junction.ego_route.length, 500)
    s_tgt = junction.ego_to_target(s_ego)
    np.testing.assert_allclose(junction.target_to_ego(s_tgt), s_ego, atol=1e-12)
    np.testing.assert_allclose(target_to_ego(junction, ego_to_target(junction, s_ego)), s_ego)
    np.testing.assert_allclose(
        junction.target_lane.centre.point_at(s_tgt), junction.ego_route.point_at(s_ego), atol=1e-9
    )
    # the merge point x = 0 is main_road_west along the target lane
    assert junction.ego_to_target(junction.s_exit) == pytest.approx(junction.params.main_road_west)


def test_params_validation_and_builtin():
    """Bad parameters and unknown map names raise ValueError; overrides are applied."""
    with pytest.raises(pydantic.ValidationError):
        JunctionParams(lane_width=-1.0)
    with pytest.raises(pydantic.ValidationError):
        JunctionParams(s_curve_left_angle_deg=85.0)
    with pytest.raises(pydantic.ValidationError):
        JunctionParams(not_a_field=1.0)
    with pytest.raises(ValueError, match="the house overlaps"):
        build_junction(JunctionParams(house_east_x=-5.0))
    with pytest.raises(
        ValueError, match=r"unknown built-in map 'nope'; known: occluded_yield_junction"
    ):
        load_builtin("nope")
    assert "occluded_yield_junction" in BUILTIN_MAPS
    with pytest.raises(ValueError, match="the house overlaps the ego lane"):
        load_builtin("occluded_yield_junction", turn_radius=15.0)  # lane edge reaches x=-16.75
    j = load_builtin("occluded_yield_junction", turn_radius=15.0, house_east_x=-19.0)
    assert 1.0 / np.max(np.abs(j.ego_route.kappa)) == pytest.approx(12.5, abs=1e-6)
    assert 1.0 / np.max(np.abs(j.ego_route.kappa[j.ego_route.s > j.s_stop])) == pytest.approx(
        15.0, abs=1e-6
    )
    np.testing.assert_allclose(j.ego_route.point_at(j.s_exit)[0], [0.0, -1.75], atol=1e-12)


def test_bad_path_input():
    """NaN points, a single point, coincident points, bad spacing → ValueError."""
    with pytest.raises(ValueError):
        ReferencePath.from_polyline([[0.0, 0.0], [np.nan, 1.0]])
    with pytest.raises(ValueError):
        ReferencePath.from_polyline([[0.0, 0.0]])
    with pytest.raises(ValueError):
        ReferencePath.from_polyline([[1.0, 1.0], [1.0, 1.0]])
    with pytest.raises(ValueError):
        ReferencePath.from_polyline([[0.0, 0.0], [1.0, 0.0]], spacing=0.0)
    with pytest.raises(ValueError):
        ReferencePath.from_samples([[0.0, 0.0], [0.0, 0.0]], [0.0, 0.0], [0.0, 0.0])
    path = ReferencePath.from_polyline([[0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError):
        path.to_frenet([[np.nan, 0.0]])


# --------------------------------------------------------------------------- visibility


def reference_visible(viewer, pts, occluders, max_range):
    """Per-point loop: in range and the sight segment meets no occluder interior."""
    out = []
    for q in pts:
        seg = LineString([viewer, q]) if np.any(q != viewer) else Point(q)
        ok = np.hypot(*(q - viewer)) <= max_range
        ok = ok and not any(seg.relate_pattern(o, "T********") for o in occluders)
        out.append(ok)
    return np.array(out)


def test_house_hides_far_target_point_on_approach(junction):
    """(−40, −1.75) is hidden from every route position ≥ 30 m before the yield line."""
    route = junction.ego_route
    target = np.array([[-40.0, -1.75]])
    for s in np.arange(0.0, junction.s_stop - 30.0 + 1e-9, 1.0):
        assert not visible(route.point_at(s)[0], target, [junction.house], FAR)[0], s


def test_yield_line_sees_60_m_upstream(junction):
    """From the yield line, target-lane points from x = 0 to x = −60 are all visible."""
    viewer = junction.ego_route.point_at(junction.s_stop)[0]
    pts = np.column_stack([np.linspace(-60.0, 0.0, 121), np.full(121, -1.75)])
    assert np.all(visible(viewer, pts, [junction.house], FAR))
    assert end_of_sight_upstream(junction, viewer, 80.0) >= 60.0
    assert end_of_sight_upstream(junction, viewer, 80.0) == pytest.approx(80.0)


def test_end_of_sight_small_on_approach(junction):
    """On the approach (≥ 30 m before the yield line) less than 20 m of the lane are seen."""
    route = junction.ego_route
    for s in [junction.s_stop - 30.0, junction.s_stop - 45.0, junction.s_stop - 60.0]:
        eos = end_of_sight_upstream(junction, route.point_at(s)[0], 80.0)
        assert 0.0 < eos < 20.0, (s, eos)


def test_end_of_sight_extra_occluders_and_blind_merge(junction):
    """A vehicle box on the lane truncates the sight; a box over the merge point gives 0."""
    viewer = junction.ego_route.point_at(junction.s_stop)[0]
    car = box(-30.0, -2.7, -25.5, -0.8)
    eos = end_of_sight_upstream(junction, viewer, 80.0, extra_occluders=[car])
    assert 20.0 <= eos < 25.5
    blind = box(-1.0, -3.0, 1.0, -0.5)
    assert end_of_sight_upstream(junction, viewer, 80.0, extra_occluders=[blind]) == 0.0
    assert end_of_sight_upstream(junction, viewer, 0.0) == 0.0


def test_visible_matches_per_point_reference():
    """Vectorised visibility equals a per-point shapely loop (grazing edges stay visible)."""
    rng = np.random.default_rng(RNG_SEED + 4)
    occluders = [box(2.0, -1.0, 4.0, 1.0), Polygon([(-3, 3), (-1, 3), (-2, 5)]), box(5, 5, 6, 9)]
    viewer = np.array([0.0, 0.0])
    pts = rng.uniform(-10.0, 10.0, (500, 2))
    pts = np.vstack([pts, [[0.0, 0.0], [6.0, 1.0], [3.0, 0.0], [8.0, 0.0]]])
    got = visible(viewer, pts, occluders, 9.0)
    np.testing.assert_array_equal(got, reference_visible(viewer, pts, occluders, 9.0))
    # through the first box: hidden; inside it: hidden; via its corner (2, 1) only: visible
    np.testing.assert_array_equal(
        visible(viewer, [[8.0, 0.0], [3.0, 0.0], [6.0, 3.0]], occluders, FAR), [False, False, True]
    )
    assert visible([0.0, 1.0], [[4.5, 1.0]], occluders, FAR)[0]  # grazes the top edge
    assert visible([0.0, 5.0], [[4.0, 1.0]], occluders, FAR)[0]  # ends on a corner


def test_visible_free_line_and_range():
    """No occluder in between → visible; max_range is inclusive and respected."""
    occ = [box(10.0, 10.0, 12.0, 12.0)]
    viewer = [0.0, 0.0]
    np.testing.assert_array_equal(
        visible(viewer, [[10.0, 0.0], [0.0, -10.0]], occ, 10.0), [True, True]
    )
    np.testing.assert_array_equal(visible(viewer, [[10.0, 0.0]], occ, 9.99), [False])
    np.testing.assert_array_equal(visible(viewer, [[10.0, 0.0]], [], 10.01), [True])
    with pytest.raises(ValueError):
        visible(viewer, [[np.nan, 0.0]], occ, 10.0)
