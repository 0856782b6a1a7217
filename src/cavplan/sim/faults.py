"""Faults of the external environment model, injected between the MEC server and the link.

Each fault starts at ``fault_start`` [s] of the episode and lasts to its end:

- ``outage``: the MEC stops publishing (the process died);
- ``offset``: every object is reported ``fault_offset`` [m] further along its heading (a
  mis-calibrated sensor), its prediction shifted alike;
- ``ghost``: an object that does not exist is added on the target lane, ``ghost_distance`` [m]
  west of the merge point, standing still (a false positive);
- ``missing``: the message carries no objects (a blind sensor).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np

from cavplan.environment.objects import LanePrediction, ObjectState
from cavplan.road.junction import Junction
from cavplan.sim.mec import ExternalMessage

MecFault = Literal["none", "outage", "offset", "ghost", "missing"]
GHOST_ID = "mec_ghost"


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
    raise ValueError(f"unknown MEC fault {fault!r}")
