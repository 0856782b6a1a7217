"""Vehicle boxes in the plane: the corners of oriented rectangles, shared by the conflict
areas of the road, the sensors' views, the lane-keeping metric and the plots."""

from __future__ import annotations

import numpy as np


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """Corners (..., 4, 2) in the order FL, FR, RR, RL of boxes centred at (x, y) [m] with
    heading yaw [rad] and length × width [m] (all broadcast together)."""
    x, y, yaw, length, width = np.broadcast_arrays(
        *(np.asarray(q, dtype=float) for q in (x, y, yaw, length, width))
    )
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = 0.5 * length * c, 0.5 * length * s  # half length along the heading
    wx, wy = -0.5 * width * s, 0.5 * width * c  # half width to the left
    out = np.empty(x.shape + (4, 2))
    for k, (sl, sw) in enumerate(((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))):
        out[..., k, 0] = x + sl * lx + sw * wx
        out[..., k, 1] = y + sl * ly + sw * wy
    return out
