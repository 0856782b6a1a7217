"""Object lists of the environment models L_ego and L_ext (paper Sec. IV-A).

Poses are in the map frame (x east, y north) [m], yaw [rad] counter-clockwise from east, speeds
[m/s] along the heading, timestamps [s] on the planner's clock. A prediction, where the source
provides one, is a Gaussian along a lane centre: mean μ(t) [m of lane arc length] and σ(t) [m] at
times t [s] counted from the object's timestamp.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Source = Literal["ego", "external"]


@dataclass(frozen=True)
class LanePrediction:
    """μ(t), σ(t) along the centre of `lane` for t (P,) from the object's timestamp."""

    lane: str
    t: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray


@dataclass(frozen=True)
class ObjectState:
    """One tracked object of L_ego or L_ext."""

    id: str
    x: float
    y: float
    yaw: float
    v: float
    source: Source
    timestamp: float
    cls: str = "car"
    length: float = 4.5
    width: float = 1.8
    sigma_pos: float = 0.5  # standard deviation of the position along the lane [m]
    sigma_v: float = 0.5  # standard deviation of the speed [m/s]
    prediction: LanePrediction | None = None
    coast: float = 0.0  # time from the track's last measurement to ``timestamp`` [s]

    def is_finite(self) -> bool:
        vals = [self.x, self.y, self.yaw, self.v, self.timestamp, self.length, self.width]
        vals += [self.sigma_pos, self.sigma_v]
        ok = bool(np.all(np.isfinite(vals))) and self.length > 0 and self.width > 0
        ok = ok and self.sigma_pos >= 0 and self.sigma_v >= 0
        ok = ok and bool(np.isfinite(self.coast)) and self.coast >= 0
        if self.prediction is not None:
            p = self.prediction
            ok = ok and bool(
                np.all(np.isfinite(p.t))
                and np.all(np.isfinite(p.mu))
                and np.all(np.isfinite(p.sigma))
                and np.all(p.sigma > 0)
                and p.t.size >= 2
                and np.all(np.diff(p.t) > 0)
            )
        return ok


@dataclass(frozen=True)
class EgoState:
    """Ego state: map pose [m, rad], speed v [m/s] and acceleration a [m/s²] at `timestamp` [s]."""

    x: float
    y: float
    yaw: float
    v: float
    a: float = 0.0
    timestamp: float = 0.0


@dataclass(frozen=True)
class PlanningInput:
    """What the planner knows at one cycle.

    external_timestamp: time of the last L_ext message, None if no external source is connected
    (its objects are then ignored). p_rel: reliability of the external source in [0, 1].
    held: the external objects, time stamp and p_rel are the last usable L_ext, held by a CAV
    committed to a merge (``EnvironmentParams.commit_hold``): they stay in use up to
    max_external_age + commit_hold.
    """

    ego: EgoState
    objects: tuple[ObjectState, ...] = field(default_factory=tuple)
    p_rel: float = 1.0
    t_now: float = 0.0
    external_timestamp: float | None = None
    held: bool = False
