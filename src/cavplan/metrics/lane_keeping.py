"""Lane keeping metric d_Lane (paper eqs. 14-15).

The vehicle is a box with corners FL, FR, RR, RL; the left corners are expressed in the Frenet
frame of the lane's left boundary B_l, the right corners in that of the right boundary B_r, and

    d_Lane = min{−d_FL, d_FR, d_RR, −d_RL}

is positive while the whole box is on the lane (its distance [m] to the nearer boundary) and
negative once a corner has left it. d is positive to the left of each boundary's direction.
"""

from __future__ import annotations

import numpy as np

from cavplan.road.geometry import box_corners
from cavplan.road.path import ReferencePath


def d_lane(
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    left: ReferencePath,
    right: ReferencePath,
    length: float,
    width: float,
) -> np.ndarray:
    """d_Lane [m] of the poses (x, y, yaw) (any matching shapes) for the lane (B_l, B_r)."""
    corners = box_corners(x, y, yaw, length, width)
    shape = corners.shape[:-2]
    flat = corners.reshape(-1, 4, 2)
    _, d_left = left.to_frenet(flat[:, [0, 3], :].reshape(-1, 2))
    _, d_right = right.to_frenet(flat[:, [1, 2], :].reshape(-1, 2))
    d_left = d_left.reshape(-1, 2)
    d_right = d_right.reshape(-1, 2)
    vals = np.stack([-d_left[:, 0], d_right[:, 0], d_right[:, 1], -d_left[:, 1]], -1)
    return vals.min(axis=-1).reshape(shape)
