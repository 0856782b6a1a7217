"""Infrastructure side of the external perception: a MEC server and the link to the vehicle.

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

The link (:class:`SimulatedLink`) delays each message by a latency drawn uniformly from
[latency_min, latency_max] [s], drops it with probability ``loss`` and delivers messages in the
order they arrive, so with jitter a newer message can overtake an older one. The vehicle's
:class:`ExternalReceiver` keeps the newest message by time stamp and discards older ones that
arrive late (counted in ``out_of_order``); the planner compensates the remaining age by
prediction (:func:`cavplan.environment.relevance.extract_relevant_objects`).

:class:`cavplan.v2x.link.MecLink` is the interface the simulator uses: the MEC in this process
(:class:`cavplan.v2x.link.InProcessLink`) or as its own process over Zenoh; both send through a
:class:`SimulatedLink`.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from cavplan.environment.lanes import track_objects
from cavplan.environment.objects import ObjectState
from cavplan.environment.tracking import Detections, MultiTracker, TrackerParams
from cavplan.road.junction import Lane
from cavplan.sim.faults import LinkFaultSpec
from cavplan.sim.perception import SENSOR_TRACKER


@dataclass(frozen=True)
class ExternalMessage:
    """L_ext as published: object list valid at ``stamp`` [s], sequence number ``seq``."""

    stamp: float
    seq: int
    objects: tuple[ObjectState, ...]


class LinkParams(BaseModel):
    """Latency, jitter and loss of the MEC → vehicle link."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    latency_min: float = Field(0.010, ge=0, description="lowest one-way latency [s]")
    latency_max: float = Field(0.020, ge=0, description="highest one-way latency [s]")
    loss: float = Field(0.0, ge=0, lt=1, description="probability that a message is lost")

    @model_validator(mode="after")
    def _check(self) -> LinkParams:
        if self.latency_max < self.latency_min:
            raise ValueError("latency_max must not be below latency_min")
        return self


@dataclass
class SimulatedLink:
    """Delay line with uniform latency, jitter and loss of the MEC → vehicle radio link, and
    the link fault ``fault`` (:class:`cavplan.sim.faults.LinkFaultSpec`). It carries anything
    with a ``seq`` (an :class:`ExternalMessage`, or sealed bytes)."""

    params: LinkParams
    rng: np.random.Generator
    fault: LinkFaultSpec = field(default_factory=LinkFaultSpec)
    _queue: list = field(default_factory=list)
    sent: int = 0
    lost: int = 0

    def send(self, message, t_send: float) -> None:
        self.sent += 1
        lost = self.rng.random() < self.fault.loss(self.params.loss, t_send)
        latency = self.rng.uniform(self.params.latency_min, self.params.latency_max)
        latency = self.fault.latency(self.rng, latency, t_send)
        if lost:
            self.lost += 1
            return
        self.inject(message, t_send + latency)

    def inject(self, message, t_arrival: float) -> None:
        """Put ``message`` on the air so that it arrives at t_arrival [s] (no loss draw): what
        an attacker within radio range does."""
        heapq.heappush(self._queue, (t_arrival, message.seq, self.sent, message))

    def deliver(self, t_now: float) -> list[ExternalMessage]:
        out = []
        while self._queue and self._queue[0][0] <= t_now:
            out.append(heapq.heappop(self._queue)[-1])
        return out


@dataclass
class ExternalReceiver:
    """Vehicle side: the newest L_ext by time stamp; late older messages are discarded."""

    latest: ExternalMessage | None = None
    received: int = 0
    out_of_order: int = 0

    def accept(self, messages: list[ExternalMessage]) -> None:
        for m in messages:
            self.received += 1
            if self.latest is not None and m.stamp <= self.latest.stamp:
                self.out_of_order += 1
                continue
            self.latest = m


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
