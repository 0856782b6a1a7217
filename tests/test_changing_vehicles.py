"""Main-road vehicles on a parallel lane and their change into the target lane
(cavplan.sim.changing_vehicles, wired into cavplan.sim.episode)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydantic import ValidationError

from cavplan.config import PlannerConfig
from cavplan.planning.planner import Planner
from cavplan.road.junction import _make_lane, _straight_path, load_builtin
from cavplan.road.path import ReferencePath
from cavplan.sim import changing_vehicles as cv
from cavplan.sim import traffic as tr
from cavplan.sim.episode import _lanes, _truth, run_episode
from cavplan.sim.lane_change import lateral_offset
from cavplan.sim.scenario import PARALLEL, MainRoadVehicle, Scenario, check_lanes, suite
from test_cli import assert_one_line_error, run

Y_TARGET, Y_PARALLEL = -1.75, -5.25  # [m] lane centres (straight, eastbound from x = −200 m)


@pytest.fixture(scope="module")
def junction():
    """The built-in junction with a second eastbound lane 3.5 m right of the target lane."""
    j = load_builtin("occluded_yield_junction")
    lane = _make_lane(_straight_path(-200.0, 150.0, Y_PARALLEL, 0.25), 3.5, "parallel1")
    return dataclasses.replace(j, parallel_lanes=(lane,))


def test_change_leaves_its_lane_for_the_target_lane_traffic(junction):
    """A vehicle at 8 m/s on parallel1 is in the ground truth on its lane's centre until it
    reaches s_start; then its lateral offset follows the quintic step over 2 s (the lanes are
    parallel and straight: y = −5.25 + w · 3.5); afterwards it is a vehicle of the target
    lane's LaneTraffic at the same s (ds = 0: both lanes start at x = −200 m), id kept."""
    lanes = _lanes(junction)
    traffic = {n: tr.spawn(ln, [], [], junction.v_sl) for n, ln in lanes.items()}
    traffic["parallel1"] = tr.spawn(lanes["parallel1"], [100.0], [8.0], 8.0, ids=[7])
    due = (cv.ChangeDue(7, "parallel1", 104.0, 2.0),)
    changers: tuple[cv.Changer, ...] = ()
    dt, t_start = 0.01, None
    for k in range(400):
        t = k * dt
        truth, ids = _truth(traffic, junction, None, changers, t)
        assert ids == [f"{'target' if t_start and t >= t_start + 2.0 else 'parallel1'}7"]
        if t_start is None:
            assert truth[0, 1] == pytest.approx(Y_PARALLEL)
        else:
            y_ref, _ = lateral_offset(t, t_start, 2.0, Y_PARALLEL, Y_TARGET)
            assert truth[0, 1] == pytest.approx(float(y_ref), abs=1e-9)
        at_t = dict(traffic)
        for name in lanes:
            o_s, o_v, o_l = cv.obstacles(changers, name)
            traffic[name] = tr.step_fast(traffic[name], dt, o_s, o_v, o_l)
        changers, arrived = cv.step(changers, at_t, lanes, t, dt, junction.v_sl)
        traffic["target"] = tr.join(traffic["target"], arrived)
        traffic, new, due = cv.start(traffic, due, lanes, t + dt)
        if new:
            t_start = new[0].t_start
            assert new[0].ds == pytest.approx(0.0, abs=1e-9)
            assert float(new[0].car.s[0]) == pytest.approx(104.0, abs=8.0 * dt)
            assert traffic["parallel1"].n == 0
        changers += new
    assert t_start == pytest.approx(0.5, abs=dt + 1e-9)
    assert not changers and traffic["parallel1"].n == 0
    assert traffic["target"].ids.tolist() == [7]
    assert float(traffic["target"].s[0]) == pytest.approx(100.0 + 8.0 * 4.0, abs=1e-6)
    assert float(traffic["target"].v[0]) == pytest.approx(8.0)


def test_episode_ground_truth_on_the_parallel_lane_then_the_target_lane(junction):
    """Closed loop (far from the CAV): the vehicle is seen on parallel1, between the lanes
    during its change, then on the target lane (id "target<vid>")."""
    v = MainRoadVehicle(lane="parallel1", t_merge=10.0, v=8.0, change_x=-75.0, change_time=2.0)
    scn = Scenario(name="t", duration=4.0, jitter_t=0.0, jitter_ego_v=0.0, vehicles=(v,))
    ep = run_episode(scn, 0, Planner(junction, PlannerConfig()))
    by_t = {round(f.t, 2): (f.other_ids, f.others) for f in ep.frames}
    assert by_t[0.0][0] == ("parallel10",) and by_t[0.0][1][0, :2] == pytest.approx((-80, -5.25))
    ids, others = by_t[1.5]  # mid-change (start at x = −75 m, t = 0.63 s)
    assert ids == ("parallel10",) and Y_PARALLEL < others[0, 1] < Y_TARGET
    ids, others = by_t[3.5]
    assert ids == ("target0",) and others[0, :2] == pytest.approx((-52.0, Y_TARGET))


def test_lanes_a_junction_does_not_have_are_a_one_line_error(junction):
    """parallel2 on a junction with one parallel lane, parallel1 on the built-in junction."""
    scn = Scenario(name="x", vehicles=(MainRoadVehicle(lane="parallel2", t_merge=5.0),))
    with pytest.raises(ValueError, match="lane 'parallel2', which this junction does not have"):
        check_lanes(scn, _lanes(junction))
    with pytest.raises(ValueError, match=r"'parallel1'.*its lanes: target, opposite\)$"):
        run_episode(PARALLEL["cut_in"], 0)
    with pytest.raises(ValidationError, match="change_x needs a vehicle on a parallel lane"):
        MainRoadVehicle(lane="target", t_merge=5.0, change_x=-40.0)
    with pytest.raises(ValidationError, match="pattern"):
        MainRoadVehicle(lane="parallel", t_merge=5.0)


def test_suite_adds_the_parallel_scenarios_only_with_a_parallel_lane():
    assert list(suite(0)) == list(suite()) == ["no_traffic", "before", "gap", "behind", "stop",
                                               "follow", "turn_off"]  # fmt: skip
    assert list(suite(2))[-2:] == ["beside", "cut_in"]
    assert {v.lane for s in PARALLEL.values() for v in s.vehicles} == {"parallel1"}


def test_a_change_starts_only_where_the_lanes_are_beside_each_other(junction):
    """A lane that joins the road at 45° and runs beside the target lane (3.5 m right) from
    x = −100 m on: a change asked for upstream starts at the join (its heading within 10° and
    its offset within 3.5 + 1 m there), one asked for downstream where asked; on the straight
    parallel1 where asked; never on a lane that stays 20 m away."""
    corner = np.array([-100.0, Y_PARALLEL])
    u = np.linspace(0.0, 1.0, 121)[:, None]  # (densely: the headings are the local ones)
    diagonal = corner + 60.0 * (u - 1.0) * np.array([1.0, 1.0])
    xy = np.vstack([diagonal, corner + (u[1:] * 250.0) * np.array([1.0, 0.0])])
    joining = _make_lane(ReferencePath.from_polyline(xy), 3.5, "parallel1")
    s_corner = 60.0 * np.sqrt(2.0)
    # (the polyline's heading turns within a sample or two of the corner)
    assert s_corner <= cv.beside_from(joining, junction.target_lane, 10.0) <= s_corner + 1.5
    assert cv.beside_from(joining, junction.target_lane, s_corner + 30.0) == pytest.approx(
        s_corner + 30.0, abs=cv.BESIDE_STEP
    )
    lane = junction.parallel_lanes[0]
    assert cv.beside_from(lane, junction.target_lane, 42.0) == pytest.approx(42.0)
    far = _make_lane(_straight_path(-200.0, 150.0, -21.75, 0.25), 3.5, "parallel1")
    assert np.isnan(cv.beside_from(far, junction.target_lane, 0.0))


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["cut_in"], "vehicle 0 is on lane 'parallel1', which this junction does not have"),
        (["beside", "--traffic", "sumo"], "does not have"),
    ],
)
def test_the_cli_refuses_a_lane_the_junction_does_not_have(argv, needle, capsys, tmp_path):
    """On the built-in junction (no parallel lane): exit code 2, one line, nothing run."""
    code, out, err = run(["simulate", *argv, "--out", str(tmp_path / "o")], capsys)
    assert_one_line_error(code, out, err)
    assert needle in err


def test_a_change_waits_for_room_on_the_target_lane(junction):
    """gap_accepted against hand-computed gaps (s0 = 2 m, T = 1.2 s, 4.5 m cars): a follower
    at 8 m/s needs a bumper gap of 2 + 9.6 = 11.6 m, a leader 2 + 1.2 v; a vehicle due on
    parallel1 beside a target-lane car does not start, and does once that car is 20 m ahead
    (gap 15.5 m ≥ 2 + 1.2 · 8 = 11.6 m)."""
    p = tr.IDMParams()
    one = (np.array([100.0]), np.array([8.0]), np.array([4.5]))
    # the follower 16.1 m behind, centre to centre: a bumper gap of 11.6 m, the edge
    assert cv.gap_accepted(116.11, 8.0, 4.5, *one, p)
    assert not cv.gap_accepted(116.09, 8.0, 4.5, *one, p)
    # leader ahead: the changer's own speed sets the need (v = 5 m/s: 2 + 6 = 8 m)
    assert cv.gap_accepted(100.0 - 12.51, 5.0, 4.5, *one, p)
    assert not cv.gap_accepted(100.0 - 12.49, 5.0, 4.5, *one, p)
    assert cv.gap_accepted(50.0, 8.0, 4.5, np.zeros(0), np.zeros(0), np.zeros(0), p)

    lanes = _lanes(junction)
    traffic = {n: tr.spawn(ln, [], [], junction.v_sl) for n, ln in lanes.items()}
    traffic["parallel1"] = tr.spawn(lanes["parallel1"], [100.0], [8.0], 8.0, ids=[7])
    traffic["target"] = tr.spawn(lanes["target"], [102.0], [8.0], 8.0, ids=[3])
    due = (cv.ChangeDue(7, "parallel1", 90.0, 4.0),)
    out, new, left = cv.start(traffic, due, lanes, 1.0)
    assert not new and left == due and out["parallel1"].ids.tolist() == [7]
    # the CAV beside it on the target lane holds it back as well
    traffic["target"] = tr.spawn(lanes["target"], [120.0], [8.0], 8.0, ids=[3])
    _, new, _ = cv.start(traffic, due, lanes, 1.0, ego=(101.0, 8.0, 4.8))
    assert not new
    out, new, left = cv.start(traffic, due, lanes, 1.0)
    assert [c.vid for c in new] == [7] and not left and out["parallel1"].n == 0
