"""Tests of the perception model (cavplan.sim.perception).

Truths are independent of the implementation: line/house intersections computed by hand, boxes
placed on the sight segment, sampling statistics of known distributions.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from pydantic import ValidationError

from cavplan.road import load_builtin, visible
from cavplan.sim.perception import (
    SensorParams,
    detect,
    shadow_polygons,
    vehicle_box,
    visible_objects,
)

J = load_builtin("occluded_yield_junction")
TARGET = J.target_lane.centre.point_at(160.0)[0]  # 40 m west of the merge point: (−40, −1.75)
APPROACH = J.ego_route.point_at(J.s_stop - 30.0)[0]
YIELD = J.ego_route.point_at(J.s_stop)[0]
EGO = SensorParams()
CAR = (4.5, 1.8)  # length, width [m]


def _crossing_x(a: np.ndarray, b: np.ndarray, y: float) -> float:
    """x where segment a→b crosses the horizontal line y (assumes it does)."""
    t = (y - a[1]) / (b[1] - a[1])
    return float(a[0] + t * (b[0] - a[0]))


def test_geometry_of_the_scenario():
    """Preconditions of the other tests, computed by hand from the junction defaults."""
    np.testing.assert_allclose(TARGET, [-40.0, -1.75], atol=1e-9)
    x0, y0, x1, y1 = J.house.bounds
    # From the approach the sight line to TARGET passes the house's north edge strictly inside.
    assert APPROACH[1] < y0 and TARGET[1] > y1
    assert x0 < _crossing_x(APPROACH, TARGET, y1) < x1
    # From the yield line the whole segment lies north of the house.
    assert min(YIELD[1], TARGET[1]) > y1
    assert np.hypot(*(TARGET - APPROACH)) < EGO.max_range


def test_point_hidden_from_approach_visible_from_yield_line():
    """The house hides TARGET from route s = s_stop − 30 but not from the yield line."""
    box = [vehicle_box(*TARGET, 0.0, *CAR)]
    assert not visible_objects(APPROACH, np.pi / 2, TARGET[None], box, [J.house], EGO)[0]
    assert visible_objects(YIELD, np.pi / 2, TARGET[None], box, [J.house], EGO)[0]


def test_shadow_polygon_contains_hidden_point_only():
    """The house's shadow contains TARGET seen from the approach, not from the yield line."""
    (sh_app,) = shadow_polygons(APPROACH, [J.house], EGO.max_range)
    (sh_yield,) = shadow_polygons(YIELD, [J.house], EGO.max_range)
    assert sh_app.contains(shapely.Point(TARGET))
    assert not sh_yield.contains(shapely.Point(TARGET))
    for sh, viewer in ((sh_app, APPROACH), (sh_yield, YIELD)):
        assert sh.covers(J.house)
        vertices = shapely.get_coordinates(sh)
        assert np.max(np.hypot(*(vertices - viewer).T)) <= EGO.max_range + 1e-9


@pytest.mark.parametrize("s", [J.s_stop - 60.0, J.s_stop - 30.0, J.s_stop - 5.0, J.s_stop])
def test_shadow_agrees_with_line_of_sight(s):
    """Away from its boundary, a point is in the shadow iff the house blocks its sight line."""
    viewer = J.ego_route.point_at(s)[0]
    (sh,) = shadow_polygons(viewer, [J.house], 60.0)
    rng = np.random.default_rng(3)
    r = 58.0 * np.sqrt(rng.random(4000))
    phi = rng.uniform(-np.pi, np.pi, 4000)
    pts = viewer + np.column_stack([r * np.cos(phi), r * np.sin(phi)])
    far = shapely.distance(sh.boundary, shapely.points(pts)) > 0.05
    in_shadow = shapely.contains_xy(sh, pts[:, 0], pts[:, 1])
    seen = visible(viewer, pts, [J.house], 60.0)
    assert np.count_nonzero(far) > 3000
    np.testing.assert_array_equal(in_shadow[far], ~seen[far])


def test_vehicle_box_geometry():
    """A 4 × 2 m box heading north at (1, 2) spans x ∈ [0, 2], y ∈ [0, 4]."""
    b = vehicle_box(1.0, 2.0, np.pi / 2, 4.0, 2.0)
    np.testing.assert_allclose(b.bounds, (0.0, 0.0, 2.0, 4.0), atol=1e-12)
    assert b.area == pytest.approx(8.0)
    assert b.is_valid


def test_vehicle_between_viewer_and_object_hides_it():
    """A car on the sight segment hides TARGET (but is itself seen); without it TARGET is seen."""
    mid = 0.5 * (YIELD + TARGET)
    heading = float(np.arctan2(*(TARGET - YIELD)[::-1]))
    pts = np.vstack([TARGET, mid])
    boxes = [vehicle_box(*TARGET, 0.0, *CAR), vehicle_box(*mid, heading, *CAR)]
    vis = visible_objects(YIELD, np.pi / 2, pts, boxes, [J.house], EGO)
    np.testing.assert_array_equal(vis, [False, True])
    assert visible_objects(YIELD, np.pi / 2, pts[:1], boxes[:1], [J.house], EGO)[0]
    # Moved 5 m north of the segment, the car no longer blocks.
    boxes[1] = vehicle_box(mid[0], mid[1] + 5.0, heading, *CAR)
    pts[1, 1] += 5.0
    np.testing.assert_array_equal(visible_objects(YIELD, 0.0, pts, boxes, [], EGO), [True, True])


def test_infrastructure_fov_restricts_detection():
    """With the infra FOV polygon, an object west of x = −85 is never detected, TARGET always."""
    infra = SensorParams(max_range=150.0, sigma_pos=0.0, sigma_v=0.0, p_detect=1.0)
    mast = np.array([0.0, 6.0])
    states = np.array([[*TARGET, 0.0, 8.0], [-100.0, -1.75, 0.0, 8.0]])
    assert not J.infra_fov.covers(shapely.Point(states[1, :2]))
    rng = np.random.default_rng(0)
    mask, noisy = detect(rng, mast, -np.pi / 2, states, *CAR, [J.house], infra, J.infra_fov)
    np.testing.assert_array_equal(mask, [True, False])
    np.testing.assert_array_equal(noisy[0], states[0])
    assert np.all(np.isnan(noisy[1]))
    mask, _ = detect(rng, mast, -np.pi / 2, states, *CAR, [J.house], infra)
    np.testing.assert_array_equal(mask, [True, True])


def _ring_states(n: int, radius: float) -> np.ndarray:
    """n objects on a circle around the origin, 1 m boxes far apart: all mutually visible."""
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([radius * np.cos(phi), radius * np.sin(phi), phi, np.full(n, 10.0)])


def test_detection_rate_and_noise_statistics():
    """20,000 detections: rate within 3 SE of p_detect, noise std within 3 % of σ, mean ≈ 0."""
    p = SensorParams(sigma_pos=0.3, sigma_v=0.5, p_detect=0.95)
    states = _ring_states(100, 30.0)
    boxes = [vehicle_box(*s[:3], 1.0, 1.0) for s in states]
    assert np.all(visible_objects((0.0, 0.0), 0.0, states[:, :2], boxes, [], p))
    rng = np.random.default_rng(12345)
    masks, errs = [], []
    for _ in range(200):
        mask, noisy = detect(rng, (0.0, 0.0), 0.0, states, 1.0, 1.0, [], p)
        masks.append(mask)
        errs.append((noisy - states)[mask])
    mask, err = np.concatenate(masks), np.concatenate(errs)
    n = mask.size
    assert n == 20_000
    se = np.sqrt(p.p_detect * (1 - p.p_detect) / n)
    assert abs(mask.mean() - p.p_detect) < 3 * se
    for col, sigma in ((0, p.sigma_pos), (1, p.sigma_pos), (3, p.sigma_v)):
        assert abs(err[:, col].std() / sigma - 1.0) < 0.03
        assert abs(err[:, col].mean()) < 4 * sigma / np.sqrt(len(err))
    np.testing.assert_array_equal(err[:, 2], 0.0)


def test_detection_is_deterministic_given_the_generator():
    """Equal seeds give identical outputs (NaN where not detected)."""
    states = _ring_states(50, 20.0)
    out = [detect(np.random.default_rng(7), (0, 0), 0.0, states, 1.0, 1.0, [], EGO) for _ in "ab"]
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])


def test_out_of_range_and_out_of_fov_never_detected():
    """With p_detect = 1, objects beyond range or outside the FOV are never detected."""
    p = SensorParams(max_range=50.0, fov_half_angle=np.pi / 4, p_detect=1.0)
    yaw = 0.3
    bearings = yaw + np.array([0.0, np.radians(40.0), -np.radians(40.0), np.radians(50.0), np.pi])
    dists = np.array([49.0, 30.0, 30.0, 30.0, 10.0])
    states = np.column_stack(
        [dists * np.cos(bearings), dists * np.sin(bearings), np.zeros(5), np.ones(5)]
    )
    far = np.array([[50.5 * np.cos(yaw), 50.5 * np.sin(yaw), 0.0, 1.0]])
    states = np.vstack([states, far])
    expected = np.array([True, True, True, False, False, False])
    rng = np.random.default_rng(1)
    for _ in range(200):
        mask, _ = detect(rng, (0.0, 0.0), yaw, states, 1.0, 0.5, [], p)
        np.testing.assert_array_equal(mask, expected)
    rng0 = np.random.default_rng(2)
    never = SensorParams(p_detect=0.0)
    assert not detect(rng0, (0.0, 0.0), yaw, states, 1.0, 0.5, [], never)[0].any()


def test_sensor_params_are_frozen_and_strict():
    """SensorParams rejects unknown fields, invalid values and mutation."""
    with pytest.raises(ValidationError):
        SensorParams(rang=10.0)
    with pytest.raises(ValidationError):
        SensorParams(p_detect=1.5)
    with pytest.raises(ValidationError):
        SensorParams(fov_half_angle=4.0)
    with pytest.raises(ValidationError):
        EGO.max_range = 10.0  # type: ignore[misc]
