"""sim.attribution: whose collision. By construction of the contact: a recorded driver who
rear-ends the CAV, or hits it standing, is at fault; a CAV driving into a replayed vehicle
ahead (also at walking pace), or crossing a vehicle's path, is; a vehicle that reacts (not
replayed) never is. In closed loop, on the main road's lane and on the CAV's own approach
(lane "minor"): a replayed car that cannot react rear-ends the CAV (the driver's), the CAV
drives into a replayed car that appears ahead of it (the CAV's); the metrics count each."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.attribution import (
    CAV,
    RECORDED_DRIVER,
    collision_party,
    recorded_driver_at_fault,
)
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import RecordedVehicle, Scenario

J = load_builtin("occluded_yield_junction")

# (CAV pose x, y, ψ, v), (other's pose), who is at fault; the CAV at the origin heading +x
CONTACTS = {
    "standing, hit from behind": ((0, 0, 0, 0.0), (-4.5, 0.2, 0.05, 6.0), RECORDED_DRIVER),
    "standing, hit from the side": ((0, 0, 0, 0.05), (0.5, 2.5, -np.pi / 2, 8.0),
                                    RECORDED_DRIVER),
    "moving, rear-ended by a faster car": ((0, 0, 0.1, 3.0), (-4.6, -0.3, 0.0, 9.0),
                                           RECORDED_DRIVER),
    "drives into a standing car ahead": ((0, 0, 0, 5.0), (4.6, 0.1, 0.0, 0.0), CAV),
    "drives into a slower car ahead": ((0, 0, 0, 8.0), (4.6, 0.0, 0.0, 4.0), CAV),
    "creeps into a standing car ahead (rear-end at walking pace)": ((0, 0, 0, 0.05),
                                                                    (4.6, 0.1, 0.02, 0.0), CAV),
    "standing, a car ahead in the next lane cuts back onto it": ((0, 0, 0, 0.0),
                                                                 (3.0, 1.5, -0.6, 2.0),
                                                                 RECORDED_DRIVER),
    "crossing, hit behind its centre from the side": ((0, 0, 0, 2.0),
                                                      (-0.5, 2.5, -np.pi / 2, 8.0), CAV),
    "a slower car behind it (the CAV backed or cut in)": ((0, 0, 0, 8.0), (-4.6, 0, 0, 5.0),
                                                          CAV),
    "oncoming, behind its centre": ((0, 0, 0, 3.0), (-4.0, 1.0, np.pi, 8.0), CAV),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(CONTACTS))
def test_the_rule_for_one_contact(name):
    ego, other, party = CONTACTS[name]
    assert collision_party(ego, other, replayed=True) == party
    assert collision_party(ego, other, replayed=False) == CAV  # a driver who reacts


def test_the_rule_is_vectorised_over_contacts():
    ego = np.array([c[0] for c in CONTACTS.values()], dtype=float)
    other = np.array([c[1] for c in CONTACTS.values()], dtype=float)
    expect = [c[2] == RECORDED_DRIVER for c in CONTACTS.values()]
    assert recorded_driver_at_fault(ego, other).tolist() == expect


def _along_route(vid: int, s: np.ndarray, v, t0: float = 0.0, lane: str = "target"
                 ) -> RecordedVehicle:  # fmt: skip
    """A recorded car (4.5 m × 1.8 m) on the CAV's route at arc lengths ``s`` [m], dt 0.1 s;
    ``lane`` the one it is replayed on ("target": projected onto the main road's lane, off
    it; "minor": on the ego lane, the CAV's approach)."""
    xy = J.ego_route.point_at(s)
    return RecordedVehicle(id=vid, lane=lane, t0=t0, dt=0.1, x=xy[:, 0].tolist(),
                           y=xy[:, 1].tolist(), yaw=J.ego_route.heading_at(s).tolist(),
                           v=np.broadcast_to(v, s.shape).tolist())  # fmt: skip


@pytest.fixture(scope="module")
def planner():
    return Planner(J, PlannerConfig())


def _episode(planner, car: RecordedVehicle, ego_v0: float):
    scn = Scenario(name="attribution", traffic="replay", recorded=(car,), duration=6.0,
                   ego_s0=40.0, ego_v0=ego_v0, jitter_ego_v=0.0)  # fmt: skip
    ep = run_episode(scn, 0, planner, record_frames=False)
    return ep, episode_metrics(ep, planner)


@pytest.mark.parametrize("lane", ["target", "minor"])
def test_a_recorded_driver_who_cannot_react_rear_ends_the_cav(planner, lane):
    """The CAV starts standing at s = 40 m; a recorded car comes up its route from s = 5 m at
    12 m/s and does not brake: it hits the CAV from behind — the driver's collision."""
    tk = 0.1 * np.arange(61)
    ep, m = _episode(planner, _along_route(1, 5.0 + 12.0 * tk, 12.0, lane=lane), ego_v0=0.0)
    assert ep.outcome == "collision" and ep.collision_with == f"{lane}1"
    assert ep.collision_fault == RECORDED_DRIVER
    assert m["collision_recorded_driver"] and not m["collision_cav"] and m["collision"]
    assert m["traffic"] == "replay"
    assert ep.t[-1] < 3.3  # it closed the 35 m at 12 m/s, less what the CAV drove meanwhile


@pytest.mark.parametrize("lane", ["target", "minor"])
def test_the_cav_driving_into_a_replayed_car_is_the_cavs_collision(planner, lane):
    """The CAV at 8.33 m/s from s = 40 m; at 1 s a standing car appears 3 m ahead of its front
    (centre at s = 40 + 8.33 + 2.4 + 3 + 2.25): no braking stops in 3 m — the CAV's collision
    (on the approach: the CAV rear-ends a recorded lead vehicle)."""
    s_car = np.full(50, 40.0 + 8.33 + 2.4 + 3.0 + 2.25)
    ep, m = _episode(planner, _along_route(2, s_car, 0.0, t0=1.0, lane=lane), ego_v0=8.33)
    assert ep.outcome == "collision" and ep.collision_with == f"{lane}2"
    assert ep.collision_fault == CAV and ep.t[-1] >= 1.0
    assert m["collision_cav"] and not m["collision_recorded_driver"]
