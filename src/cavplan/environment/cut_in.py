"""Vehicles on the other lanes of the target lane's direction (a multi-lane priority road):
when one is predicted to enter the target lane.

The CAV merges into the target lane (the lane its route joins). A vehicle on another lane of
that direction is tracked on its own lane and, like a driver on the opposite lane, taken to be
rational: it keeps its lane, and a lane change yields to the target lane's traffic (the CAV
there included). It concerns the planner only once it is **predicted to enter the target
lane** — the rule, for a vehicle centred at (x, y) [m] with heading ψ [rad], speed v [m/s]
and width w [m] beside the target lane (offset d_T from its centre, lane width W_T):

* it has left its own lane's centre toward the target lane by more than ``cut_in_offset``
  [m] (d_own, the offset from its own lane's centre, counted positive toward the target lane;
  the default 0.6 m is twice the simulated sensors' position noise), or
* its box reaches into the target lane: gap = |d_T| − W_T/2 − w/2 ≤ 0, or
* its lane joins the target lane ahead of it (a lane drop, lanes that converge): its lane's
  centre comes inside the target lane (|d_T| < W_T/2) at an arc length ``join_s`` beyond its
  own — it will have to change, wherever it is now, or
* (where its heading is reported, not only its lane's) its speed off its own lane toward the
  target lane, v_lat = v sin(ψ − ψ_own) toward it, closes the gap within ``cut_in_time``
  [s]: v_lat > 0 and gap ≤ v_lat · cut_in_time. (Relative to its own lane, not to the
  target lane: where the two converge, a vehicle following its lane heads toward the target
  lane without leaving its own; it is caught once its box reaches in.)

The perception (:func:`cavplan.environment.lanes.assign_lanes` users, e.g.
:mod:`cavplan.sim.sensing`) applies the first two to each detection: one predicted to enter
is a detection on the target lane, so it is tracked there. The object list
(:mod:`cavplan.environment.relevance`) applies all three to each object on another lane of
the target lane's direction: one predicted to enter is a target-lane object; an object whose
fields cannot be trusted is (uncertainty never makes the planner bolder).

Pure and vectorised: (M,) arrays in, (M,) arrays out.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cavplan.road.junction import Lane

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class CutInGeometry:
    """Where objects beside the target lane are, (M,) each: ``s_target`` [m] their arc length
    on the target lane, ``dpsi_target`` [rad] their heading relative to it, ``toward`` [m]
    their offset from their own lane's centre toward the target lane, ``gap`` [m] from their
    box's near side to the target lane's edge (≤ 0: it reaches in), ``v_lat`` [m/s] their
    speed toward the target lane and ``dpsi_own`` [rad] their heading relative to their own
    lane, ``joins``: its lane joins the target lane ahead of it."""

    s_target: FloatArray
    dpsi_target: FloatArray
    toward: FloatArray
    gap: FloatArray
    v_lat: FloatArray
    dpsi_own: FloatArray
    joins: BoolArray | None = None


def cut_in_geometry(
    target: Lane, own: Lane, xy: np.ndarray, yaw: np.ndarray, v: np.ndarray, width: np.ndarray
) -> CutInGeometry:
    """:class:`CutInGeometry` of objects at ``xy`` (M, 2) [m] with headings ``yaw`` (M,) [rad],
    speeds ``v`` (M,) [m/s] and widths ``width`` (M,) [m] on the lane ``own``."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=float).reshape(-1)
    s_t, d_t, dpsi_t = target.centre.pose_to_frenet(xy, yaw)
    s_own, d_own, dpsi_own = own.centre.pose_to_frenet(xy, yaw)
    side = np.where(d_t >= 0.0, 1.0, -1.0)  # the object is left (+1) or right of the target
    gap = np.abs(d_t) - 0.5 * target.width - 0.5 * np.asarray(width, dtype=float)
    return CutInGeometry(
        s_target=s_t, dpsi_target=dpsi_t, toward=-side * d_own, gap=gap,
        v_lat=-side * np.asarray(v, dtype=float) * np.sin(dpsi_own), dpsi_own=dpsi_own,
        joins=s_own < join_s(target, own),
    )  # fmt: skip


@functools.lru_cache(maxsize=64)
def join_s(target: Lane, own: Lane) -> float:
    """The first arc length [m] on ``own`` where its centre lies inside the target lane
    (|d_T| < W_T/2, beside the target lane's centre line, not beyond its ends); −∞ if it never
    does (cached per pair of lanes)."""
    s_t, d_t = target.centre.to_frenet(own.centre.xy)
    inside = (np.abs(d_t) < 0.5 * target.width) & (s_t > 0.0) & (s_t < target.centre.length)
    k = np.flatnonzero(inside)
    return float(own.centre.s[k[0]]) if k.size else -np.inf


def entering(g: CutInGeometry, cut_in_offset: float, cut_in_time: float | None = None) -> BoolArray:
    """Which objects are predicted to enter the target lane (module docstring); without
    ``cut_in_time`` [s] (headings that are only their lane's) by their position alone."""
    out = (g.toward > cut_in_offset) | (g.gap <= 0.0)
    if g.joins is not None:
        out |= g.joins
    if cut_in_time is not None:
        out |= (g.v_lat > 0.0) & (g.gap <= g.v_lat * cut_in_time)
    return out


def cut_in_detections(
    lanes, idx: np.ndarray, s: np.ndarray, cos: np.ndarray, xy: np.ndarray, yaw: np.ndarray,
    width: np.ndarray, cut_in_offset: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The lane assignment (lane index into ``lanes``, s [m], cos Δψ, each (M,), as
    :func:`cavplan.environment.lanes.assign_lanes` returns it) with every detection on a lane
    named "parallel…" that is predicted to enter the lane named "target" by its position
    (module docstring) moved onto the target lane."""
    names = [ln.name for ln in lanes]
    if "target" not in names:
        return idx, s, cos
    k_t = names.index("target")
    idx, s, cos = idx.copy(), s.copy(), cos.copy()
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    for k, lane in enumerate(lanes):
        on = np.flatnonzero(idx == k)
        if not lane.name.startswith("parallel") or not on.size:
            continue
        g = cut_in_geometry(lanes[k_t], lane, xy[on], yaw[on], np.zeros(on.size), width[on])
        go = entering(g, cut_in_offset)
        idx[on[go]], s[on[go]], cos[on[go]] = k_t, g.s_target[go], np.cos(g.dpsi_target[go])
    return idx, s, cos
