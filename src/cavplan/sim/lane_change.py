"""Kinematics of a lane change on the main road: the lateral profile and the pose between lanes.

A vehicle changes from lane A to lane B over ``duration`` T [s] from ``t_start`` t0 [s]. Its
lateral progress is the quintic (minimum-jerk) step of τ = clip((t − t0)/T, 0, 1)::

    w(τ) = 10 τ³ − 15 τ⁴ + 6 τ⁵,   dw/dt = 30 τ² (1 − τ)² / T,

zero lateral speed and acceleration at both ends; for a lateral offset Δd [m] between the lane
centres the largest lateral speed is (15/8) |Δd| / T at τ = ½ and the largest lateral
acceleration (10/√3) |Δd| / T² at τ = (3 ∓ √3)/6.

Between the lanes the centre lies on the segment from the reference point P_A on lane A to the
matching point P_B on lane B (same progress along the road), P = P_A + w (P_B − P_A): on two
straight parallel lanes its lateral offset is (1 − w) d_A + w d_B. Both reference points move
at the vehicle's speed v along their lanes (unit tangents u_A, u_B), so its velocity is
v ((1 − w) u_A + w u_B) + (dw/dt) (P_B − P_A): the heading and speed are that vector's.

Pure functions on arrays (a leading batch axis of vehicles, or of times); SI units.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

PEAK_RATE = 15.0 / 8.0  # max of dw/dτ = 30 τ²(1 − τ)², at τ = ½
PEAK_ACCEL = 10.0 / np.sqrt(3.0)  # max of |d²w/dτ²| = |60 τ (1 − τ)(1 − 2τ)|, at τ = (3 ∓ √3)/6


def lateral_fraction(
    t: ArrayLike, t_start: ArrayLike, duration: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """(w [-], dw/dt [1/s]) of the quintic step at times ``t`` [s] of a change starting at
    ``t_start`` [s] and lasting ``duration`` [s] > 0 (module docstring); w = 0 before the
    start, 1 after the end, dw/dt = 0 outside. Broadcast over the inputs."""
    t, t0, T = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (t, t_start, duration)))
    tau = np.clip((t - t0) / T, 0.0, 1.0)
    w = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    rate = 30.0 * tau**2 * (1.0 - tau) ** 2 / T
    return w, rate


def lateral_offset(
    t: ArrayLike, t_start: ArrayLike, duration: ArrayLike, d_from: ArrayLike, d_to: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """(d [m], dd/dt [m/s]): the lateral offset moving from ``d_from`` to ``d_to`` [m] (in any
    one frame) with the quintic step at times ``t`` [s]; broadcast over the inputs."""
    w, rate = lateral_fraction(t, t_start, duration)
    delta = np.asarray(d_to, dtype=float) - np.asarray(d_from, dtype=float)
    return d_from + w * delta, rate * delta


def max_lateral_speed(offset: ArrayLike, duration: ArrayLike) -> FloatArray:
    """Largest lateral speed [m/s] of a change across ``offset`` [m] in ``duration`` [s]:
    (15/8) |offset| / duration (at mid-change)."""
    return PEAK_RATE * np.abs(np.asarray(offset, dtype=float)) / np.asarray(duration, dtype=float)


def pose_between(
    xy_from: ArrayLike, heading_from: ArrayLike, xy_to: ArrayLike, heading_to: ArrayLike,
    speed: ArrayLike, w: ArrayLike, w_rate: ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """(x [m], y [m], yaw [rad], v [m/s]) of vehicles between two lanes, each (N,).

    ``xy_from`` / ``xy_to`` (N, 2) [m]: the reference points on the lane left and on the lane
    entered, ``heading_from`` / ``heading_to`` (N,) [rad] the lanes' headings there, ``speed``
    (N,) [m/s] along the lanes, ``w`` (N,) [-] and ``w_rate`` (N,) [1/s] the lateral progress
    (:func:`lateral_fraction`). P = P_A + w (P_B − P_A); velocity v ((1 − w) u_A + w u_B) +
    (dw/dt) (P_B − P_A) (module docstring); yaw and v are its direction and norm (the lane
    heading blend where it vanishes, v = 0).
    """
    a = np.asarray(xy_from, dtype=float).reshape(-1, 2)
    b = np.asarray(xy_to, dtype=float).reshape(-1, 2)
    n = a.shape[0]
    h_a, h_b, v, w, dw = (
        np.broadcast_to(np.asarray(x, dtype=float), (n,))
        for x in (heading_from, heading_to, speed, w, w_rate)
    )
    p = a + w[:, None] * (b - a)
    ux = (1.0 - w) * np.cos(h_a) + w * np.cos(h_b)
    uy = (1.0 - w) * np.sin(h_a) + w * np.sin(h_b)
    vx = v * ux + dw * (b[:, 0] - a[:, 0])
    vy = v * uy + dw * (b[:, 1] - a[:, 1])
    speed_out = np.hypot(vx, vy)
    yaw = np.where(speed_out > 1e-9, np.arctan2(vy, vx), np.arctan2(uy, ux))
    return p[:, 0], p[:, 1], yaw, speed_out
