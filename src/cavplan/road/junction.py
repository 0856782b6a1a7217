"""The built-in occluded yield junction: ego route, lanes, yield line, occluding house, sensors.

World frame: x east, y north [m]; headings [rad] counter-clockwise from east; right-hand traffic.

* Main road along x, centre line y = 0, two lanes of width ``lane_width``: the eastbound TARGET
  lane (centre y = −lane_width/2, traffic from the left, i.e. from the west, with priority) and
  the westbound OPPOSITE lane (centre y = +lane_width/2), from x = −main_road_west to
  x = +main_road_east.
* Ego route (the CAV): a straight approach heading north on a minor road from the south, then an
  S-curve (LEFT arc, straight, RIGHT arc of 90° + left angle) that joins the target lane centre at
  the merge point (0, −lane_width/2) heading east, then east along the target lane centre. It is
  built backwards from the merge point, so the geometry closes exactly.
* Key ego arc lengths [m]: ``s_curve_start`` (start of the left arc), ``s_stop`` (yield line,
  where the route crosses y = −lane_width − yield_line_setback), ``s_exit`` (end of the right
  arc, the merge point, x = 0) and ``s_pga = s_exit + pga_after_exit`` (point of guaranteed
  arrival: where the rule changes after the turn).
* For s_ego ≥ s_exit the route coincides with the target lane centre and
  ``s_target = s_ego + target_offset``.

House defaults (checked by ``tests/test_road.py``): north-east corner (−16.0, −6.5), 26 m (x) by
10 m (y), i.e. x ∈ [−42, −16], y ∈ [−16.5, −6.5]. The 12 m wide house first proposed only hid
the target-lane point (−40, −1.75) from approach positions up to ~11 m south of y = −31.8 m; a
sight line from anywhere on the approach (x = −6.65) to that point crosses y = −6.5 at
x ∈ (−40, −34.7], so the west edge must lie at x ≤ −40 (chosen −42, 2 m margin). The house clears
the ego lane by 1.75 m (at y = −14.25) and the main road by 3 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.optimize import brentq
from shapely.geometry import Polygon, box

from cavplan.road.path import ReferencePath

FloatArray = NDArray[np.float64]
PositiveFloat = Annotated[float, Field(gt=0)]

SAMPLE_SPACING = 0.25  # [m] maximum sample distance of the built-in paths
_SAMPLE_MERGE_TOL = 1e-6  # [m] extra samples closer than this to a regular one are not added


class JunctionParams(BaseModel):
    """Geometry and legal parameters of the occluded yield junction (SI; angles in degrees)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    lane_width: float = Field(3.5, gt=0, description="main road lane width [m]")
    main_road_west: float = Field(200.0, gt=0, description="main road extent west of x=0 [m]")
    main_road_east: float = Field(150.0, gt=0, description="main road extent east of x=0 [m]")
    approach_length: float = Field(120.0, gt=0, description="straight minor-road approach [m]")
    s_curve_radius: float = Field(12.5, gt=0, description="radius of the left arc [m]")
    s_curve_left_angle_deg: float = Field(30.0, ge=0, le=80, description="left arc sweep [deg]")
    s_curve_straight: float = Field(5.0, ge=0, description="straight between the arcs [m]")
    turn_radius: float = Field(12.5, gt=0, description="radius of the right turn arc [m]")
    minor_lane_width: float = Field(3.5, gt=0, description="ego (minor road) lane width [m]")
    yield_line_setback: float = Field(
        1.0, ge=0, description="yield line distance south of the main road's south edge [m]"
    )
    pga_after_exit: float = Field(10.0, gt=0, description="s_pga − s_exit [m]")
    v_sl_kmh: float = Field(30.0, gt=0, description="speed limit [km/h]")
    house_east_x: float = Field(-16.0, description="x of the house's north-east corner [m]")
    house_north_y: float = Field(-6.5, description="y of the house's north-east corner [m]")
    house_size: tuple[PositiveFloat, PositiveFloat] = Field(
        (26.0, 10.0), description="house extent (west, south) from its north-east corner [m]"
    )
    infra_fov_length: float = Field(
        85.0, gt=0, description="infrastructure FOV extent west of the merge point [m]"
    )

    @model_validator(mode="after")
    def _check_extents(self) -> JunctionParams:
        if self.pga_after_exit >= self.main_road_east:
            raise ValueError("pga_after_exit must be smaller than main_road_east")
        return self


@dataclass(frozen=True, eq=False)
class Lane:
    """A lane: centre line in the driving direction, width [m], boundaries and area."""

    centre: ReferencePath
    width: float
    left: ReferencePath  # centre offset by +width/2 (left of the driving direction)
    right: ReferencePath  # centre offset by −width/2
    polygon: Polygon
    name: str


@dataclass(frozen=True, eq=False)
class Junction:
    """The built junction. s values are ego-route arc lengths [m]; v_sl [m/s]."""

    params: JunctionParams
    ego_route: ReferencePath
    ego_lane: Lane
    target_lane: Lane
    opposite_lane: Lane
    house: Polygon
    infra_fov: Polygon
    priority_lanes: tuple[Polygon, ...]
    s_stop: float
    s_curve_start: float
    s_exit: float
    s_pga: float
    target_offset: float
    v_sl: float
    # the other lanes of the target lane's direction (a multi-lane priority road; none on the
    # built-in junction), named "parallel1", "parallel2", … nearest first
    parallel_lanes: tuple[Lane, ...] = ()

    def ego_to_target(self, s_ego: ArrayLike) -> FloatArray:
        """Target-lane arc length [m] of ego arc length ``s_ego`` [m] (meaningful for ≥ s_exit)."""
        return np.asarray(s_ego, dtype=float) + self.target_offset

    def target_to_ego(self, s_target: ArrayLike) -> FloatArray:
        """Ego arc length [m] of target-lane arc length ``s_target`` [m]."""
        return np.asarray(s_target, dtype=float) - self.target_offset


def ego_to_target(junction: Junction, s_ego: ArrayLike) -> FloatArray:
    """Target-lane arc length [m] of ego arc length ``s_ego`` [m]: s_ego + target_offset."""
    return junction.ego_to_target(s_ego)


def target_to_ego(junction: Junction, s_target: ArrayLike) -> FloatArray:
    """Ego arc length [m] of target-lane arc length ``s_target`` [m]: s_target − target_offset."""
    return junction.target_to_ego(s_target)


def speed_limit_at(junction: Junction, s_ego: ArrayLike) -> FloatArray:
    """Legal speed limit [m/s] at ego arc lengths ``s_ego`` [m] (v_sl everywhere)."""
    return np.full(np.shape(np.atleast_1d(np.asarray(s_ego, dtype=float))), junction.v_sl)


# ---------------------------------------------------------------------------- route geometry


@dataclass(frozen=True)
class _Piece:
    """Constant-curvature piece: start pose (x0, y0 [m], h0 [rad]), kappa [1/m], length [m]."""

    x0: float
    y0: float
    h0: float
    kappa: float
    length: float


def _piece_pose(piece: _Piece, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact pose (x, y, heading) at distances ``u`` [m] from the piece start."""
    h = piece.h0 + piece.kappa * u
    if piece.kappa == 0.0:
        return piece.x0 + u * np.cos(piece.h0), piece.y0 + u * np.sin(piece.h0), h
    x = piece.x0 + (np.sin(h) - np.sin(piece.h0)) / piece.kappa
    y = piece.y0 - (np.cos(h) - np.cos(piece.h0)) / piece.kappa
    return x, y, h


def _piece_start(
    end: tuple[float, float, float], kappa: float, length: float
) -> tuple[float, float, float]:
    """Start pose of a piece of curvature ``kappa`` and ``length`` ending at pose ``end``."""
    xe, ye, he = end
    h0 = he - kappa * length
    if kappa == 0.0:
        return float(xe - length * np.cos(he)), float(ye - length * np.sin(he)), float(h0)
    x0 = xe - (np.sin(he) - np.sin(h0)) / kappa
    y0 = ye + (np.cos(he) - np.cos(h0)) / kappa
    return float(x0), float(y0), float(h0)


def _route_pieces(p: JunctionParams) -> list[_Piece]:
    """Pieces of the ego route (zero-length ones dropped), built backwards from the merge point."""
    alpha = np.radians(p.s_curve_left_angle_deg)
    spec = [
        (0.0, p.approach_length),
        (1.0 / p.s_curve_radius, p.s_curve_radius * alpha),
        (0.0, p.s_curve_straight),
        (-1.0 / p.turn_radius, p.turn_radius * (0.5 * np.pi + alpha)),
    ]
    merge = (0.0, -0.5 * p.lane_width, 0.0)
    pieces = [_Piece(*merge, 0.0, p.main_road_east)]
    end = merge
    for kappa, length in reversed(spec):
        start = _piece_start(end, kappa, length)
        pieces.insert(0, _Piece(*start, kappa, length))
        end = start
    return [pc for pc in pieces if pc.length > 0.0]


def _sample_route(pieces: list[_Piece], extra_s: FloatArray, spacing: float) -> ReferencePath:
    """Sample the pieces at ≤ ``spacing`` plus the arc lengths ``extra_s``, exact geometry.

    Each piece boundary is sampled at the start pose of the following piece; its curvature is
    the mean of the two adjacent pieces' curvatures (the jump is spread over ±one sample).
    """
    xs, ys, hs, ks, ss = [], [], [], [], []
    s0 = 0.0
    for j, pc in enumerate(pieces):
        last = j == len(pieces) - 1
        n = max(int(np.ceil(pc.length / spacing - 1e-9)), 1)
        u = np.linspace(0.0, pc.length, n + 1)
        local = extra_s[(extra_s > s0) & (extra_s < s0 + pc.length)] - s0
        far = np.min(np.abs(local[:, None] - u[None, :]), axis=1) > _SAMPLE_MERGE_TOL
        u = np.sort(np.concatenate([u, local[far]]))
        if not last:
            u = u[:-1]
        x, y, h = _piece_pose(pc, u)
        k = np.full(u.shape, pc.kappa)
        if j > 0:
            k[0] = 0.5 * (pieces[j - 1].kappa + pc.kappa)
        xs.append(x)
        ys.append(y)
        hs.append(h)
        ks.append(k)
        ss.append(s0 + u)
        s0 += pc.length
    xy = np.column_stack([np.concatenate(xs), np.concatenate(ys)])
    return ReferencePath.from_samples(
        xy, np.concatenate(hs), np.concatenate(ks), s=np.concatenate(ss)
    )


def _route_y(pieces: list[_Piece], s: float) -> float:
    """Exact y [m] of the route at arc length ``s`` [m] (s within the route)."""
    s0 = 0.0
    for pc in pieces:
        if s <= s0 + pc.length or pc is pieces[-1]:
            return float(_piece_pose(pc, np.array([s - s0]))[1][0])
        s0 += pc.length
    raise AssertionError("unreachable")


def _straight_path(x_start: float, x_end: float, y: float, spacing: float) -> ReferencePath:
    """Straight path along y = const from x_start to x_end (heading 0 or π)."""
    n = max(int(np.ceil(abs(x_end - x_start) / spacing - 1e-9)), 1)
    x = np.linspace(x_start, x_end, n + 1)
    heading = 0.0 if x_end > x_start else np.pi
    xy = np.column_stack([x, np.full_like(x, y)])
    return ReferencePath.from_samples(
        xy, np.full_like(x, heading), np.zeros_like(x), s=np.abs(x - x_start)
    )


def _make_lane(centre: ReferencePath, width: float, name: str) -> Lane:
    """Lane of ``width`` [m] around ``centre``; polygon between the two boundary lines."""
    left = centre.offset(0.5 * width)
    right = centre.offset(-0.5 * width)
    polygon = shapely.simplify(Polygon(np.vstack([left.xy, right.xy[::-1]])), 1e-9)
    if not polygon.is_valid:
        raise ValueError(f"lane '{name}' polygon is not valid (self-intersecting boundaries)")
    return Lane(centre=centre, width=width, left=left, right=right, polygon=polygon, name=name)


# ---------------------------------------------------------------------------- builder


def build_junction(params: JunctionParams | None = None) -> Junction:
    """Build the occluded yield junction from ``params`` (defaults if None).

    Raises ValueError if the route starts north of the yield line or if the house overlaps the
    ego lane or the main road.
    """
    p = params if params is not None else JunctionParams()
    w = p.lane_width
    pieces = _route_pieces(p)
    s_curve_start = p.approach_length
    s_exit = sum(pc.length for pc in pieces[:-1])
    y_stop = -w - p.yield_line_setback
    if _route_y(pieces, 0.0) >= y_stop:
        raise ValueError("approach too short: the ego route starts north of the yield line")
    # y increases strictly along the route up to the merge point (heading within (0, π)).
    s_stop = float(brentq(lambda s: _route_y(pieces, s) - y_stop, 0.0, s_exit, xtol=1e-12))
    ego_route = _sample_route(pieces, np.array([s_stop]), SAMPLE_SPACING)
    s_pga = s_exit + p.pga_after_exit

    target_centre = _straight_path(-p.main_road_west, p.main_road_east, -0.5 * w, SAMPLE_SPACING)
    opposite_centre = _straight_path(p.main_road_east, -p.main_road_west, 0.5 * w, SAMPLE_SPACING)
    target_lane = _make_lane(target_centre, w, "target")
    opposite_lane = _make_lane(opposite_centre, w, "opposite")
    ego_lane = _make_lane(ego_route, p.minor_lane_width, "ego")

    size_x, size_y = p.house_size
    house = box(p.house_east_x - size_x, p.house_north_y - size_y, p.house_east_x, p.house_north_y)
    main_road = box(-p.main_road_west, -w, p.main_road_east, w)
    if house.intersects(ego_lane.polygon):
        raise ValueError("the house overlaps the ego lane")
    if house.intersects(main_road):
        raise ValueError("the house overlaps the main road")

    infra_fov = box(-p.infra_fov_length, -w, 10.0, w)
    x_pga = s_pga - s_exit
    priority_lanes = (box(-p.main_road_west, -w, x_pga, 0.0),)
    return Junction(
        params=p,
        ego_route=ego_route,
        ego_lane=ego_lane,
        target_lane=target_lane,
        opposite_lane=opposite_lane,
        house=house,
        infra_fov=infra_fov,
        priority_lanes=priority_lanes,
        s_stop=s_stop,
        s_curve_start=s_curve_start,
        s_exit=s_exit,
        s_pga=s_pga,
        target_offset=p.main_road_west - s_exit,
        v_sl=p.v_sl_kmh / 3.6,
    )


BUILTIN_MAPS: dict[str, type[JunctionParams]] = {"occluded_yield_junction": JunctionParams}


def load_builtin(name: str, **overrides: object) -> Junction:
    """Build a built-in map by name, with parameter overrides (validated by pydantic)."""
    if name not in BUILTIN_MAPS:
        known = ", ".join(sorted(BUILTIN_MAPS))
        raise ValueError(f"unknown built-in map '{name}'; known: {known}")
    return build_junction(BUILTIN_MAPS[name](**overrides))
