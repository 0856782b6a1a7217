"""Line of sight: which world points a viewer can see past polygonal occluders.

A point is visible from the viewer if it lies within ``max_range`` [m] (Euclidean, inclusive)
and the straight segment viewer → point does not meet the INTERIOR of any occluder. Grazing an
occluder's boundary (touching an edge or a corner) does not block the view; a point inside an
occluder, or a viewer inside one, is not visible.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.base import BaseGeometry

from cavplan.road.junction import Junction

_INTERIORS_MEET = "T********"  # DE-9IM: interior(sight line) ∩ interior(occluder) ≠ ∅


def _as_viewer(viewer_xy: ArrayLike) -> NDArray[np.float64]:
    viewer = np.asarray(viewer_xy, dtype=float).reshape(-1)
    if viewer.shape != (2,) or not np.all(np.isfinite(viewer)):
        raise ValueError(f"viewer_xy must be 2 finite numbers, got {viewer_xy!r}")
    return viewer


def visible(
    viewer_xy: ArrayLike,
    points_xy: ArrayLike,
    occluders: Sequence[BaseGeometry],
    max_range: float,
) -> NDArray[np.bool_]:
    """Visibility (M,) of ``points_xy`` (M, 2) [m] from ``viewer_xy`` (2,) [m].

    True where the point is within ``max_range`` [m] of the viewer and the sight segment does
    not intersect the interior of any of the (polygonal) ``occluders``. Vectorised: the sight
    segments are built with ``shapely.linestrings``, candidate pairs come from an STRtree query
    and are confirmed with a DE-9IM pattern.
    """
    viewer = _as_viewer(viewer_xy)
    pts = np.asarray(points_xy, dtype=float)
    if pts.ndim == 1 and pts.shape == (2,):
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise ValueError("points_xy must be a finite (M, 2) array")
    if np.isnan(max_range) or max_range < 0.0:
        raise ValueError(f"max_range must be ≥ 0, got {max_range}")
    dist = np.hypot(pts[:, 0] - viewer[0], pts[:, 1] - viewer[1])
    result = dist <= max_range
    polys = [g for g in occluders if g is not None and not g.is_empty]
    idx = np.flatnonzero(result)
    if not polys or idx.size == 0:
        return result
    coords = np.empty((idx.size, 2, 2))
    coords[:, 0, :] = viewer
    coords[:, 1, :] = pts[idx]
    sight = shapely.linestrings(coords)
    degenerate = dist[idx] == 0.0  # point at the viewer: test the point itself
    if np.any(degenerate):
        sight[degenerate] = shapely.points(pts[idx[degenerate]])
    tree = shapely.STRtree(polys)
    line_i, poly_i = tree.query(sight, predicate="intersects")
    hits = shapely.relate_pattern(sight[line_i], tree.geometries[poly_i], _INTERIORS_MEET)
    blocked = np.zeros(idx.size, dtype=bool)
    blocked[line_i[hits]] = True
    result[idx[blocked]] = False
    return result


def end_of_sight_upstream(
    junction: Junction,
    viewer_xy: ArrayLike,
    max_range: float,
    step: float = 1.0,
    extra_occluders: Sequence[BaseGeometry] = (),
) -> float:
    """Contiguous visible distance [m] upstream (west) of the merge point on the target lane.

    Target-lane centre points are sampled every ``step`` [m] upstream from the merge point
    (x = 0, target-lane s = ego_to_target(s_exit)), up to min(max_range, distance to the lane's
    start). Returns the largest sampled distance such that all samples from the merge point up
    to it are visible from ``viewer_xy`` (occluders: the house plus ``extra_occluders``, sensor
    range ``max_range`` from the viewer); 0.0 if the merge point itself is not visible.
    """
    if not (np.isfinite(step) and step > 0.0):
        raise ValueError(f"step must be a positive finite number, got {step}")
    if np.isnan(max_range) or max_range < 0.0:
        raise ValueError(f"max_range must be ≥ 0, got {max_range}")
    s_merge = float(junction.ego_to_target(junction.s_exit))
    cap = float(min(max_range, s_merge))
    n = int(np.floor(cap / step + 1e-9))
    u = np.arange(n + 1) * step
    if cap - u[-1] > 1e-9:
        u = np.append(u, cap)
    pts = junction.target_lane.centre.point_at(s_merge - u)
    vis = visible(viewer_xy, pts, (junction.house, *extra_occluders), max_range)
    if not vis[0]:
        return 0.0
    if np.all(vis):
        return float(u[-1])
    first_hidden = int(np.argmin(vis))
    return float(u[first_hidden - 1])
