"""The junction the planner plans on, from a map's geometry: the part the map readers
(:mod:`cavplan.maps.lanelet2`, :mod:`cavplan.maps.commonroad`) share once each has found,
in its own format, the ego route, its merge point and yield line, the priority road upstream of
the merge point, the opposite lane, the lane widths, the occluders and the speed limit.

Conventions (SI units, x/y [m] in the map's Cartesian frame, s [m] along a path):

* the target lane is the priority road's centre up to the merge point, then the ego route from
  the merge point on; ``target_offset`` = s of the merge point on the target lane − ``s_exit``;
* without an opposite lane in the map it is the target lane mirrored to its left (one lane
  width away, driven the other way);
* the PGA lies ``pga_after_exit`` [m] past the merge point; the priority area is the target lane
  up to it; the infrastructure sees both lanes of the main road from ``infra_fov_length`` [m]
  upstream of the merge point to 10 m past it;
* ``Junction.params`` carries the values the simulation reads (lane widths, the smallest curve
  radius of the route over 2 m windows before the merge point, v_sl, the infrastructure's reach,
  the PGA distance, the main road's length past the merge point); its other fields keep the
  built-in defaults and describe nothing in the map.

Every problem raises :class:`MapError` with a one-line message.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from cavplan.maps.errors import MapError
from cavplan.road import centreline
from cavplan.road.junction import Junction, JunctionParams, _make_lane
from cavplan.road.path import ReferencePath

SPACING = 0.25  # [m] sample spacing of the paths built from a map
DEFAULT_SPEED_KMH = 30.0  # [km/h] speed limit where a map has none
SMOOTH_ABOVE = np.radians(2.0)  # [rad] a centre line with a sharper vertex is smoothed
YIELD_SETBACK = 1.0  # [m] yield line before the priority road where no stop line is mapped


def chain_xy(parts: list[np.ndarray]) -> np.ndarray:
    """Polylines ((N_i, 2) [m]) joined end to start (a repeated joint point is dropped),
    densified to ``SPACING`` [m]: a long straight segment keeps its heading up to its end
    (resampling it as one segment would spread the next bend's turn over half its length)."""
    out = [parts[0]]
    for p in parts[1:]:
        out.append(p[1:] if np.allclose(p[0], out[-1][-1], atol=1e-6) else p)
    xy = np.vstack(out)
    pieces = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = max(int(np.ceil(np.hypot(*(b - a)) / SPACING)), 1)
        u = np.arange(1, n + 1)[:, None] / n
        pieces.append(a + u * (b - a))
    return np.vstack(pieces)


def max_vertex_turn(xy: np.ndarray) -> float:
    """The largest heading change [rad] between consecutive segments of the polyline ``xy``
    ((N, 2) [m]; segments shorter than 1 mm are merged)."""
    d = np.diff(xy, axis=0)
    d = d[np.hypot(*d.T) > 1e-3]
    if d.shape[0] < 2:
        return 0.0
    h = np.arctan2(d[:, 1], d[:, 0])
    return float(np.max(np.abs(np.angle(np.exp(1j * np.diff(h))))))


def centre_path(xy: np.ndarray) -> ReferencePath:
    """The reference path of a map's centre line ``xy`` ((N, 2) [m]): resampled as it is where
    no vertex turns by more than ``SMOOTH_ABOVE`` (the line is as smooth as its sampling can
    tell, e.g. the built-in junction exported), else smoothed
    (:func:`cavplan.road.centreline.smooth_centreline`, deviation ≤ its bound)."""
    if max_vertex_turn(xy) <= SMOOTH_ABOVE:
        return ReferencePath.from_polyline(xy, spacing=SPACING)
    return centreline.to_path(centreline.smooth_centreline(xy, spacing=SPACING))


def _offset_at(centre: ReferencePath, lane, xy: np.ndarray) -> float:
    """The lateral offset [m] from ``centre`` (+ left) of ``lane``'s centre beside ``xy``."""
    near = lane.centre.point_at(lane.centre.to_frenet(xy)[0][:1])
    return float(centre.to_frenet(near)[1][0])


def junction_from_geometry(
    ego_route: ReferencePath, s_exit: float, s_stop: float, upstream_xy: np.ndarray,
    opposite_xy: np.ndarray | None, w_target: float, w_minor: float, house, v_kmh: float,
    pga_after_exit: float, infra_fov_length: float | None, source: str = "map",
    opposite_side: int = 1, parallel_xy: tuple[np.ndarray, ...] = (),
) -> Junction:  # fmt: skip
    """The Junction of a map's geometry (module docstring).

    ``ego_route``: the CAV's route; ``s_exit`` [m] its merge point and ``s_stop`` [m] its yield
    line (0 < s_stop < s_exit, else MapError); ``upstream_xy`` ((N, 2) [m], e.g. from
    :func:`chain_xy`): the priority lane's centre up to the merge point, continued by the route;
    ``opposite_xy`` ((M, 2) [m]): the opposite lane's centre in its driving direction (None: the
    target lane mirrored); ``w_target`` / ``w_minor`` [m]: the main road's and the minor road's
    lane widths; ``house``: the occluders (a shapely geometry, possibly empty); ``v_kmh``
    [km/h]: the main road's speed limit; ``pga_after_exit`` [m]: the PGA past the merge point
    (the route must reach it); ``infra_fov_length`` [m]: the infrastructure's reach upstream of
    the merge point (None: the JunctionParams default); ``source`` names the map in errors;
    ``opposite_side``: the side of the target lane the opposite lane lies on (+1 left, as in
    right-hand traffic, −1 right), where the mirrored one goes (beyond the other lanes of the
    target lane's direction on that side); ``parallel_xy``: the centres ((K, 2) [m], in
    their driving direction) of those other lanes, of width ``w_target``, nearest first."""
    if infra_fov_length is None:
        infra_fov_length = JunctionParams().infra_fov_length
    if not 0.0 < s_stop < s_exit:
        raise MapError(f"{source}: the yield line is not on the route before the merge point")
    after = ego_route.s >= s_exit
    # one smoothed line: the two paths meet at the merge point with a kink of up to twice the
    # smoothing's deviation bound, which a resampling would turn into a curvature spike
    target_centre = centre_path(chain_xy([upstream_xy, ego_route.xy[after]]))
    merge_xy = ego_route.point_at(np.array([s_exit]))
    s_merge_target = float(target_centre.to_frenet(merge_xy)[0][0])
    target_lane = _make_lane(target_centre, w_target, "target")
    side = -1.0 if opposite_side < 0 else 1.0
    parallel = []
    for k, xy in enumerate(parallel_xy, start=1):
        centre = ReferencePath.from_polyline(xy, spacing=SPACING)
        parallel.append(_make_lane(centre, w_target, f"parallel{k}"))
    if opposite_xy is None:
        # beyond the other lanes of this direction on that side
        n_side = sum(1 for ln in parallel if _offset_at(target_centre, ln, merge_xy) * side > 0)
        opposite_xy = target_centre.offset(side * w_target * (1 + n_side)).xy[::-1]
    opp_centre = ReferencePath.from_polyline(opposite_xy, spacing=SPACING)
    opposite_lane = _make_lane(opp_centre, w_target, "opposite")
    ego_lane = _make_lane(ego_route, w_minor, "ego")
    s_pga = s_exit + pga_after_exit
    if s_pga > ego_route.length:
        raise MapError(f"{source}: the route ends before the PGA ({pga_after_exit:g} m past "
                       "merging)")  # fmt: skip
    offset = s_merge_target - s_exit

    def along(centre: ReferencePath, s0: float, s1: float) -> Polygon:
        """The strip [s0, s1] [m] of the lane of width w_target around ``centre``."""
        s = np.linspace(max(s0, 0.0), min(s1, centre.length), 200)
        left = centre.from_frenet(s, np.full_like(s, 0.5 * w_target))
        right = centre.from_frenet(s, np.full_like(s, -0.5 * w_target))
        return shapely.make_valid(Polygon(np.vstack([left, right[::-1]])))

    def along_target(s0: float, s1: float) -> Polygon:
        return along(target_centre, s0, s1)

    def beside(s0: float, s1: float) -> Polygon:
        """The target lane's strip [s0, s1] [m] and the opposite lane's beside it (it runs
        the other way)."""
        ends = target_centre.point_at(np.array([max(s0, 0.0), min(s1, target_centre.length)]))
        u = opp_centre.to_frenet(ends)[0]
        strip = along(opp_centre, float(u.min()), float(u.max()))
        return shapely.union(along_target(s0, s1), strip)

    kappa = np.abs(ego_route.kappa[(ego_route.s <= s_exit) & (ego_route.s >= s_stop - 30.0)])
    n_win = max(int(round(2.0 / SPACING)), 1)  # the sharpest curvature over 2 m windows
    k_smooth = np.convolve(kappa, np.ones(n_win) / n_win, mode="valid") if kappa.size >= n_win \
        else kappa  # fmt: skip
    k_max = float(k_smooth.max()) if k_smooth.size else 0.0
    radius = 1.0 / k_max if k_max > 1e-6 else 1e3
    curving = np.flatnonzero(np.abs(ego_route.kappa[ego_route.s <= s_exit]) > 1e-3)
    s_curve_start = float(ego_route.s[curving[0]]) if curving.size else s_stop
    # both directions of the main road
    infra = beside(s_merge_target - infra_fov_length, s_merge_target + 10.0)
    for ln in parallel:  # and the other lanes of the target lane's direction
        u = ln.centre.to_frenet(target_centre.point_at(np.array(
            [max(s_merge_target - infra_fov_length, 0.0),
             min(s_merge_target + 10.0, target_centre.length)])))[0]  # fmt: skip
        infra = shapely.union(infra, along(ln.centre, float(u.min()), float(u.max())))
    params = JunctionParams(
        lane_width=w_target, minor_lane_width=w_minor, s_curve_radius=radius, turn_radius=radius,
        pga_after_exit=pga_after_exit, v_sl_kmh=v_kmh, infra_fov_length=infra_fov_length,
        main_road_east=max(float(target_centre.length - s_merge_target), pga_after_exit + 1.0),
    )  # fmt: skip
    return Junction(
        params=params, ego_route=ego_route, ego_lane=ego_lane, target_lane=target_lane,
        opposite_lane=opposite_lane, house=house, infra_fov=infra,
        priority_lanes=(along_target(0.0, s_pga + offset),), s_stop=s_stop,
        s_curve_start=s_curve_start, s_exit=s_exit, s_pga=s_pga, target_offset=offset,
        v_sl=v_kmh / 3.6, parallel_lanes=tuple(parallel),
    )  # fmt: skip
