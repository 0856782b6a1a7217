"""The infrastructure side as the simulator sees it: detections go in, L_ext messages come out.

One interface (:class:`MecLink`), two implementations:

- :class:`InProcessLink` (fast simulation): the MEC server runs in the simulator's process; its
  messages go through the simulated radio link (:class:`cavplan.sim.mec.SimulatedLink`:
  latency, jitter, loss on the simulation clock) as Python objects.
- :class:`cavplan.v2x.zenoh_link.ZenohLink`: the MEC is its own process (``cavplan mec``);
  detections and the signed, encoded L_ext cross a real Eclipse Zenoh session; the simulated
  radio link still adds its latency and loss on the simulation clock, and the vehicle checks
  each message's envelope (:mod:`cavplan.v2x.security`) when it is delivered.

Both are lock-stepped with the simulation clock (the simulator waits for the MEC's answer to
each batch of detections), so for the same seed both give the same messages at the same
simulated times, and the same decisions. A MEC fault (:mod:`cavplan.sim.faults`) is applied
where the MEC runs.

The detections message (world → MEC, not signed: the infrastructure's own wired network) is
:class:`InfraDetections`, MessagePack with a format tag.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import msgspec
import numpy as np

from cavplan.road.junction import Junction
from cavplan.sim.faults import MecFault, apply_fault
from cavplan.sim.mec import ExternalMessage, MecServer, SimulatedLink

DETECTIONS_FORMAT = "cavplan-detections/1"


class LinkError(RuntimeError):
    """The transport cannot go on (e.g. no MEC answers at the configured endpoint)."""


@dataclass(frozen=True)
class InfraDetections:
    """The infrastructure sensors' detections at time t [s]: per detection the sensor index,
    lane name, lane arc length s [m], speed v [m/s] and position σ [m]."""

    t: float
    sensor: np.ndarray
    lane: np.ndarray
    s: np.ndarray
    v: np.ndarray
    sigma: np.ndarray


class _Wire(msgspec.Struct, array_like=True):
    fmt: str
    t: float
    sensor: list[int]
    lane: list[str]
    s: list[float]
    v: list[float]
    sigma: list[float]


def encode_detections(d: InfraDetections) -> bytes:
    """MessagePack of ``d`` (float64 exact)."""
    wire = _Wire(DETECTIONS_FORMAT, float(d.t), [int(x) for x in d.sensor],
                 [str(x) for x in d.lane], d.s.astype(float).tolist(),
                 d.v.astype(float).tolist(), d.sigma.astype(float).tolist())  # fmt: skip
    return msgspec.msgpack.encode(wire)


def decode_detections(data: bytes) -> InfraDetections:
    """Inverse of :func:`encode_detections`; ValueError for anything else."""
    try:
        w = msgspec.msgpack.decode(data, type=_Wire)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise ValueError(f"malformed detections message: {exc}") from None
    n = len(w.sensor)
    if w.fmt != DETECTIONS_FORMAT or not all(len(x) == n for x in (w.lane, w.s, w.v, w.sigma)):
        raise ValueError("malformed detections message: format tag or lengths")
    arrays = np.array(w.s, float), np.array(w.v, float), np.array(w.sigma, float)
    if not (np.isfinite(w.t) and all(np.all(np.isfinite(a)) for a in arrays)):
        raise ValueError("malformed detections message: non-finite numbers")
    return InfraDetections(w.t, np.array(w.sensor, int), np.array(w.lane, dtype=str), *arrays)


class MecLink(Protocol):
    """The MEC and the radio link, from the simulator's side."""

    def publish(self, detections: InfraDetections) -> None:
        """Hand the infrastructure detections of one time step to the MEC."""

    def deliver(self, t_now: float) -> list[ExternalMessage]:
        """The L_ext messages that have reached the vehicle by t_now [s], in arrival order."""

    def stats(self) -> dict:
        """Counters of the transport (sent, lost, rejected by kind, …)."""

    def close(self) -> None:
        """Release the transport's resources."""


@dataclass
class MecFaultSpec:
    """A fault of the MEC from ``start`` [s] on (see :func:`cavplan.sim.faults.apply_fault`)."""

    kind: MecFault = "none"
    start: float = 0.0
    offset: float = 4.0


def run_mec(mec: MecServer, d: InfraDetections, j: Junction, fault: MecFaultSpec):
    """One MEC step: the (possibly faulty) L_ext message of the detections ``d``, or None."""
    msg = mec.process(d.t, d.sensor, d.lane, d.s, d.v, d.sigma)
    return apply_fault(msg, fault.kind, d.t, fault.start, j, fault.offset)


@dataclass
class InProcessLink:
    """:class:`MecLink` with the MEC server in this process (module docstring)."""

    mec: MecServer
    link: SimulatedLink
    junction: Junction
    fault: MecFaultSpec

    def publish(self, detections: InfraDetections) -> None:
        msg = run_mec(self.mec, detections, self.junction, self.fault)
        if msg is not None:
            self.link.send(msg, detections.t)

    def deliver(self, t_now: float) -> list[ExternalMessage]:
        return self.link.deliver(t_now)

    def stats(self) -> dict:
        return {"transport": "in-process", "sent": self.link.sent, "lost": self.link.lost}

    def close(self) -> None:
        pass
