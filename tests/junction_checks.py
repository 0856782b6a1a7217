"""Shared assertions of the map-loader tests (not a test module)."""

from __future__ import annotations

import numpy as np
import pytest


def assert_same_junction(j, b) -> None:
    """A junction loaded from a map file equals the built-in one ``b`` it was exported from:
    key positions (2 mm), v_sl, the route (2 mm), occluder, FOV, priority area and lanes
    (1e-2 m² of symmetric difference) and the curve radius from the centre line (5 %; the
    built-in arcs are 12.5 m)."""
    for key in ("s_stop", "s_exit", "s_pga", "target_offset"):
        assert getattr(j, key) == pytest.approx(getattr(b, key), abs=2e-3), key
    assert j.v_sl == pytest.approx(b.v_sl)
    s = np.linspace(0.0, b.ego_route.length, 400)
    assert np.max(np.hypot(*(j.ego_route.point_at(s) - b.ego_route.point_at(s)).T)) < 2e-3
    for name in ("house", "infra_fov"):
        assert getattr(j, name).symmetric_difference(getattr(b, name)).area < 1e-2, name
    assert j.priority_lanes[0].symmetric_difference(b.priority_lanes[0]).area < 1e-2
    assert j.target_lane.polygon.symmetric_difference(b.target_lane.polygon).area < 1e-2
    assert j.opposite_lane.polygon.symmetric_difference(b.opposite_lane.polygon).area < 1e-2
    assert j.params.turn_radius == pytest.approx(12.5, rel=0.05)
