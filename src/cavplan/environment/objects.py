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

POSITION_BOUND = 1e6  # [m] |x| or |y| beyond it is no position on any map: corrupt
SPEED_BOUND = 100.0  # [m/s] |v| beyond it is no road vehicle's speed: corrupt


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

    def invalid_fields(self) -> tuple[str, ...]:
        """Names of the fields that carry no usable value: non-finite, out of range (|x|, |y| >
        POSITION_BOUND, |v| > SPEED_BOUND, length, width ≤ 0, σ or coast < 0), or a prediction
        that is not finite, has σ ≤ 0, fewer than two points or times that do not increase."""
        bad = []

        def fin(x) -> bool:
            try:
                return bool(np.isfinite(float(x)))
            except (TypeError, ValueError, OverflowError):
                return False

        for name in ("x", "y"):
            if not (fin(getattr(self, name)) and abs(getattr(self, name)) <= POSITION_BOUND):
                bad.append(name)
        if not fin(self.yaw):
            bad.append("yaw")
        if not (fin(self.v) and abs(self.v) <= SPEED_BOUND):
            bad.append("v")
        if not fin(self.timestamp):
            bad.append("timestamp")
        for name in ("length", "width"):
            if not (fin(getattr(self, name)) and getattr(self, name) > 0):
                bad.append(name)
        for name in ("sigma_pos", "sigma_v", "coast"):
            if not (fin(getattr(self, name)) and getattr(self, name) >= 0):
                bad.append(name)
        if self.prediction is not None:
            p = self.prediction
            try:
                t, mu, sig = (np.asarray(a, dtype=float) for a in (p.t, p.mu, p.sigma))
                ok = (
                    t.ndim == mu.ndim == sig.ndim == 1
                    and t.size >= 2
                    and t.size == mu.size == sig.size
                    and bool(np.all(np.isfinite(t)) and np.all(np.isfinite(mu)))
                    and bool(np.all(np.isfinite(sig)) and np.all(sig > 0))
                    and bool(np.all(np.diff(t) > 0))
                    and bool(np.all(np.abs(mu) <= POSITION_BOUND))
                )
            except (TypeError, ValueError):
                ok = False
            if not ok:
                bad.append("prediction")
        return tuple(bad)

    def is_finite(self) -> bool:
        """True if every field is usable (:meth:`invalid_fields` is empty)."""
        return not self.invalid_fields()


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
