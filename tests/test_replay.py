"""sim.replay: recorded vehicles replayed, non-reactive. Against analytic motion: on a straight
lane the replayed centre is the recorded one at the recorded times and linear in time between
them (within 1e-6 m); on a circular lane the recorded states exactly, halfway between them the
chord's midpoint (the sampling error of the recording, R (1 − cos(θ/2)), θ = v dt / R), and
the lane coordinates within the centre line's own sampling; no vehicle before its first state;
past its last one it continues at its last speed along its lane, or vanishes if it had left
the lane; in an episode the frames show the recording. On the CAV's approach (lane "minor",
the ego lane): a recorded lead vehicle at its recorded pose, in the "minor" LaneTraffic while
its centre is on the lane (in the target lane's past the merge point), in the ground truth
also off it; in closed loop the CAV stops behind one that brakes to a stop."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from cavplan.road.junction import Lane, load_builtin
from cavplan.road.path import ReferencePath
from cavplan.sim.episode import run_episode
from cavplan.sim.replay import lane_traffic, replay_frame, replay_table
from cavplan.sim.scenario import RecordedVehicle, Scenario
from cavplan.sim.traffic import IDMParams

J = load_builtin("occluded_yield_junction")
LANES = {"target": J.target_lane, "opposite": J.opposite_lane}
PHYSICS_DT = 0.01  # [s] the simulator's clock (the recordings' dt is 0.1 s)


def recorded(vid, xy, yaw, v, t0=0.0, dt=0.1, lane="target", **kw) -> RecordedVehicle:
    xy = np.asarray(xy, dtype=float)
    n = xy.shape[0]
    return RecordedVehicle(id=vid, lane=lane, t0=t0, dt=dt, x=xy[:, 0].tolist(),
                           y=xy[:, 1].tolist(), yaw=np.broadcast_to(yaw, n).tolist(),
                           v=np.broadcast_to(v, n).tolist(), **kw)  # fmt: skip


def on_target(s) -> tuple[np.ndarray, np.ndarray]:
    """Points and headings of the target lane's centre at arc lengths ``s`` [m]."""
    c = J.target_lane.centre
    return c.point_at(s), c.heading_at(s)


def braking_car(t0: float = 0.7, n: int = 31) -> tuple[RecordedVehicle, np.ndarray, np.ndarray]:
    """On the target lane from s = 20 m at 10 m/s braking 1.5 m/s² (dt 0.1 s, from ``t0``)."""
    tk = 0.1 * np.arange(n)
    s = 20.0 + 10.0 * tk - 0.75 * tk**2
    xy, yaw = on_target(s)
    return recorded(5, xy, yaw, 10.0 - 1.5 * tk, t0=t0), xy, s


def test_the_target_lane_is_straight():
    """(The premise of the straight-lane tests: the built-in main road runs along x.)"""
    assert np.ptp(J.target_lane.centre.heading) < 1e-12


def test_replay_reproduces_the_recorded_states_on_a_straight_lane():
    """At the recorded times t0 + k dt as the simulator's 10 ms clock reaches them: the
    recorded centre, heading and speed within 1e-6; the lane's s is the recorded arc length."""
    car, xy, s = braking_car()
    table = replay_table([car], LANES)
    steps = np.round((0.7 + 0.1 * np.arange(31)) / PHYSICS_DT).astype(int)
    for k, m in enumerate(steps):
        f = replay_frame(table, LANES, m * PHYSICS_DT)
        assert f.ids.tolist() == [5] and f.on_lane.all()
        np.testing.assert_allclose([f.x[0], f.y[0]], xy[k], atol=1e-6)
        assert f.v[0] == pytest.approx(10.0 - 0.15 * k, abs=1e-6)
        assert f.yaw[0] == pytest.approx(car.yaw[k], abs=1e-9)
        assert f.s[0] == pytest.approx(s[k], abs=1e-6) and abs(f.d[0]) < 1e-6


def test_between_states_the_replay_is_linear_in_time():
    """A car at constant speed 9 m/s: at every 10 ms step between the 0.1 s states the replayed
    centre is x0 + v (t − t0) (linear motion: interpolation is exact) within 1e-6 m."""
    tk = 0.1 * np.arange(21)
    xy, yaw = on_target(30.0 + 9.0 * tk)
    table = replay_table([recorded(1, xy, yaw, 9.0, t0=0.3)], LANES)
    for m in range(30, 231):
        t = m * PHYSICS_DT
        f = replay_frame(table, LANES, t)
        np.testing.assert_allclose([f.x[0], f.y[0]], on_target([30.0 + 9.0 * (t - 0.3)])[0][0],
                                   atol=1e-6)  # fmt: skip


def _circle_lane(radius: float, width: float = 3.5) -> Lane:
    """A quarter circle counter-clockwise around the origin from (R, 0), sampled at 0.25 m."""
    th = np.linspace(0.0, np.pi / 2, 400)
    centre = ReferencePath.from_polyline(radius * np.column_stack([np.cos(th), np.sin(th)]),
                                         spacing=0.25)  # fmt: skip
    left, right = centre.offset(0.5 * width), centre.offset(-0.5 * width)
    polygon = shapely.make_valid(Polygon(np.vstack([left.xy, right.xy[::-1]])))
    return Lane(centre=centre, width=width, left=left, right=right, polygon=polygon, name="arc")


def test_on_a_curved_lane_the_replay_is_within_the_sampling_error():
    """A car on a circle of R = 15 m at 8 m/s, recorded every 0.1 s: at the recorded times its
    states (1e-9 m); halfway between two, the chord's midpoint, at R cos(θ/2) from the centre
    (θ = v dt / R: the recording's own sampling error, 5.3 mm here); its lane offset d of the
    order of the centre line's sampling, within twice the chord's sagitta h² / (8 R) (0.5 mm,
    h = 0.25 m), and P(s) + d n the position (1e-6 m)."""
    r, v, dt = 15.0, 8.0, 0.1
    lane = _circle_lane(r)
    lanes = {"target": lane, "opposite": lane}
    phi = v * dt * np.arange(15) / r
    xy = r * np.column_stack([np.cos(phi), np.sin(phi)])
    table = replay_table([recorded(3, xy, phi + np.pi / 2, v)], lanes)
    theta = v * dt / r
    h = float(np.max(np.diff(lane.centre.s)))  # the centre line's sample spacing (≤ 0.25 m)
    for k in range(14):
        f = replay_frame(table, lanes, k * dt)
        np.testing.assert_allclose([f.x[0], f.y[0]], xy[k], atol=1e-9)
        assert abs(f.d[0]) <= 2.0 * h**2 / (8 * r)
        np.testing.assert_allclose(lane.centre.from_frenet(f.s, f.d)[0], xy[k], atol=1e-6)
        mid = replay_frame(table, lanes, (k + 0.5) * dt)
        assert np.hypot(mid.x[0], mid.y[0]) == pytest.approx(r * np.cos(theta / 2), abs=1e-9)
        assert r - np.hypot(mid.x[0], mid.y[0]) == pytest.approx((v * dt) ** 2 / (8 * r),
                                                                 rel=1e-3)  # fmt: skip


def test_before_its_first_state_a_vehicle_does_not_exist():
    table = replay_table([braking_car(t0=0.7)[0]], LANES)
    assert replay_frame(table, LANES, 0.69).ids.size == 0
    assert replay_frame(table, LANES, 0.7).ids.size == 1


def test_past_its_last_state_it_continues_at_its_last_speed_along_its_lane():
    """The braking car ends at 3.7 s with 5.5 m/s at s_end: at 5.2 s it is at s_end + 5.5 · 1.5
    on the lane centre, heading along it; it vanishes once s reaches the lane's end."""
    car, xy, s = braking_car()
    table = replay_table([car], LANES)
    f = replay_frame(table, LANES, 5.2)
    x_expect, yaw_expect = on_target([s[-1] + 5.5 * 1.5])
    np.testing.assert_allclose([f.x[0], f.y[0]], x_expect[0], atol=1e-6)
    assert f.v[0] == pytest.approx(5.5) and f.yaw[0] == pytest.approx(yaw_expect[0])
    t_gone = 3.7 + (J.target_lane.centre.length - s[-1]) / 5.5
    assert replay_frame(table, LANES, t_gone - 0.01).ids.size == 1
    assert replay_frame(table, LANES, t_gone + 0.01).ids.size == 0


def test_a_vehicle_that_left_its_lane_vanishes_after_its_last_state():
    """A car that turns off (its last centre 5 m beside the lane, |d| > w/2) exists until its
    last state and not after; while off the lane it is in the ground truth, not on the lane's
    LaneTraffic."""
    tk = 0.1 * np.arange(21)
    xy, yaw = on_target(40.0 + 8.0 * tk)
    xy[:, 1] -= np.linspace(0.0, 5.0, 21)  # (the lane's right is −y: the road runs along +x)
    table = replay_table([recorded(2, xy, yaw, 8.0)], LANES)
    end = replay_frame(table, LANES, 2.0)
    assert end.ids.size == 1 and not end.on_lane[0]
    assert lane_traffic(end, LANES, IDMParams())["target"].n == 0
    assert lane_traffic(replay_frame(table, LANES, 0.0), LANES, IDMParams())["target"].n == 1
    assert replay_frame(table, LANES, 2.01).ids.size == 0


def test_lane_traffic_holds_the_vehicles_on_their_lanes_sorted_by_s():
    a, _, _ = braking_car(t0=0.0)
    tk = 0.1 * np.arange(11)
    xy, yaw = on_target(60.0 + 5.0 * tk)
    b = recorded(9, xy, yaw, 5.0)
    c_xy = J.opposite_lane.centre.point_at([10.0])
    c = recorded(4, c_xy, J.opposite_lane.centre.heading_at([10.0]), 0.0, lane="opposite")
    lanes = lane_traffic(replay_frame(replay_table([b, c, a], LANES), LANES, 0.0), LANES,
                         IDMParams())  # fmt: skip
    assert lanes["target"].ids.tolist() == [5, 9]
    np.testing.assert_allclose(lanes["target"].s, [20.0, 60.0], atol=1e-6)
    assert lanes["opposite"].ids.tolist() == [4] and lanes["opposite"].v.tolist() == [0.0]


def test_an_episode_shows_the_recording_in_its_frames():
    """The simulator under traffic "replay": at each planning tick (10 Hz) the frame's vehicle
    is the recorded one (the braking car, from t0 = 0.7 s)."""
    car, xy, _ = braking_car()
    scn = Scenario(name="replayed", traffic="replay", recorded=(car,), duration=3.0,
                   jitter_ego_v=0.0)  # fmt: skip
    ep = run_episode(scn, 0)
    seen = 0
    for f in ep.frames:
        k = round((f.t - 0.7) / 0.1)
        if f.t < 0.7 - 1e-9:
            assert "target5" not in f.other_ids
            continue
        row = f.others[f.other_ids.index("target5")]
        np.testing.assert_allclose(row[:2], xy[k], atol=1e-6)
        assert row[4] == car.length and row[5] == car.width
        seen += 1
    assert seen == 24


def test_replay_needs_recorded_trajectories_on_the_command_line():
    from cavplan.sim.scenario import parse_scenario

    with pytest.raises(ValueError, match="traffic=replay needs recorded trajectories"):
        parse_scenario("gap:traffic=replay")
    with pytest.raises(ValueError, match="no vehicle ahead"):
        Scenario(name="x", traffic="replay", lead={"gap": 30.0})


# ------------------------------------------------------------------------------ the CAV's approach

ALL_LANES = {**LANES, "minor": J.ego_lane}  # (the simulator's: the ego lane is "minor")


def on_route(s) -> tuple[np.ndarray, np.ndarray]:
    """Points and headings of the ego route (the ego lane's centre) at arc lengths ``s`` [m]."""
    return J.ego_route.point_at(s), J.ego_route.heading_at(s)


def braking_lead(
    s0: float = 45.0, v0: float = 8.0, t_brake: float = 1.0, b: float = 3.0,
    t_go: float | None = None, a: float = 1.5, n: int = 51,
) -> tuple[RecordedVehicle, np.ndarray]:  # fmt: skip
    """A recorded car on the CAV's approach (lane "minor", dt 0.1 s from t = 0, n states):
    from s = ``s0`` at ``v0``, braking ``b`` from ``t_brake`` to a stop at s0 + v0 t_brake +
    v0²/(2b), standing there — until ``t_go`` (None: never), from when it pulls away at ``a``;
    its recorded arc lengths."""
    tk = 0.1 * np.arange(n)
    tb = np.clip(tk - t_brake, 0.0, v0 / b)
    s = s0 + v0 * np.minimum(tk, t_brake) + v0 * tb - 0.5 * b * tb**2
    v = np.where(tk < t_brake, v0, np.maximum(v0 - b * (tk - t_brake), 0.0))
    if t_go is not None:
        tg = np.maximum(tk - t_go, 0.0)
        s, v = s + 0.5 * a * tg**2, v + a * tg
    xy, yaw = on_route(s)
    return recorded(7, xy, yaw, v, lane="minor"), s


def test_the_approach_is_straight_up_to_the_curve():
    """(The premise of the approach tests: the built-in route runs along +y up to s = 120 m.)"""
    s = np.linspace(0.0, J.s_curve_start, 50)
    assert np.ptp(J.ego_route.heading_at(s)) < 1e-12 and J.s_curve_start == 120.0


def test_a_recorded_lead_on_the_approach_is_where_it_was_recorded_and_on_the_minor_lane():
    """The braking car on the approach, at every 10 ms step of its first 3 s: its centre is
    the recording's, linear in time between the 0.1 s states (on a straight lane: the route's
    point at the linearly interpolated arc length, within 1e-6 m), its speed likewise; it is
    in the "minor" LaneTraffic at that s, on no main-road lane's."""
    car, s = braking_lead()
    table = replay_table([car], ALL_LANES)
    tk = 0.1 * np.arange(s.size)
    for m in range(301):
        t = m * PHYSICS_DT
        f = replay_frame(table, ALL_LANES, t)
        s_t = np.interp(t, tk, s)
        assert f.names == ["minor7"] and f.on_lane.all()
        np.testing.assert_allclose([f.x[0], f.y[0]], on_route([s_t])[0][0], atol=1e-6)
        assert f.v[0] == pytest.approx(np.interp(t, tk, car.v), abs=1e-9)
        lanes = lane_traffic(f, ALL_LANES, IDMParams(), (J.s_exit, J.target_offset))
        assert lanes["minor"].ids.tolist() == [7] and lanes["minor"].s[0] == pytest.approx(s_t)
        assert lanes["target"].n == 0 and lanes["opposite"].n == 0


def test_a_recorded_vehicle_turning_off_the_approach_leaves_the_minor_lane_only():
    """A car on the approach drifting 5.1 m to the right (+x) over 2 s: while |d| ≤ w/2 it is
    in the "minor" LaneTraffic, beyond it is not — but still in the frame (the ground truth)
    until its last state; after that it has turned off, and vanishes."""
    tk = 0.1 * np.arange(21)
    xy, yaw = on_route(40.0 + 8.0 * tk)
    xy[:, 0] += np.linspace(0.0, 5.1, 21)  # (no state on the lane's edge |d| = w/2)
    table = replay_table([recorded(3, xy, yaw, 8.0, lane="minor")], ALL_LANES)
    half = 0.5 * J.ego_lane.width
    for k in range(21):
        f = replay_frame(table, ALL_LANES, 0.1 * k)
        on = abs(xy[k, 0] - J.ego_route.point_at([0.0])[0, 0]) <= half
        assert f.names == ["minor3"] and bool(f.on_lane[0]) == on
        assert lane_traffic(f, ALL_LANES, IDMParams())["minor"].n == int(on)
    assert replay_frame(table, ALL_LANES, 2.01).ids.size == 0


def test_past_its_last_state_a_lead_goes_on_along_the_route_and_onto_the_target_lane():
    """A car recorded on the approach from s = 100 m at 6 m/s for 2 s goes on along the ego
    route at 6 m/s: at 6 s it is at the route's point s = 100 + 36 m, heading along it; once
    past the merge point (s ≥ s_exit) it counts in the target lane's LaneTraffic at s +
    target_offset (as the simulator's minor-road vehicle moves over), without ``merge`` in
    the "minor" one; its ground-truth name stays "minor8"."""
    tk = 0.1 * np.arange(21)
    xy, yaw = on_route(100.0 + 6.0 * tk)
    table = replay_table([recorded(8, xy, yaw, 6.0, lane="minor")], ALL_LANES)
    f = replay_frame(table, ALL_LANES, 6.0)
    expect_xy, expect_yaw = on_route([136.0])
    np.testing.assert_allclose([f.x[0], f.y[0]], expect_xy[0], atol=1e-6)
    assert f.yaw[0] == pytest.approx(float(expect_yaw[0]), abs=1e-6) and f.v[0] == 6.0
    t_past = 2.0 + (J.s_exit + 3.0 - 112.0) / 6.0  # 3 m past the merge point
    past = replay_frame(table, ALL_LANES, t_past)
    lanes = lane_traffic(past, ALL_LANES, IDMParams(), (J.s_exit, J.target_offset))
    assert past.names == ["minor8"] and lanes["minor"].n == 0
    assert lanes["target"].ids.tolist() == [8]
    assert lanes["target"].s[0] == pytest.approx(J.s_exit + 3.0 + J.target_offset, abs=1e-6)
    assert lane_traffic(past, ALL_LANES, IDMParams())["minor"].ids.tolist() == [8]


def test_a_replay_without_the_lane_of_a_recorded_vehicle_says_so():
    car, _ = braking_lead()
    with pytest.raises(ValueError, match="on lane 'minor', which the replay was not given"):
        replay_table([car], LANES)


@pytest.fixture(scope="module")
def behind_a_braking_lead():
    """Closed loop (12 s, traffic replay): the CAV from s = 20 m at 8.33 m/s behind the
    recorded car of :func:`braking_lead`, which brakes 3 m/s² from 1 s to a stop at s = 45 +
    8 + 8²/6 = 63.7 m (by 3.7 s), stands there until 8 s and then pulls away at 1.5 m/s²."""
    car, s = braking_lead(t_go=8.0, n=121)
    scn = Scenario(name="lead", traffic="replay", recorded=(car,), duration=12.0, ego_s0=20.0,
                   jitter_ego_v=0.0)  # fmt: skip
    return run_episode(scn, 0), car, s


def test_an_episode_has_the_recorded_lead_in_its_ground_truth(behind_a_braking_lead):
    """Every frame (10 Hz: the planning ticks fall on the recording's 0.1 s states) holds
    "minor7" once (the replay's "minor" lane, not also an IDM vehicle ahead), at its recorded
    pose and speed."""
    ep, car, s = behind_a_braking_lead
    for f in ep.frames:
        assert f.other_ids == ("minor7",)
        row = f.others[f.other_ids.index("minor7")]
        k = round(f.t / 0.1)
        np.testing.assert_allclose(row[:2], [car.x[k], car.y[k]], atol=1e-6)
        assert row[3] == pytest.approx(car.v[k], abs=1e-9)
    assert len(ep.frames) == 121  # t = 0, 0.1, …, 12 s


def test_the_cav_stops_behind_a_recorded_lead_that_brakes_to_a_stop(behind_a_braking_lead):
    """It perceives the lead through its sensors (nobody brakes for it: the recording does
    not react), slows to walking pace behind it while it stands (below 0.5 m/s) and follows
    it once it pulls away: no collision, the gap between the boxes never below 1 m, the CAV
    behind the lead throughout."""
    ep, car, s = behind_a_braking_lead
    assert not ep.collision and ep.outcome == "timeout", ep.outcome
    assert ep.min_gap > 1.0
    standing = (ep.t > 3.7) & (ep.t < 8.0)
    assert ep.state[standing, 3].min() < 0.5 and ep.state[-1, 3] > 2.0
    lead_rear = np.interp(ep.t, 0.1 * np.arange(s.size), s) - 0.5 * car.length
    assert np.all(ep.s + 0.5 * 4.8 < lead_rear)  # (the CAV's box is centred on its reference)


def test_the_cav_keeps_a_gap_to_a_recorded_car_standing_ahead():
    """A recorded car standing on the approach at s = 60 m for good, the CAV standing 10 m
    behind it (centres): within 20 s it does not touch it, and it keeps most of the standstill
    gap (SafetyParams.standstill_gap, 2 m; before it the planner followed a standing leader up
    to the bumpers, and the tracked estimate's error closed the rest at about 11 s)."""
    xy, yaw = on_route(np.full(2, 60.0))
    car = recorded(9, xy, yaw, 0.0, lane="minor")
    scn = Scenario(name="standing", traffic="replay", recorded=(car,), duration=20.0,
                   ego_s0=50.0, ego_v0=0.0, jitter_ego_v=0.0)  # fmt: skip
    ep = run_episode(scn, 0, record_frames=False)
    assert not ep.collision, (ep.t[-1], ep.collision_fault)
    bumpers = 60.0 - 0.5 * car.length - (np.asarray(ep.s) + 0.5 * 4.8)
    assert bumpers.min() >= 1.0
