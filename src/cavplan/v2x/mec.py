"""Infrastructure side of the external perception: the MEC server.

The MEC server receives the detections of the fixed infrastructure sensors, associates the
detections of several sensors of the same object, tracks the objects along the main-road lanes
(Kalman filter, :mod:`cavplan.environment.tracking`) and publishes the environment model L_ext:
each object with its state at the publication time and a Gaussian prediction to T_pred. A
track that has had no detection for ``publish_coast`` [s] (a car that turned off the road, or
left the FOV) is no longer published; the tracker keeps it to ``max_coast`` for re-association.

Multi-sensor association (one time stamp, one lane): detections sorted by s are grouped while
the next one lies within ``fusion_gate`` [m] of the group's first and comes from a sensor not yet
in the group; each group becomes one measurement, the inverse-variance weighted mean of its s
(weights 1/σ_pos²) and the mean of its speeds. When the tracker finds the sensors noisier than
nominal (``TrackerParams.adapt_window``), the gate grows by the ratio of the estimated to the
nominal position σ, so that noisy detections of one car are not split into two objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.environment.external import ExternalMessage
from cavplan.environment.lanes import track_objects
from cavplan.environment.tracking import SENSOR_TRACKER, Detections, MultiTracker, TrackerParams
from cavplan.road.junction import Lane


def fuse_detections(
    sensor: np.ndarray, lane: np.ndarray, s: np.ndarray, v: np.ndarray, sigma: np.ndarray,
    gate: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Associate same-time detections of several sensors (module docstring): (lane, s, v)."""
    out_l, out_s, out_v = [], [], []
    for name in np.unique(lane):
        sel = np.flatnonzero(lane == name)
        sel = sel[np.argsort(s[sel], kind="stable")]
        i = 0
        while i < sel.size:
            group = [sel[i]]
            j = i + 1
            while (
                j < sel.size
                and s[sel[j]] - s[sel[i]] <= gate
                and sensor[sel[j]] not in {sensor[g] for g in group}
            ):
                group.append(sel[j])
                j += 1
            w = 1.0 / np.maximum(sigma[group], 1e-3) ** 2
            out_l.append(name)
            out_s.append(float(np.sum(w * s[group]) / np.sum(w)))
            out_v.append(float(np.mean(v[group])))
            i = j
    return np.array(out_l, dtype=str), np.array(out_s), np.array(out_v)


class MecParams(BaseModel):
    """MEC server: association gate, tracker, prediction horizon and step."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    fusion_gate: float = Field(2.0, gt=0, description="multi-sensor association gate [m]")
    tracker: TrackerParams = SENSOR_TRACKER
    horizon: float = Field(10.0, gt=0, description="prediction horizon T_pred [s]")
    dt: float = Field(0.1, gt=0, description="prediction step [s]")
    min_hits: int = Field(2, ge=1, description="updates before a track is published")
    publish_coast: float = Field(
        0.3, ge=0, description="a track not updated for longer is not published (it coasts "
        "on in the tracker, up to tracker.max_coast, for re-association) [s]",
    )  # fmt: skip


@dataclass
class MecServer:
    """Fusion, tracking and prediction of the infrastructure detections (module docstring)."""

    lanes: dict[str, Lane]
    params: MecParams = field(default_factory=MecParams)
    tracker: MultiTracker = field(default_factory=MultiTracker)
    seq: int = 0

    def process(
        self, t: float, sensor: np.ndarray, lane: np.ndarray, s: np.ndarray, v: np.ndarray,
        sigma: np.ndarray,
    ) -> ExternalMessage:  # fmt: skip
        """Detections of all sensors at time t [s] → the L_ext message stamped t."""
        p = self.params
        # the association gate widens with the tracker's estimate of the measurement noise
        # (nominal unless the sensors are found noisier, TrackerParams.adapt_window)
        k = float(np.sqrt(self.tracker.noise_variances(p.tracker)[0])) / p.tracker.sigma_s
        fl, fs, fv = fuse_detections(sensor, lane, s, v, sigma, p.fusion_gate * max(k, 1.0))
        self.tracker = self.tracker.step(Detections(fl, fs, t, fv), t, p.tracker)
        objs = track_objects(
            self.tracker, self.lanes, t, "external", "mec", p.tracker, p.horizon, p.dt,
            min_hits=p.min_hits, max_coast=p.publish_coast,
        )  # fmt: skip
        self.seq += 1
        return ExternalMessage(stamp=float(t), seq=self.seq, objects=objs)
