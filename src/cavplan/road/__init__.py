"""Road geometry: reference paths with a Frenet frame, the built-in junction, line of sight.

Units: SI (m, s, rad, 1/m). Lateral offsets d are positive to the left of the direction of
travel; curvature is positive for left (counter-clockwise) turns.
"""

from cavplan.road.junction import (
    BUILTIN_MAPS,
    Junction,
    JunctionParams,
    Lane,
    build_junction,
    ego_to_target,
    load_builtin,
    speed_limit_at,
    target_to_ego,
)
from cavplan.road.path import ReferencePath, wrap_angle
from cavplan.road.visibility import end_of_sight_upstream, visible

__all__ = [
    "BUILTIN_MAPS",
    "Junction",
    "JunctionParams",
    "Lane",
    "ReferencePath",
    "build_junction",
    "ego_to_target",
    "end_of_sight_upstream",
    "load_builtin",
    "speed_limit_at",
    "target_to_ego",
    "visible",
    "wrap_angle",
]
