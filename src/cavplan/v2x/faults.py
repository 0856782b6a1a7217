"""Faults of the external path: of the MEC server's output, and of the radio link.

Each fault starts at ``fault_start`` [s] of the episode and lasts to its end. MEC faults
(:func:`apply_fault`, applied where the MEC runs, before encoding):

- ``outage``: the MEC stops publishing (the process died);
- ``offset``: every object is reported ``fault_offset`` [m] further along its heading (a
  mis-calibrated sensor), its prediction shifted alike;
- ``ghost``: an object that does not exist is added on the target lane, ``ghost_distance`` [m]
  west of the merge point, standing still (a false positive);
- ``missing``: the message carries no objects (a blind sensor);
- ``nan``: every object's position is NaN (a failed transform). The native encoder refuses
  non-finite numbers, so on an encoding link (Zenoh, or the in-process link with
  ``link_security``) such messages never leave the MEC; on the plain in-process link they
  reach the vehicle, whose planner drops the objects as ``invalid``;
- ``garbage``: finite nonsense is added to every message: a car on the target lane at 70 m/s,
  one 100 km off the map, one with negative length and σ.

Link faults (:class:`LinkFaultSpec`, applied by :class:`cavplan.v2x.radio.SimulatedLink` to every
message sent from ``fault_start`` on, and by the attacker of the in-process link):

- ``loss``: each message is also lost with probability ``LOSS`` (0.5), independently of the
  link's own loss;
- ``latency_spikes``: each message is delayed by ``SPIKE`` (0.5 s) more with probability
  ``SPIKE_P`` (0.2); a spiked message is older than the 0.5 s max age when it arrives (and
  newer ones have overtaken it), so it is rejected as stale: spikes act as bursts of loss;
- ``stale``: every message arrives ``STALE_DELAY`` (0.8 s) late, older than the 0.5 s max age;
- ``out_of_order``: each latency is the larger of the normal one and a draw uniform in
  [0, ``REORDER_MAX``] (0.4 s), so messages overtake (the verifier rejects an overtaken one by
  its sequence number and counts it under ``replayed``);
- ``replayed``: an attacker re-sends every message it overhears ``REPLAY_DELAY`` (0.25 s)
  later;
- ``forged``: an attacker sends, right after every genuine message, an "all clear" L_ext
  (no objects) stamped 50 ms later, signed with its own key under the MEC's name.

The attacker (``replayed``, ``forged``) exists on the in-process link only; over Zenoh a real
one can publish on the L_ext topic (``tests/test_zenoh_link.py``). Replayed and forged messages
are rejected by the envelope checks (:mod:`cavplan.v2x.security`)
on a secured link; the plain in-process link has no such checks (a forged "all clear" then
reaches the planner: the ablation that shows what the signatures are for).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal, get_args

import numpy as np

from cavplan.environment.objects import LanePrediction, ObjectState
from cavplan.road.junction import Junction

if TYPE_CHECKING:
    from cavplan.environment.external import ExternalMessage

MecFault = Literal["none", "outage", "offset", "ghost", "missing", "nan", "garbage"]
LinkFault = Literal["none", "loss", "latency_spikes", "stale", "out_of_order", "replayed", "forged"]
MEC_FAULTS: tuple[str, ...] = get_args(MecFault)
LINK_FAULTS: tuple[str, ...] = get_args(LinkFault)
GHOST_ID = "mec_ghost"
LOSS = 0.5  # [-] loss probability of the "loss" fault
SPIKE, SPIKE_P = 0.5, 0.2  # [s], [-] latency spike and its probability
STALE_DELAY = 0.8  # [s] extra delay of the "stale" fault
REORDER_MAX = 0.4  # [s] highest latency of the "out_of_order" fault
REPLAY_DELAY = 0.25  # [s] delay of a replayed copy
FORGE_AHEAD = 0.05  # [s] a forged message claims to be this much newer than the genuine one


@dataclass(frozen=True)
class LinkFaultSpec:
    """A fault of the radio link (or an attacker on it) from ``start`` [s] on."""

    kind: LinkFault = "none"
    start: float = 0.0

    def active(self, t: float) -> bool:
        return self.kind != "none" and t >= self.start

    def latency(self, rng: np.random.Generator, latency: float, t_send: float) -> float:
        """The latency [s] of a message sent at t_send, with the fault (one extra draw)."""
        if not self.active(t_send):
            return latency
        if self.kind == "latency_spikes":
            return latency + (SPIKE if rng.random() < SPIKE_P else 0.0)
        if self.kind == "stale":
            return latency + STALE_DELAY
        if self.kind == "out_of_order":
            return max(latency, float(rng.uniform(0.0, REORDER_MAX)))
        return latency

    def loss(self, loss: float, t_send: float) -> float:
        """Loss probability of a message sent at t_send: the fault's LOSS on top of the link's
        own (independent losses)."""
        if self.kind == "loss" and self.active(t_send):
            return 1.0 - (1.0 - loss) * (1.0 - LOSS)
        return loss


def _shift(o: ObjectState, d: float) -> ObjectState:
    pred = o.prediction
    if pred is not None:
        pred = LanePrediction(pred.lane, pred.t, pred.mu + d, pred.sigma)
    return replace(o, x=o.x + d * np.cos(o.yaw), y=o.y + d * np.sin(o.yaw), prediction=pred)


def _ghost(j: Junction, t: float, distance: float) -> ObjectState:
    c = j.target_lane.centre
    s_merge = j.s_exit + j.target_offset
    s = float(np.clip(s_merge - distance, 0.0, c.length))
    x, y = float(np.interp(s, c.s, c.xy[:, 0])), float(np.interp(s, c.s, c.xy[:, 1]))
    tau = np.arange(0.0, 10.01, 0.1)
    pred = LanePrediction(j.target_lane.name, tau, np.full_like(tau, s), 0.5 + 0.1 * tau)
    yaw = float(np.interp(s, c.s, c.heading))
    return ObjectState(GHOST_ID, x, y, yaw, 0.0, "external", t, prediction=pred)


def _garbage(j: Junction, t: float) -> tuple[ObjectState, ...]:
    """Finite nonsense: a car at 70 m/s on the target lane, one far off the map, one with
    negative length and σ."""
    c = j.target_lane.centre
    s = float(np.clip(j.s_exit + j.target_offset - 30.0, 0.0, c.length))
    x, y = float(np.interp(s, c.s, c.xy[:, 0])), float(np.interp(s, c.s, c.xy[:, 1]))
    yaw = float(np.interp(s, c.s, c.heading))
    return (
        ObjectState("garbage_fast", x, y, yaw, 70.0, "external", t),
        ObjectState("garbage_far", 1e5, -1e5, 0.0, 5.0, "external", t),
        ObjectState("garbage_shape", x + 5.0, y, yaw, 8.0, "external", t, length=-4.0,
                    sigma_pos=-1.0),
    )  # fmt: skip


def apply_fault(
    msg: ExternalMessage, fault: MecFault, t: float, start: float, j: Junction,
    offset: float = 4.0, ghost_distance: float = 20.0,
) -> ExternalMessage | None:  # fmt: skip
    """The message as the faulty MEC publishes it at t [s] (None: nothing is published)."""
    if fault == "none" or t < start:
        return msg
    if fault == "outage":
        return None
    if fault == "offset":
        return replace(msg, objects=tuple(_shift(o, offset) for o in msg.objects))
    if fault == "ghost":
        return replace(msg, objects=(*msg.objects, _ghost(j, msg.stamp, ghost_distance)))
    if fault == "missing":
        return replace(msg, objects=())
    if fault == "nan":
        return replace(msg, objects=tuple(replace(o, x=np.nan, y=np.nan) for o in msg.objects))
    if fault == "garbage":
        return replace(msg, objects=(*msg.objects, *_garbage(j, msg.stamp)))
    raise ValueError(f"unknown MEC fault {fault!r}")
