"""From detections in the map frame to lane coordinates, and from lane tracks back to objects.

A tracker works along lanes (:mod:`cavplan.environment.tracking`); sensors report map poses.
:func:`assign_lanes` maps each pose (x, y [m], yaw [rad]) to the lane it drives on: the lane
whose centre is nearest (|d| smallest, earlier lanes win ties within 1 mm) among those with
|d| ≤ width/2 + ``margin`` [m], heading difference within ``heading_gate`` [rad] and the
projection within the centre line's extent. :func:`track_objects` turns tracks into
:class:`~cavplan.environment.objects.ObjectState` rows with Gaussian lane predictions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cavplan.environment.objects import LanePrediction, ObjectState, Source
from cavplan.environment.tracking import MultiTracker, TrackerParams, lane_predictions
from cavplan.road.junction import Lane

_TIE = 1e-3  # [m] preference for earlier lanes when two centre lines coincide (after the merge)


def assign_lanes(
    lanes: Sequence[Lane],
    xy: np.ndarray,
    yaw: np.ndarray,
    heading_gate: float = np.deg2rad(60.0),
    margin: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lane index (M,) or −1, s (M,) [m], speed factor cos Δψ (M,)) of poses (M, 2), (M,)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=float).reshape(-1)
    m = xy.shape[0]
    best = np.full(m, np.inf)
    idx = np.full(m, -1, dtype=np.int64)
    s_out = np.full(m, np.nan)
    cos_out = np.full(m, np.nan)
    if m == 0:
        return idx, s_out, cos_out
    for k, lane in enumerate(lanes):
        s, d, dpsi = lane.centre.pose_to_frenet(xy, yaw)
        ok = (np.abs(d) <= 0.5 * lane.width + margin) & (np.abs(dpsi) <= heading_gate)
        ok &= (s >= 0.0) & (s <= lane.centre.length)
        score = np.abs(d) + k * _TIE
        better = ok & (score < best)
        best[better], idx[better] = score[better], k
        s_out[better], cos_out[better] = s[better], np.cos(dpsi[better])
    return idx, s_out, cos_out


def track_objects(
    tracker: MultiTracker,
    lanes: dict[str, Lane],
    t_now: float,
    source: Source,
    prefix: str,
    p: TrackerParams,
    horizon: float = 10.0,
    dt: float = 0.1,
    length: float = 4.5,
    width: float = 1.8,
    min_hits: int = 1,
    max_coast: float | None = None,
) -> tuple[ObjectState, ...]:
    """Objects of the tracks with at least ``min_hits`` updates, stamped ``t_now`` [s] (and,
    with ``max_coast`` [s], only those updated within max_coast before t_now: a track that has
    coasted longer is kept for re-association but not reported).

    Each track is predicted from its last update to t_now (the pose reported) and on to
    ``horizon`` [s] along its lane (σ growing with the track covariance). Speeds are clipped
    to ≥ 0 (the lanes are one-way); sigma_pos and sigma_v are the predicted standard deviations.
    """
    out = []
    tracks = [
        tr for tr in tracker.tracks
        if tr.hits >= min_hits and tr.lane in lanes
        and (max_coast is None or t_now - tr.t_last_update <= max_coast)
    ]  # fmt: skip
    tau, mu, sigma, x0 = lane_predictions(tracks, t_now, horizon, dt, p)
    for k, tr in enumerate(tracks):
        lane = lanes[tr.lane]
        s0 = float(mu[k, 0])
        if not 0.0 <= s0 <= lane.centre.length:
            continue  # predicted off the end of its lane
        c = lane.centre
        x, y = float(np.interp(s0, c.s, c.xy[:, 0])), float(np.interp(s0, c.s, c.xy[:, 1]))
        yaw = float(np.interp(s0, c.s, c.heading))
        var_v = tr.P[1, 1] + p.q * (t_now - tr.t_last_update)
        out.append(
            ObjectState(
                id=f"{prefix}{tr.id}",
                x=x,
                y=y,
                yaw=yaw,
                v=max(float(x0[k, 1]), 0.0),
                source=source,
                timestamp=float(t_now),
                length=length,
                width=width,
                sigma_pos=float(sigma[k, 0]),
                sigma_v=float(np.sqrt(var_v)),
                prediction=LanePrediction(tr.lane, tau, mu[k], sigma[k]),
                coast=max(float(t_now - tr.t_last_update), 0.0),
            )
        )
    return tuple(out)
