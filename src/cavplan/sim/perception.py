"""Perception model of the simulator: occlusion shadows, vehicle boxes, noisy detections.

World frame as in :mod:`cavplan.road.junction` (x east, y north [m]; yaw [rad] counter-clockwise
from east). A sensor at ``viewer_xy`` with heading ``viewer_yaw`` sees an object if its centre is

* within ``SensorParams.max_range`` [m] (inclusive),
* within the field of view, |wrap(bearing − viewer_yaw)| ≤ ``fov_half_angle`` [rad] (inclusive),
* and the sight segment viewer → centre does not meet the interior of a static occluder (the
  house) or of any OTHER object's box (vehicles occlude each other; grazing a boundary does not
  block, as in :func:`cavplan.road.visibility.visible`).

A visible object is detected with probability ``p_detect``; a detection reports x, y with
Gaussian noise of std ``sigma_pos`` [m] and v with std ``sigma_v`` [m/s] (yaw unchanged).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.geometry.base import BaseGeometry

from cavplan.road.geometry import box_corners
from cavplan.road.visibility import visible

_INTERIORS_MEET = "T********"  # DE-9IM: interior(sight line) ∩ interior(box) ≠ ∅
_DISC_QUAD_SEGS = 64  # segments per quarter circle of the range disc


class SensorParams(BaseModel):
    """Sensor parameters (defaults: the ego vehicle's 360° sensor set)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_range: float = Field(80.0, gt=0, description="detection range [m]")
    fov_half_angle: float = Field(
        np.pi, ge=0, le=np.pi, description="field-of-view half angle [rad] (π: 360°)"
    )
    sigma_pos: float = Field(0.3, ge=0, description="std of the x and y noise [m]")
    sigma_v: float = Field(0.3, ge=0, description="std of the speed noise [m/s]")
    p_detect: float = Field(
        0.95, ge=0, le=1, description="detection probability of a visible object"
    )
    mutual_occlusion: bool = Field(
        True, description="other objects block the view (False: a sensor mounted high on a pole)"
    )


def _as_xy(viewer_xy: ArrayLike) -> NDArray[np.float64]:
    viewer = np.asarray(viewer_xy, dtype=float).reshape(-1)
    if viewer.shape != (2,) or not np.all(np.isfinite(viewer)):
        raise ValueError(f"viewer_xy must be 2 finite numbers, got {viewer_xy!r}")
    return viewer


def _ring_shadow(viewer: NDArray[np.float64], ring: NDArray[np.float64], far: float) -> list:
    """Shadow pieces behind every edge of a closed ring (K+1, 2) seen from ``viewer``.

    Each edge (a, b) gives the polygon a, b, b', m', a' with a', b' the vertices pushed radially
    to distance ``far`` [m] and m' the point at ``far`` on the bisecting ray (keeps the piece
    simple even when the edge subtends almost 180°). Edges collinear with the viewer are dropped.
    """
    a, b = ring[:-1] - viewer, ring[1:] - viewer
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    keep = (np.abs(cross) > 1e-12 * np.maximum(na * nb, 1e-300)) & (na > 0) & (nb > 0)
    a, b, na, nb = a[keep], b[keep], na[keep], nb[keep]
    if a.shape[0] == 0:
        return []
    ua, ub = a / na[:, None], b / nb[:, None]
    bis = ua + ub
    bis /= np.linalg.norm(bis, axis=1)[:, None]
    coords = viewer + np.stack([a, b, far * ub, far * bis, far * ua], axis=1)
    return list(shapely.polygons(coords))


def shadow_polygons(
    viewer_xy: ArrayLike, occluders: Sequence[BaseGeometry], max_range: float
) -> list[Polygon | MultiPolygon]:
    """Region [m²] hidden behind each occluder from ``viewer_xy`` (2,) [m], clipped to the disc.

    One entry per occluder (same order; empty if the occluder casts no shadow within range): the
    union of the occluder itself and, for each of its edges, the quadrilateral spanned by the edge
    and its radial projection to 2·max(``max_range``, farthest vertex distance) [m], intersected
    with the disc of radius ``max_range`` [m] (a 256-gon) around the viewer. A viewer inside an
    occluder sees nothing: its shadow is the whole disc. Intended for drawing; use
    :func:`visible_objects` / :func:`cavplan.road.visibility.visible` for decisions.
    """
    viewer = _as_xy(viewer_xy)
    if not (np.isfinite(max_range) and max_range > 0.0):
        raise ValueError(f"max_range must be a positive finite number, got {max_range}")
    disc = Point(viewer).buffer(max_range, quad_segs=_DISC_QUAD_SEGS)
    shadows: list[Polygon | MultiPolygon] = []
    for occ in occluders:
        if occ is None or occ.is_empty:
            shadows.append(Polygon())
            continue
        if shapely.contains_xy(occ, viewer[0], viewer[1]):
            shadows.append(disc)
            continue
        pieces: list = [occ]
        for poly in shapely.get_parts(occ):
            rings = [poly.exterior, *poly.interiors]
            pts = np.asarray(poly.exterior.coords)[:, :2]
            far = 2.0 * max(max_range, float(np.max(np.linalg.norm(pts - viewer, axis=1))))
            for ring in rings:
                pieces += _ring_shadow(viewer, np.asarray(ring.coords)[:, :2], far)
        shadows.append(shapely.intersection(shapely.unary_union(pieces), disc))
    return shadows


def _box_corners(x, y, yaw, length, width) -> NDArray[np.float64]:
    """Corners (N, 4, 2) [m] of centred rectangles (the d_Lane metric's box, FL, FR, RR, RL)."""
    return box_corners(
        *(np.atleast_1d(np.asarray(v, dtype=float)) for v in (x, y, yaw, length, width))
    )


def vehicle_box(x: float, y: float, yaw: float, length: float, width: float) -> Polygon:
    """Rectangle of ``length`` × ``width`` [m] centred at (``x``, ``y``) [m], heading ``yaw``."""
    if not (length > 0 and width > 0):
        raise ValueError(f"length and width must be > 0, got {length}, {width}")
    return shapely.polygons(_box_corners(x, y, yaw, length, width))[0]


def vehicle_boxes(states: ArrayLike, lengths: ArrayLike, widths: ArrayLike) -> list[Polygon]:
    """Boxes of a batch of states (N, ≥3: x, y, yaw, ...) [m, m, rad]; lengths, widths [m]."""
    st = np.asarray(states, dtype=float).reshape(-1, np.shape(states)[-1])
    lengths, widths = np.broadcast_to(lengths, st.shape[:1]), np.broadcast_to(widths, st.shape[:1])
    if np.any(lengths <= 0) or np.any(widths <= 0):
        raise ValueError("lengths and widths must be > 0")
    return list(shapely.polygons(_box_corners(st[:, 0], st[:, 1], st[:, 2], lengths, widths)))


def visible_objects(
    viewer_xy: ArrayLike,
    viewer_yaw: float,
    objects_xy: ArrayLike,
    object_boxes: Sequence[BaseGeometry],
    static_occluders: Sequence[BaseGeometry],
    p: SensorParams,
) -> NDArray[np.bool_]:
    """Visibility (N,) of objects with centres ``objects_xy`` (N, 2) [m] and boxes (N).

    Range and static occlusion come from :func:`cavplan.road.visibility.visible`; the FOV test
    is |wrap(bearing − ``viewer_yaw``)| ≤ ``p.fov_half_angle`` [rad]; object i is then hidden if
    its sight segment meets the interior of box j ≠ i. The viewer's own box must not be among
    ``object_boxes`` (it would hide everything).
    """
    viewer = _as_xy(viewer_xy)
    pts = np.asarray(objects_xy, dtype=float).reshape(-1, 2)
    n = pts.shape[0]
    if len(object_boxes) != n:
        raise ValueError(f"need one box per object: {len(object_boxes)} boxes, {n} objects")
    if n == 0:
        return np.zeros(0, dtype=bool)
    result = visible(viewer, pts, static_occluders, p.max_range)
    d = pts - viewer
    dist = np.hypot(d[:, 0], d[:, 1])
    if p.fov_half_angle < np.pi:
        off = np.abs(np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - viewer_yaw))))
        result &= (off <= p.fov_half_angle) | (dist == 0.0)
    idx = np.flatnonzero(result)
    if idx.size == 0 or n == 1 or not p.mutual_occlusion:
        return result
    coords = np.empty((idx.size, 2, 2))
    coords[:, 0, :], coords[:, 1, :] = viewer, pts[idx]
    sight = shapely.linestrings(coords)
    degenerate = dist[idx] == 0.0
    if np.any(degenerate):
        sight[degenerate] = shapely.points(pts[idx[degenerate]])
    boxes = np.asarray(object_boxes, dtype=object)
    tree = shapely.STRtree(boxes)
    line_i, box_j = tree.query(sight, predicate="intersects")
    other = idx[line_i] != box_j
    line_i, box_j = line_i[other], box_j[other]
    hits = shapely.relate_pattern(sight[line_i], boxes[box_j], _INTERIORS_MEET)
    result[idx[np.unique(line_i[hits])]] = False
    return result


def detect(
    rng: np.random.Generator,
    viewer_xy: ArrayLike,
    viewer_yaw: float,
    states: ArrayLike,
    lengths: ArrayLike,
    widths: ArrayLike,
    static_occluders: Sequence[BaseGeometry],
    p: SensorParams,
    fov_polygon: BaseGeometry | None = None,
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Detect objects ``states`` (N, 4: x [m], y [m], yaw [rad], v [m/s]) of given sizes [m].

    Returns ``(mask (N,), noisy (N, 4))``: ``mask`` is True for objects that are visible (see
    :func:`visible_objects`; boxes from ``lengths``, ``widths``), lie inside ``fov_polygon`` if
    given (boundary inclusive; e.g. ``junction.infra_fov`` for the infrastructure sensors) and
    pass a Bernoulli(``p.p_detect``) draw. ``noisy`` holds the measured states (x, y + N(0,
    ``sigma_pos``²), v + N(0, ``sigma_v``²), yaw exact; v is not clipped) and NaN where not
    detected. Exactly N uniforms and N × 3 normals are drawn per call whatever is visible, so
    the output is a deterministic function of the Generator state.
    """
    st = np.asarray(states, dtype=float)
    if st.ndim != 2 or st.shape[1] != 4 or not np.all(np.isfinite(st)):
        raise ValueError("states must be a finite (N, 4) array")
    n = st.shape[0]
    u = rng.random(n)
    noise = rng.standard_normal((n, 3))
    if p.mutual_occlusion:
        boxes = vehicle_boxes(st, lengths, widths)
    else:
        boxes = [Polygon()] * n  # empty boxes hide nothing
    mask = visible_objects(viewer_xy, viewer_yaw, st[:, :2], boxes, static_occluders, p)
    if fov_polygon is not None:
        mask &= shapely.intersects_xy(fov_polygon, st[:, 0], st[:, 1])
    mask &= u < p.p_detect
    noisy = st.copy()
    noisy[:, 0:2] += p.sigma_pos * noise[:, 0:2]
    noisy[:, 3] += p.sigma_v * noise[:, 2]
    noisy[~mask] = np.nan
    return mask, noisy
