"""Object lists of the environment models L_ego and L_ext (paper Sec. IV-A).

Poses are in the map frame (x east, y north) [m], yaw [rad] counter-clockwise from east, speeds
[m/s] along the heading, timestamps [s] on the planner's clock. A prediction, where the source
provides one, is a Gaussian along a lane centre: mean μ(t) [m of lane arc length] and σ(t) [m] at
times t [s] counted from the object's timestamp.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, replace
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
        """Names of the fields that carry no usable value: not a real number (a string, None, a
        complex number, an array), non-finite, out of range (|x|, |y| > POSITION_BOUND, |v| >
        SPEED_BOUND, length, width ≤ 0, σ or coast < 0), a source other than "ego" or
        "external", or a prediction that is not a finite real array, has σ ≤ 0, fewer than two
        points, times that do not increase or a speed beyond SPEED_BOUND."""
        return self._checked()[1]

    def is_finite(self) -> bool:
        """True if every field is usable (:meth:`invalid_fields` is empty)."""
        return not self.invalid_fields()

    def sanitized(self) -> tuple[ObjectState, tuple[str, ...]]:
        """(this object with every number a float — NaN where unusable — and a prediction of
        float arrays or None where unusable, the names of the invalid fields)."""
        return self._checked()

    def _checked(self) -> tuple[ObjectState, tuple[str, ...]]:
        bad = []
        vals = {name: as_real(getattr(self, name)) for name in _NUMBERS}
        for name in ("x", "y"):
            if not (math.isfinite(vals[name]) and abs(vals[name]) <= POSITION_BOUND):
                bad.append(name)
        for name in ("yaw", "timestamp"):
            if not math.isfinite(vals[name]):
                bad.append(name)
        if not (math.isfinite(vals["v"]) and abs(vals["v"]) <= SPEED_BOUND):
            bad.append("v")
        for name in ("length", "width"):
            if not (math.isfinite(vals[name]) and vals[name] > 0):
                bad.append(name)
        for name in ("sigma_pos", "sigma_v", "coast"):
            if not (math.isfinite(vals[name]) and vals[name] >= 0):
                bad.append(name)
        if self.source not in ("ego", "external"):
            bad.append("source")
        pred = _checked_prediction(self.prediction)
        if self.prediction is not None and pred is None:
            bad.append("prediction")
        clean = replace(self, **vals, prediction=pred, id=str(self.id))
        return clean, tuple(bad)


_NUMBERS = ("x", "y", "yaw", "v", "timestamp", "length", "width", "sigma_pos", "sigma_v", "coast")


def as_real(x) -> float:
    """x as a float if it is one real number (not a bool, string, complex number or array),
    else NaN."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return math.nan
    try:
        return float(x)
    except (OverflowError, TypeError, ValueError):
        return math.nan


def _checked_prediction(p: LanePrediction | None) -> LanePrediction | None:
    """The prediction with float arrays, or None if it is unusable (see ObjectState)."""
    if p is None or not isinstance(p, LanePrediction) or not isinstance(p.lane, str):
        return None
    try:
        arrs = [np.asarray(a) for a in (p.t, p.mu, p.sigma)]
    except (TypeError, ValueError):
        return None
    if any(a.dtype.kind not in "fiu" or a.ndim != 1 for a in arrs):
        return None
    t, mu, sig = (a.astype(float) for a in arrs)
    if not (t.size >= 2 and t.size == mu.size == sig.size):
        return None
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        ok = bool(np.all(np.isfinite(t)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(sig)))
        ok = ok and bool(np.all(sig > 0) and np.all(np.abs(mu) <= POSITION_BOUND))
        dt = np.diff(t)
        ok = ok and bool(np.all(np.isfinite(dt)) and np.all(dt > 0))
        speed = np.diff(mu) / dt if ok else np.array([np.inf])
        ok = ok and bool(np.all(np.abs(speed) <= SPEED_BOUND))
    return LanePrediction(p.lane, t, mu, sig) if ok else None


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
