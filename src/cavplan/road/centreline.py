"""Smoothed lane centre lines: coarse, kinked map polylines resampled with a bounded deviation.

Units: SI throughout — positions, lengths, deviations and arc length in m, heading in rad
(counter-clockwise from the world x axis, unwrapped), curvature in 1/m (positive turning left).

Method (:func:`smooth_centreline`). The input polyline P is parametrised by its chord arc length
u ∈ [0, L], and x(u), y(u) are fitted by one weighted smoothing spline S,

    min ∫ w(u) |P(u) − S(u)|² du + λ ∫ |S'''(u)|² du,

the functional of ``scipy.interpolate.make_smoothing_spline`` with the penalty one derivative
higher (a quintic smoothing spline: curvature and its rate continuous; a kink rounded with 0.93 ×
the radius of the best circular arc of the same deviation, where the cubic gives 0.83) and with
the data term integrated along the polyline (Gauss–Legendre) instead of summed at its vertices.
It is solved on a clamped quintic B-spline basis (a penalised spline, O'Sullivan 1986), knots
fine only near sharp vertices: one banded Cholesky solve per λ. Details:

* w = 1 + 5t², t ∈ [−1, 1] the position in a segment from its middle, puts the fit of a coarsely
  sampled circle midway between vertices and chord middles (deviation s/2 for a sagitta s; a
  uniform weight leaves it 2s/3 inside the vertices); at an isolated kink w is nearly uniform.
* Beyond each end, P is continued by its mirror image across the end normal, the end tangent
  estimated as on a circle through the end vertices (minmod of the first two vertex turn rates,
  so a kink leaves the segment direction): the ends keep their heading and curvature instead of
  those of a free spline end. With ``pin_ends`` S(0) = P(0), S(L) = P(L) exactly (Lagrange
  multipliers); by default the ends move like the rest of the curve, by at most the bound.
* S is fitted as the chord line P(0)→P(L) plus a residual: a straight input stays straight.
* λ = ℓ⁶ (ℓ [m] the smoothing length) is chosen by bisection on log λ as the SMOOTHEST fit whose
  symmetric Hausdorff distance to P is within the bound: the distances from dense samples of S
  to P and from dense samples of P (every vertex included) to S, each to the part of the other
  curve within ±W of the same u — never below the global (shapely) Hausdorff distance (one
  compiled loop, numba, as in road/frenet_kernel.py).
* Heading and curvature are the spline's analytic derivatives at the returned samples. If even
  the least smooth fit breaks the bound (or for 2 points) the polyline itself is resampled
  linearly (deviation 0).
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, replace

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse
from scipy.interpolate import BSpline
from scipy.linalg import solveh_banded

from cavplan.road.path import ReferencePath, _as_points, distinct_points, wrap_angle

FloatArray = NDArray[np.float64]

# Default bound on the distance between the smoothed and the map centre line [m]. A 1.9 m wide
# car in a 3 m lane has 0.55 m on each side, so 0.2 m leaves it most of that margin; and rounding a
# corner of heading change θ with an arc of radius R moves it by R(1/cos(θ/2) − 1), so 0.2 m lets
# a 23° vertex step be rounded with R up to 9.7 m (a 10° step: R up to 52 m).
MAX_DEVIATION = 0.2
# With a corridor the bound is min(max_deviation, CORRIDOR_FRACTION × the narrowest lane width):
# the centre line never moves by more than a tenth of the width (0.3 m in a 3 m lane).
CORRIDOR_FRACTION = 0.1

_PENALTY_ORDER = 3  # m: the penalty is ∫|S⁽ᵐ⁾|², the spline degree 2m − 1 = 5
_KNOTS_PER_SMOOTHING = 4  # knot spacing ℓ_kink / 4 at a vertex, ℓ_kink the ℓ at which its
# heading change θ alone would reach the bound: 3·bound / (2 sin(θ/2)), as S moves a kink by
# 2 sin(θ/2)·ℓ/3
_MAX_KNOT_SPACING = 1.0  # [m]
_MIN_KNOT_SPACING = 0.01  # [m] bounds of a few mm may then end in the linear fallback
_KNOT_GROWTH = 0.1  # knot spacing grows by 0.1 m per metre away from a sharp vertex
_SMOOTHING_RANGE = (0.5, 24.0)  # ℓ searched in [0.5, 24] × the finest knot spacing (and ≤ L):
# G + λK has a condition number ∝ (ℓ/spacing)⁶; at 24 the solve is still accurate to ~1e-6
_EXTENSION = 3.0  # mirrored input beyond each end, in units of the largest ℓ searched
_ARC_TURN = np.radians(45.0)  # vertex turns up to this may sample an arc (end tangent estimate)
_SEGMENT_WEIGHT = 5.0  # w = 1 + 5t² along each segment, see the module docstring
_MARGIN = 0.02  # fraction of the bound kept for the sampling (1 %) and output chord (1 %) errors
_BISECTION_STEPS = 9  # log ℓ to 0.8 %
_MIN_SPEED = 0.1  # |dS/du| below this (a near-cusp) makes a fit unacceptable


@dataclass(frozen=True, eq=False)
class SmoothedCentreline:
    """Resampled smooth centre line; arrays are read-only. Units in the module docstring."""

    xy: FloatArray  # (M, 2) points [m], consecutive points at most `spacing` apart
    heading: FloatArray  # (M,) heading [rad], unwrapped
    kappa: FloatArray  # (M,) curvature [1/m], analytic derivatives of the spline
    s: FloatArray  # (M,) arc length of the returned polyline [m], s[0] = 0
    deviation: float  # [m] symmetric Hausdorff distance of `xy` to the input polyline
    bound: float  # [m] the bound that applied (max_deviation, narrowed by a corridor)
    smoothing_length: float  # [m] ℓ = λ^(1/6) of the chosen fit; 0 for linear resampling

    def __post_init__(self) -> None:
        for name in ("xy", "heading", "kappa", "s"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


@dataclass(frozen=True)
class RadiusViolation:
    """Where a centre line bends tighter than half its lane width (offset(±w/2) would fail) or
    than the vehicle's minimum turning radius (no speed lets it follow the line there)."""

    s: float  # [m] arc length of the tightest bend (largest |κ|·max(half_width, turning_radius))
    radius: float  # [m] radius of curvature |1/κ| there
    half_width: float  # [m] half the lane width there
    lanelet_id: Hashable | None  # the lanelet whose span holds s, if spans were given
    turning_radius: float = 0.0  # [m] the vehicle's minimum turning radius checked (0: none)

    def __str__(self) -> str:
        where = "" if self.lanelet_id is None else f"lanelet {self.lanelet_id} "
        limit = (
            f"half the lane width {self.half_width:.2f} m"
            if self.radius <= self.half_width
            else f"the vehicle's minimum turning radius {self.turning_radius:.2f} m"
        )
        return (
            f"{where}at s = {self.s:.1f} m: the centre line bends with radius {self.radius:.2f} m,"
            f" tighter than {limit}"
        )


# ---------------------------------------------------------------------------- public API


def smooth_centreline(
    xy: ArrayLike,
    max_deviation: float = MAX_DEVIATION,
    spacing: float = 0.25,
    corridor: tuple[ArrayLike, ArrayLike] | None = None,
    *,
    pin_ends: bool = False,
) -> SmoothedCentreline:
    """Smooth and resample a centre line (N, 2) [m] given in driving order (method: module doc).

    The result stays within ``max_deviation`` [m] (symmetric Hausdorff distance) of the input,
    or within CORRIDOR_FRACTION × the narrowest width of ``corridor`` = (left_xy, right_xy) [m]
    if that is smaller; so do its end points, which ``pin_ends`` holds exactly on the input's
    (on a coarse arc whose half sagitta approaches the bound that bends the ends). Its samples
    are at most ``spacing`` [m] apart (closer where a tight bend needs it). Repeated consecutive
    points are dropped. Raises ValueError for fewer than 2 distinct points, non-finite values,
    a negative bound or a non-positive spacing.
    """
    pts = _as_points(xy)
    if not (np.isfinite(spacing) and spacing > 0.0):
        raise ValueError(f"spacing must be a positive finite number, got {spacing}")
    if not (np.isfinite(max_deviation) and max_deviation >= 0.0):
        raise ValueError(f"max_deviation must be a finite number >= 0, got {max_deviation}")
    pts = distinct_points(pts, "centre line")
    bound = float(max_deviation)
    if corridor is not None:
        bound = min(bound, CORRIDOR_FRACTION * _min_width(*corridor))
    origin = pts[0].copy()  # work near the origin (map coordinates may be UTM, ~1e6 m)
    if pts.shape[0] == 2 or bound == 0.0:
        res = _linear(pts - origin, spacing, bound)
    else:
        res = _smooth(pts - origin, bound, spacing, pin_ends)
    xy = res.xy + origin
    if pin_ends or res.smoothing_length == 0.0:
        xy[0], xy[-1] = pts[0], pts[-1]
    return replace(res, xy=xy)


def to_path(smoothed: SmoothedCentreline) -> ReferencePath:
    """The smoothed centre line as a :class:`ReferencePath` (its samples, heading, κ and s)."""
    return ReferencePath.from_samples(smoothed.xy, smoothed.heading, smoothed.kappa, s=smoothed.s)


def min_radius_violation(
    path: ReferencePath | SmoothedCentreline,
    half_width: ArrayLike,
    lanelet_spans: Sequence[tuple[Hashable, float, float]] | None = None,
    turning_radius: float = 0.0,
) -> RadiusViolation | None:
    """The tightest bend with radius |1/κ| ≤ ``half_width`` [m] (scalar or one per sample) or
    ≤ ``turning_radius`` [m] (a vehicle's minimum turning radius; 0: not checked), or None.

    The first is where ``ReferencePath.offset(±half_width)`` fails (1 − κd ≤ 0), the second
    where a vehicle cannot follow the line at any speed. ``lanelet_spans``
    = [(lanelet_id, s_start [m], s_end [m]), ...] names the lanelet holding the bend (the first
    span with s_start ≤ s ≤ s_end; None if no span holds it).
    """
    s = np.asarray(path.s, dtype=float)
    kappa = np.asarray(path.kappa, dtype=float)
    hw = np.broadcast_to(np.asarray(half_width, dtype=float), s.shape)
    if not np.all(np.isfinite(hw) & (hw > 0.0)):
        raise ValueError("half_width must be positive and finite")
    if not (np.isfinite(turning_radius) and turning_radius >= 0.0):
        raise ValueError(f"turning_radius must be finite and >= 0, got {turning_radius}")
    ratio = np.abs(kappa) * np.maximum(hw, turning_radius)  # = the limiting radius / radius
    i = int(np.argmax(ratio))
    if ratio[i] < 1.0:
        return None
    lanelet_id = None
    for span in lanelet_spans or ():
        lid, s0, s1 = span
        if not (np.isfinite(s0) and np.isfinite(s1) and s1 >= s0):
            raise ValueError(f"lanelet span {span!r} must have finite s_start <= s_end")
        if s0 <= s[i] <= s1:
            lanelet_id = lid
            break
    return RadiusViolation(float(s[i]), float(1.0 / abs(kappa[i])), float(hw[i]), lanelet_id,
                           float(turning_radius))  # fmt: skip


# ---------------------------------------------------------------------------- geometry helpers


@numba.njit(cache=True, nogil=True)
def _directed_distance(q, uq, v, uv, window):  # pragma: no cover - compiled
    """max_j of the distance [m] of q_j to the segments of polyline v that overlap
    [uq_j − window, uq_j + window] in the parameter (at least one segment); uq, uv ascending."""
    n_seg = v.shape[0] - 1
    worst = 0.0
    lo = 0
    for j in range(q.shape[0]):
        while lo < n_seg - 1 and uv[lo + 1] < uq[j] - window:
            lo += 1
        best = math.inf
        i = lo
        while i < n_seg and (i == lo or uv[i] <= uq[j] + window):
            dx, dy = v[i + 1, 0] - v[i, 0], v[i + 1, 1] - v[i, 1]
            ex, ey = q[j, 0] - v[i, 0], q[j, 1] - v[i, 1]
            len2 = dx * dx + dy * dy
            t = 0.0 if len2 == 0.0 else min(max((ex * dx + ey * dy) / len2, 0.0), 1.0)
            best = min(best, (ex - t * dx) ** 2 + (ey - t * dy) ** 2)
            i += 1
        worst = max(worst, best)
    return math.sqrt(worst)


def _min_width(left: ArrayLike, right: ArrayLike) -> float:
    """Narrowest distance [m] between two lane bounds: vertices of each to the other's segments."""
    lft, rgt = _as_points(left, "corridor left"), _as_points(right, "corridor right")
    if lft.shape[0] < 2 or rgt.shape[0] < 2:
        raise ValueError("corridor bounds need at least 2 points each")
    widths = []
    for q, v in ((lft, rgt), (rgt, lft)):
        a, ab = v[None, :-1], np.diff(v, axis=0)[None]
        t = np.sum((q[:, None] - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
        foot = a + np.clip(t, 0.0, 1.0)[..., None] * ab
        widths.append(np.min(np.hypot(*np.moveaxis(q[:, None] - foot, -1, 0))))
    return float(min(widths))


def _linear(pts: FloatArray, spacing: float, bound: float) -> SmoothedCentreline:
    """The polyline itself, every segment split into equal parts ≤ spacing (vertices kept);
    heading and κ as in ReferencePath.from_polyline (segment headings at segment middles)."""
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    s_vertex = np.concatenate([[0.0], np.cumsum(seg_len)])
    parts = np.ceil(seg_len / spacing - 1e-9).astype(int).clip(min=1)
    first = np.repeat(np.cumsum(parts) - parts, parts)
    frac = (np.arange(int(parts.sum())) - first) / np.repeat(parts, parts)
    seg_of = np.repeat(np.arange(seg.shape[0]), parts)
    s = np.concatenate([s_vertex[seg_of] + frac * seg_len[seg_of], [s_vertex[-1]]])
    xy = np.column_stack([np.interp(s, s_vertex, pts[:, 0]), np.interp(s, s_vertex, pts[:, 1])])
    seg_heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    heading = np.interp(s, 0.5 * (s_vertex[:-1] + s_vertex[1:]), seg_heading)
    kappa = np.gradient(heading, s) if pts.shape[0] > 2 else np.zeros_like(s)
    return SmoothedCentreline(xy, heading, kappa, s, 0.0, bound, 0.0)


def _knots(xq: FloatArray, uq: FloatArray, bound: float, h_min: float) -> FloatArray:
    """Knots over [uq[0], uq[-1]] for the polyline xq (parameters uq): spaced ℓ_kink / 4 at each
    vertex (by its heading change), the spacing growing by _KNOT_GROWTH per metre away from it
    up to _MAX_KNOT_SPACING; a knot wherever the integral of 1/spacing passes an integer."""
    inner = uq[1:-1]
    grid = np.union1d(np.linspace(uq[0], uq[-1], int(np.ceil((uq[-1] - uq[0]) / h_min)) + 1), inner)
    cone = np.full(grid.shape, _MAX_KNOT_SPACING)
    np.minimum.at(cone, np.searchsorted(grid, inner), np.maximum(_kink_spacing(xq, bound), h_min))
    # lower envelope of the cones h_i + γ|u − u_i|: two running minima
    g = _KNOT_GROWTH * grid
    spacing = np.minimum(
        g + np.minimum.accumulate(cone - g), np.minimum.accumulate((cone + g)[::-1])[::-1] - g
    )
    count = np.concatenate([[0.0], np.cumsum(np.diff(grid) / (0.5 * (spacing[1:] + spacing[:-1])))])
    knots = np.interp(np.linspace(0.0, count[-1], max(int(np.ceil(count[-1])), 4) + 1), count, grid)
    knots[0], knots[-1] = uq[0], uq[-1]
    return knots


def _kink_spacing(xq: FloatArray, bound: float) -> FloatArray:
    """Knot spacing [m] ℓ_kink / _KNOTS_PER_SMOOTHING at each interior vertex (module header)."""
    seg = np.diff(xq, axis=0)
    turn = np.abs(wrap_angle(np.diff(np.arctan2(seg[:, 1], seg[:, 0]))))
    return 1.5 * bound / np.sin(0.5 * np.maximum(turn, 1e-6)) / _KNOTS_PER_SMOOTHING


def _mirror_extension(pts: FloatArray, length: float) -> FloatArray:
    """The first ``length`` [m] of the polyline mirrored across the line through pts[0] normal
    to the estimated end tangent: the points that lead up to pts[0] (excluded), driving order.

    The tangent is the first segment's direction turned back by half its share of the end turn
    rate, as on a circle through the end vertices; the rate is the minmod of the first two vertex
    turn rates, so an isolated kink (or a lone vertex) leaves the segment's direction, and so do
    turns over _ARC_TURN (corners, not samples of an arc).
    """
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    offset = 0.0
    if pts.shape[0] >= 4:
        turn = wrap_angle(np.diff(np.arctan2(seg[:3, 1], seg[:3, 0])))
        if turn[0] * turn[1] > 0.0 and np.max(np.abs(turn)) <= _ARC_TURN:
            rate = np.abs(turn) / (0.5 * (seg_len[:2] + seg_len[1:3]))
            offset = np.sign(turn[0]) * min(0.5 * seg_len[0] * rate.min(), 0.5 * np.abs(turn).min())
    u = np.concatenate([[0.0], np.cumsum(seg_len)])
    uq = np.union1d(u[(u > 0.0) & (u < length - 1e-9)], [min(length, u[-1])])
    q = np.column_stack([np.interp(uq, u, pts[:, 0]), np.interp(uq, u, pts[:, 1])])
    psi = np.arctan2(seg[0, 1], seg[0, 0]) - offset
    tangent = np.array([np.cos(psi), np.sin(psi)])
    return (q - 2.0 * ((q - pts[0]) @ tangent)[:, None] * tangent)[::-1]


# ---------------------------------------------------------------------------- spline kernel


def _basis(x: FloatArray, t: FloatArray, k: int):
    """Sparse (len(x), n) design matrix of the degree-k B-splines on knots t at x ∈ [t_k, t_n]
    (``extrapolate=True`` only skips scipy's range check, a Python loop over x)."""
    return BSpline.design_matrix(x, t, k, extrapolate=True)


def _derivative_basis(x: FloatArray, t: FloatArray, k: int, order: int):
    """Sparse (len(x), n) matrix of the ``order``-th derivatives of the degree-k B-splines on
    knots t at x, via c'_i = k (c_{i+1} − c_i) / (t_{i+k+1} − t_{i+1}) (de Boor)."""
    op = sparse.identity(t.shape[0] - k - 1, format="csr")
    for _ in range(order):
        n = t.shape[0] - k - 1
        scale = k / (t[k + 1 : k + n] - t[1:n])
        op = sparse.diags([-scale, scale], [0, 1], shape=(n - 1, n), format="csr") @ op
        t, k = t[1:-1], k - 1
    return _basis(x, t, k) @ op


def _upper_banded(m, bandwidth: int) -> FloatArray:
    """Upper banded storage (scipy.linalg.solveh_banded) of a symmetric sparse matrix."""
    ab = np.zeros((bandwidth + 1, m.shape[0]))
    for d in range(bandwidth + 1):
        ab[bandwidth - d, d:] = m.diagonal(d)
    return ab


def _greville(t: FloatArray, k: int) -> FloatArray:
    """Greville abscissae: a linear function's B-spline coefficients are its values there."""
    n = t.shape[0] - k - 1
    return np.mean([t[1 + j : 1 + j + n] for j in range(k)], axis=0)


@dataclass(frozen=True, eq=False)
class _SplineFit:
    """Normal equations (G + λK) c = b of min Σ ω|r − S|² + λ∫|S⁽ᵐ⁾|² for S = Σ c_i B_i of
    degree k = 2m − 1 on the clamped knots t (banded), optionally with S(pins) = 0 (Lagrange)."""

    gram: FloatArray  # upper banded G = Σ ω B Bᵀ over the data nodes
    penalty: FloatArray  # upper banded K = ∫ B⁽ᵐ⁾ B⁽ᵐ⁾ᵀ, exact (Gauss–Legendre)
    rhs: FloatArray  # (n, d) b = Σ ω B r
    pins: FloatArray  # (n, p) Aᵀ: the basis at the pinned parameters

    @classmethod
    def assemble(cls, t, k: int, nodes, weights, values, pins=()) -> _SplineFit:
        """Data term as a weighted sum over ``nodes`` (quadrature nodes or data sites)."""
        b = _basis(nodes, t, k)
        gram = (b.T @ b.multiply(weights[:, None])).tocsr()
        rhs = np.asarray(b.T @ (weights[:, None] * values))
        m = (k + 1) // 2
        x_gl, w_gl = np.polynomial.legendre.leggauss(k - m + 1)  # exact for B⁽ᵐ⁾·B⁽ᵐ⁾
        brk = np.unique(t)
        mid, half = 0.5 * (brk[1:] + brk[:-1]), 0.5 * np.diff(brk)
        bm = _derivative_basis((mid[:, None] + half[:, None] * x_gl).ravel(), t, k, m)
        penalty = (bm.T @ bm.multiply((half[:, None] * w_gl).reshape(-1, 1))).tocsr()
        a_t = np.zeros((gram.shape[0], 0))
        if len(pins):
            a_t = _basis(np.asarray(pins, dtype=float), t, k).T.toarray()
        return cls(_upper_banded(gram, k), _upper_banded(penalty, k), rhs, a_t)

    def coefficients(self, lam: float) -> FloatArray:
        """B-spline coefficients (n, d) of the fit for the smoothing parameter λ."""
        d = self.rhs.shape[1]
        x = solveh_banded(
            self.gram + lam * self.penalty, np.hstack([self.rhs, self.pins]), check_finite=False
        )
        c, y = x[:, :d], x[:, d:]
        if y.shape[1]:  # c − M⁻¹Aᵀ (A M⁻¹ Aᵀ)⁻¹ A c
            c = c - y @ np.linalg.solve(self.pins.T @ y, self.pins.T @ c)
        return c


def _smooth(pts: FloatArray, bound: float, spacing: float, pin_ends: bool) -> SmoothedCentreline:
    """Bisection on log λ for the smoothest spline within ``bound``; see the module docstring."""
    seg_len = np.hypot(*np.diff(pts, axis=0).T)
    uv = np.concatenate([[0.0], np.cumsum(seg_len)])
    length = float(uv[-1])
    chord_dir = (pts[-1] - pts[0]) / length

    def chord(u):
        return pts[0] + u[:, None] * chord_dir

    m, k = _PENALTY_ORDER, 2 * _PENALTY_ORDER - 1
    h = float(np.clip(np.min(_kink_spacing(pts, bound)), _MIN_KNOT_SPACING, _MAX_KNOT_SPACING))
    # the polyline continued by its mirror images beyond both ends, far enough for the widest fit
    ext = _EXTENSION * _SMOOTHING_RANGE[1] * h
    before, after = _mirror_extension(pts, ext), _mirror_extension(pts[::-1], ext)[::-1]
    xq = np.vstack([before, pts, after])
    uq = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xq, axis=0).T))])
    uq -= uq[before.shape[0]]

    def polyline(u):
        return np.column_stack([np.interp(u, uq, xq[:, 0]), np.interp(u, uq, xq[:, 1])])

    knots = _knots(xq, uq, bound, h)
    t = np.concatenate([[uq[0]] * k, knots, [uq[-1]] * k])
    # data term ∫ w |P − chord − R|² du: Gauss–Legendre on each piece between knots and vertices
    brk = np.union1d(knots, uq)
    mid, half = 0.5 * (brk[1:] + brk[:-1]), 0.5 * np.diff(brk)
    x_gl, w_gl = np.polynomial.legendre.leggauss(k + 2)  # exact for w·B_i·B_j
    z = (mid[:, None] + half[:, None] * x_gl).ravel()
    seg = np.clip(np.searchsorted(uq, z, side="right") - 1, 0, uq.shape[0] - 2)
    pos = (2.0 * z - uq[seg] - uq[seg + 1]) / (uq[seg + 1] - uq[seg])
    wz = (half[:, None] * w_gl).ravel() * (1.0 + _SEGMENT_WEIGHT * pos**2)
    pins = (0.0, length) if pin_ends else ()
    fit = _SplineFit.assemble(t, k, z, wz, polyline(z) - chord(z), pins=pins)
    # bisection, with distances on a dense grid of [0, L]: knots, vertices and ≤ spacing apart
    ue = np.union1d(np.linspace(0.0, length, int(np.ceil(length / spacing)) + 1), uv)
    ue = np.union1d(ue, knots[(knots > 0.0) & (knots < length)])
    pe, ce = polyline(ue), chord(ue)
    basis, slope = _basis(ue, t, k), _derivative_basis(ue, t, k, 1)
    window = bound + 2.0 * float(np.max(np.diff(ue)))
    target = (1.0 - _MARGIN) * bound

    def feasible(log_ell: float) -> bool:
        try:
            c = fit.coefficients(np.exp(2 * m * log_ell))
        except np.linalg.LinAlgError:  # λK swamped G (ℓ far beyond the knot spacing)
            return False
        se = ce + basis @ c
        speed = np.hypot(*(chord_dir + slope @ c).T)
        if not (np.all(np.isfinite(se)) and np.min(speed) >= _MIN_SPEED):
            return False
        if max(np.hypot(*(se[0] - pts[0])), np.hypot(*(se[-1] - pts[-1]))) > target:
            return False
        if _directed_distance(se, ue, pts, uv, window) > target:
            return False
        return _directed_distance(pe, ue, se, ue, window) <= target

    lo = np.log(_SMOOTHING_RANGE[0] * h)
    hi = np.log(max(min(_SMOOTHING_RANGE[1] * h, length), _SMOOTHING_RANGE[0] * h))  # ℓ ≤ L
    if feasible(hi):
        lo = hi
    elif not feasible(lo):
        return _linear(pts, spacing, bound)
    else:
        for _ in range(_BISECTION_STEPS):
            mid_log = 0.5 * (lo + hi)
            lo, hi = (mid_log, hi) if feasible(mid_log) else (lo, mid_log)
    # resample, then measure what is returned against a 4× finer grid of the input
    uf = np.append((ue[:-1, None] + np.diff(ue)[:, None] * [0.0, 0.25, 0.5, 0.75]).ravel(), length)
    pf = polyline(uf)
    for _ in range(4):
        ell = float(np.exp(lo))
        c = chord(_greville(t, k)) + fit.coefficients(ell ** (2 * m))
        xy, heading, kappa, u_out = _resample(BSpline(t, c, k), ue, uf, spacing, bound)
        if pin_ends:
            xy[0], xy[-1] = pts[0], pts[-1]  # equal up to rounding
        win = window + 2.0 * float(np.max(np.diff(u_out)))
        dev = max(
            _directed_distance(xy, u_out, pts, uv, win), _directed_distance(pf, uf, xy, u_out, win)
        )
        if dev <= bound:
            s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
            return SmoothedCentreline(xy, heading, kappa, s, dev, bound, ell)
        lo -= 0.1  # the dense grid missed a little of the deviation: a little less smoothing
    return _linear(pts, spacing, bound)


def _resample(spl: BSpline, ue: FloatArray, uf: FloatArray, spacing: float, bound: float):
    """Points, heading, κ and parameters u of ``spl`` sampled by arc length at most ``spacing``
    apart, closer where |κ| needs it for the chords to stay within _MARGIN/2 × bound of the
    curve (sagitta h²|κ|/8); uniformly where |κ| ≤ 4·_MARGIN·bound / spacing². Arc length is
    taken on the fine grid uf, |κ| on ue (its maximum over neighbours)."""

    def curvature(d1, d2):  # κ = (x'y'' − y'x'') / (x'² + y'²)^1.5
        return (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(d1[:, 0], d1[:, 1]) ** 3

    k_abs = np.abs(curvature(spl(ue, 1), spl(ue, 2)))
    k_abs = np.max(np.lib.stride_tricks.sliding_window_view(np.pad(k_abs, 1, "edge"), 3), axis=1)
    step = np.minimum(spacing, np.sqrt(4.0 * _MARGIN * bound / np.maximum(k_abs, 1e-300)))
    step = np.interp(uf, ue, step) * (1.0 - 1e-3)  # σ (dense chords) is a hair below the arc
    sigma = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(spl(uf), axis=0).T))])
    count = np.concatenate(
        [[0.0], np.cumsum(np.diff(sigma) * 0.5 * (1 / step[1:] + 1 / step[:-1]))]
    )
    n = max(int(np.ceil(count[-1])), 1)
    u = np.interp(np.interp(np.linspace(0.0, count[-1], n + 1), count, sigma), sigma, uf)
    u[0], u[-1] = uf[0], uf[-1]
    xy = spl(u)
    while np.any(long := np.hypot(*np.diff(xy, axis=0).T) > spacing):  # u interpolated in σ
        u = np.sort(np.concatenate([u, 0.5 * (u[:-1] + u[1:])[long]]))  # missed: halve those
        xy = spl(u)
    d1 = spl(u, 1)
    return xy, np.unwrap(np.arctan2(d1[:, 1], d1[:, 0])), curvature(d1, spl(u, 2)), u
