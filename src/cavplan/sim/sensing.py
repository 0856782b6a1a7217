"""Sensor pipelines of the simulator: the ego's own perception (L_ego) and the infrastructure.

Ground truth is a table of objects (N, 4: x [m], y [m], yaw [rad], v [m/s]) with lengths and
widths [m]. A sensor detects them with :func:`cavplan.sim.perception.detect` (range, field of
view, occlusion by the house and — for the ego's sensors — by other vehicles, detection
probability, Gaussian noise); detections are mapped to lane coordinates with
:func:`cavplan.environment.lanes.assign_lanes` (lanes ordered so that the target lane wins where
the ego route runs along it). The ego tracks them with a lane Kalman filter and reports L_ego
with predictions; the infrastructure detections go to the MEC server (:mod:`cavplan.v2x.mec`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.config import CUT_IN_OFFSET
from cavplan.environment.cut_in import cut_in_detections
from cavplan.environment.lanes import assign_lanes, track_objects
from cavplan.environment.objects import ObjectState
from cavplan.environment.tracking import SENSOR_TRACKER, Detections, MultiTracker, TrackerParams
from cavplan.road.junction import Junction, Lane
from cavplan.sim.perception import SensorParams, detect


class InfraSensor(BaseModel):
    """A fixed infrastructure sensor: pose [m, m, rad] and sensor parameters."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    x: float
    y: float
    yaw: float
    sensor: SensorParams


def default_infra_sensors(junction: Junction | None = None) -> tuple[InfraSensor, ...]:
    """A camera 8 m past the merge point looking back along the main road and a lidar on a
    pole 40 m before it; both 7.25 m left of the target lane's centre (5.5 m north of the
    road's centre line on the built-in junction), mounted high (no occlusion by vehicles),
    limited to the junction's infrastructure FOV (the main road from 85 m before the merge
    point to 10 m past it), overlapping between 85 m before and 5 m past it. Placed along
    ``junction``'s target lane (default: the built-in junction's, x = 8 and −40 m)."""
    camera = SensorParams(
        max_range=100.0, fov_half_angle=np.deg2rad(20.0), sigma_pos=0.4, sigma_v=0.4,
        p_detect=0.92, mutual_occlusion=False,
    )  # fmt: skip
    lidar = SensorParams(
        max_range=60.0, sigma_pos=0.15, sigma_v=0.2, p_detect=0.97, mutual_occlusion=False
    )
    if junction is None:
        return (
            InfraSensor(name="camera", x=8.0, y=5.5, yaw=np.pi, sensor=camera),
            InfraSensor(name="lidar", x=-40.0, y=5.5, yaw=0.0, sensor=lidar),
        )
    centre = junction.target_lane.centre
    s_m = junction.s_exit + junction.target_offset
    s = np.array([s_m + 8.0, s_m - 40.0])
    (cx, cy), (lx, ly) = centre.from_frenet(s, np.full(2, 7.25))
    h_c, h_l = centre.heading_at(s)
    return (
        InfraSensor(name="camera", x=float(cx), y=float(cy), yaw=float(h_c) + np.pi,
                    sensor=camera),
        InfraSensor(name="lidar", x=float(lx), y=float(ly), yaw=float(h_l), sensor=lidar),
    )  # fmt: skip


def ego_lanes(junction: Junction) -> tuple[Lane, ...]:
    """Lanes the ego perception tracks along, in order of preference."""
    return (junction.target_lane, junction.opposite_lane, junction.ego_lane,
            *junction.parallel_lanes)  # fmt: skip


def sense(
    rng: np.random.Generator,
    viewer_xy: np.ndarray,
    viewer_yaw: float,
    truth: np.ndarray,
    lengths: np.ndarray,
    widths: np.ndarray,
    junction: Junction,
    lanes: tuple[Lane, ...],
    sensor: SensorParams,
    fov_polygon=None,
    cut_in_offset: float = CUT_IN_OFFSET,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detections of one sensor in lane coordinates: (lane names (M,), s (M,) [m], v (M,));
    one on another lane of the target lane's direction predicted to enter the target lane
    (``cut_in_offset`` [m], :mod:`cavplan.environment.cut_in`) is on the target lane."""
    if truth.shape[0] == 0:
        return np.array([], dtype=str), np.zeros(0), np.zeros(0)
    mask, noisy = detect(
        rng, viewer_xy, viewer_yaw, truth, lengths, widths, [junction.house], sensor, fov_polygon
    )
    det = noisy[mask]
    idx, s, cos = assign_lanes(lanes, det[:, :2], det[:, 2])
    idx, s, cos = cut_in_detections(lanes, idx, s, cos, det[:, :2], det[:, 2], widths[mask],
                                    cut_in_offset)  # fmt: skip
    ok = idx >= 0
    names = np.array([lanes[i].name for i in idx[ok]], dtype=str)
    return names, s[ok], det[ok, 3] * cos[ok]


class EgoPerceptionParams(BaseModel):
    """The ego's sensors and tracker."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sensor: SensorParams = SensorParams()
    tracker: TrackerParams = SENSOR_TRACKER
    min_hits: int = Field(2, ge=1, description="updates before a track is reported")
    horizon: float = Field(10.0, gt=0, description="prediction horizon [s]")


@dataclass
class EgoPerception:
    """L_ego: detect, track along lanes, predict (one call per planning cycle)."""

    junction: Junction
    params: EgoPerceptionParams = field(default_factory=EgoPerceptionParams)
    tracker: MultiTracker = field(default_factory=MultiTracker)

    def step(
        self, rng: np.random.Generator, t: float, ego_xy: np.ndarray, ego_yaw: float,
        truth: np.ndarray, lengths: np.ndarray, widths: np.ndarray,
    ) -> tuple[ObjectState, ...]:  # fmt: skip
        """Sense (:meth:`sense`) and track (:meth:`track`) in one call."""
        names, s, v = self.sense(rng, ego_xy, ego_yaw, truth, lengths, widths)
        return self.track(t, names, s, v)

    def sense(
        self, rng: np.random.Generator, ego_xy: np.ndarray, ego_yaw: float, truth: np.ndarray,
        lengths: np.ndarray, widths: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """The ego sensors' detections (lane names, lane arc lengths s [m], speeds v [m/s]):
        the world's part (truth, occlusion, noise)."""
        lanes = ego_lanes(self.junction)
        return sense(rng, ego_xy, ego_yaw, truth, lengths, widths, self.junction, lanes,
                     self.params.sensor)  # fmt: skip

    def track(self, t: float, names: np.ndarray, s: np.ndarray, v: np.ndarray
              ) -> tuple[ObjectState, ...]:  # fmt: skip
        """L_ego from the detections at t [s]: the vehicle's part (tracking, prediction)."""
        p = self.params
        lanes = ego_lanes(self.junction)
        self.tracker = self.tracker.step(Detections(names, s, t, v), t, p.tracker)
        by_name = {ln.name: ln for ln in lanes}
        return track_objects(
            self.tracker, by_name, t, "ego", "ego", p.tracker, p.horizon, min_hits=p.min_hits
        )
