"""SUMO co-simulation (``Scenario.traffic = "sumo"``): the network built from a junction, SUMO
driving the main road around the CAV, and the internal (IDM) path left as it was."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("libsumo")
pytest.importorskip("sumo")
sumolib = pytest.importorskip("sumolib")

from cavplan.planning.planner import Planner  # noqa: E402
from cavplan.road.junction import load_builtin  # noqa: E402
from cavplan.sim import sumo_traffic  # noqa: E402
from cavplan.sim.episode import run_episode  # noqa: E402
from cavplan.sim.scenario import BUILTIN, EGO_FREE_MERGE_TIME, MainRoadVehicle, Scenario  # noqa: E402
from cavplan.sim.sumo_net import MISSING, SumoMissing, build_net, merge_zone  # noqa: E402

J = load_builtin("occluded_yield_junction")
ON_LANE = 0.03  # [m] SUMO lane shapes lie this close to cavplan's centre lines


def _sumo(name: str, **kw) -> Scenario:
    return BUILTIN[name].model_copy(update={"traffic": "sumo", **kw})


def _t_pga(ep) -> float:
    return float(ep.t[np.argmax(ep.s >= J.s_pga)])


def _check_net(j, directory) -> sumolib.net.Net:
    """The converted network of ``j``: every SUMO lane on its cavplan centre line, the lane
    mapping consistent with the shapes, the minor road yielding at the priority node M."""
    net = build_net(j, directory)
    sn = sumolib.net.readNet(str(net.path), withInternal=True)
    centres = {"target": j.target_lane.centre, "opposite": j.opposite_lane.centre,
               "minor": j.ego_route}  # fmt: skip
    seen = set()
    for lid, m in net.lanes.items():
        lane = sn.getLane(lid)
        shape = np.array(lane.getShape())
        u = np.linspace(0.0, 1.0, 200)[:, None]
        pts = np.vstack([a + u * (b - a) for a, b in zip(shape[:-1], shape[1:], strict=True)])
        s, d = centres[m.cav_lane].to_frenet(pts)
        assert np.max(np.abs(d)) < ON_LANE, lid
        # lane positions map onto the arc lengths of the same points
        pos = np.linspace(0.0, lane.getLength(), 7)
        xy = np.array([sumolib.geomhelper.positionAtShapeOffset(shape, p) for p in pos])
        s_xy = centres[m.cav_lane].to_frenet(xy)[0]
        np.testing.assert_allclose([m.to_s(p) for p in pos], s_xy, atol=ON_LANE)
        seen.add(m.cav_lane)
    assert seen == {"target", "opposite", "minor"}
    node = sn.getNode("M")
    assert node.getType() == "priority"
    main_e = sn.getEdge("main_e")
    minor = sn.getEdge("minor").getConnections(main_e)[0]
    main = sn.getEdge("main_w").getConnections(main_e)[0]
    assert (minor.getState(), main.getState()) == ("m", "M")  # minor yields, main has priority
    assert node.forbids(main, minor) and not node.forbids(minor, main)  # the junction's logic
    # the junction spans the merge zone: from the first overlap of the ego lane to past x = 0
    s_in, s_out = merge_zone(j)
    s_merge = j.s_exit + j.target_offset
    assert s_in < s_merge < s_out
    # the target lane is covered without gaps: main_w, the straight internal lane, main_e
    target = sorted((m for m in net.lanes.values() if m.cav_lane == "target"), key=lambda m: m.s[0])
    for a, b in zip(target[:-1], target[1:], strict=True):
        assert b.s[0] == pytest.approx(a.s[-1], abs=ON_LANE)
    return sn


def test_the_network_of_the_built_in_junction(tmp_path):
    sn = _check_net(J, tmp_path / "a")
    assert sn.getEdge("main_w").getPriority() > sn.getEdge("minor").getPriority()
    s_in, _ = merge_zone(J)  # where the ego lane's west edge enters the target lane
    assert J.target_lane.centre.point_at([s_in])[0][0] == pytest.approx(-9.35, abs=0.05)
    # deterministic: a second conversion gives the same network (the header aside)
    build_net(J, tmp_path / "b")

    def body(p):
        text = (p / "cavplan.net.xml").read_text()
        return text[text.index("<location") :]

    assert body(tmp_path / "a") == body(tmp_path / "b")


def test_the_network_is_built_from_the_junction_object(tmp_path):
    other = load_builtin("occluded_yield_junction", lane_width=3.0, turn_radius=10.0,
                         main_road_west=150.0)  # fmt: skip
    sn = _check_net(other, tmp_path / "other")
    x0 = sn.getEdge("main_w").getLane(0).getShape()[0][0]
    assert x0 == pytest.approx(-150.0, abs=1e-3)


def test_the_network_and_an_episode_on_a_lanelet2_map(tmp_path):
    pytest.importorskip("lanelet2")
    from cavplan.maps.lanelet2 import load_lanelet2
    from cavplan.maps.lanelet2_export import export_lanelet2

    path = tmp_path / "builtin.osm"
    ids = export_lanelet2(J, path, (49.0, 8.4))
    j = load_lanelet2(path, ids["ego"], ids["main_east"])  # its own frame, shifted
    assert np.hypot(*j.ego_route.point_at([j.s_exit])[0]) > 50.0
    _check_net(j, tmp_path / "ll2")
    ep = run_episode(_sumo("gap", duration=35.0), 0, Planner(j), record_frames=False)
    assert ep.outcome == "merged" and not ep.collision
    assert ep.traffic_stats["sumo_collisions"] == []


@pytest.fixture(scope="module")
def gap_runs():
    return [run_episode(_sumo("gap", duration=35.0), 0) for _ in range(2)]


def _others(ep) -> list:
    return [(f.t, f.other_ids, f.others.tobytes()) for f in ep.frames]


def test_a_sumo_episode_is_deterministic_and_merges_without_collision(gap_runs):
    a, b = gap_runs
    np.testing.assert_array_equal(a.state, b.state)
    assert _others(a) == _others(b)
    for ep in gap_runs:
        assert ep.outcome == "merged" and not ep.collision
        assert ep.traffic_stats["sumo_collisions"] == []
        assert ep.traffic_stats["cav_unmapped"] == 0
    # SUMO drove both main-road vehicles, ids as the internal traffic names them
    assert {i for f in a.frames for i in f.other_ids} == {"target0", "target1"}


def test_merging_behind_with_sumo_and_another_seed():
    ep = run_episode(_sumo("behind", duration=35.0), 0, record_frames=False)
    assert ep.outcome == "merged" and not ep.collision
    assert ep.traffic_stats["sumo_collisions"] == []
    other = run_episode(_sumo("behind", duration=35.0), 1, record_frames=False)
    assert other.outcome == "merged" and not other.collision
    assert not np.array_equal(other.state[:100], ep.state[:100])  # another seed, other jitter


def test_sumo_vehicles_slow_down_behind_the_merged_cav():
    """A vehicle arrives 5 s after the CAV would pass x = 0: the CAV merges before it, and
    SUMO's driver (desired speed = its initial speed) brakes behind the CAV."""
    scn = Scenario(name="react", vehicles=(MainRoadVehicle(t_merge=EGO_FREE_MERGE_TIME + 5.0),),
                   jitter_t=0.0, duration=35.0, traffic="sumo")  # fmt: skip
    ep = run_episode(scn, 0)
    assert ep.outcome == "merged" and not ep.collision
    assert ep.traffic_stats["sumo_collisions"] == []
    rows = [(f.ego[0], f.others[0, 0], f.others[0, 3]) for f in ep.frames if f.others.shape[0]]
    x_ego, x_other, v = map(np.array, zip(*rows, strict=True))
    v_desired = v[0]
    behind = x_other < x_ego
    assert np.all(behind)  # the CAV stays ahead of it
    k = int(np.argmin(v))
    assert v[k] < v_desired - 0.8  # it slowed down behind the CAV
    assert x_ego[k] > -2.0  # once the CAV was merging into its lane


def test_the_idm_path_never_touches_sumo():
    """The built-in traffic (the default) runs without SUMO: the backend is never built or
    closed, and the episodes merge as before. (When the backend was added, the state arrays of
    these three episodes were checked to be bit-for-bit those of the code without it.)"""

    def refuse(*args, **kwargs):
        raise AssertionError("the IDM path touched SUMO")

    mp = pytest.MonkeyPatch()
    mp.setattr(sumo_traffic, "SumoTraffic", refuse)
    mp.setattr(sumo_traffic, "close_active", refuse)
    try:
        for name in ("gap", "behind", "turn_off"):
            assert BUILTIN[name].traffic == "idm"
            ep = run_episode(BUILTIN[name], 0, record_frames=False)
            assert ep.outcome == "merged" and not ep.collision, name
            assert ep.traffic_stats == {}
    finally:
        mp.undo()


def test_the_session_is_closed_when_an_episode_fails():
    import libsumo

    class Broken:  # a CAV stack (sim.cav.CavStack's members the loop uses) that fails
        wants_raw = False

        def step(self, *args):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        run_episode(_sumo("gap"), 0, cav=Broken())
    assert not libsumo.simulation.isLoaded()
    assert sumo_traffic._ACTIVE == []


def test_without_sumo_a_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "libsumo", None)
    with pytest.raises(SumoMissing) as err:
        run_episode(_sumo("gap"), 0)
    assert str(err.value) == MISSING
    assert "\n" not in MISSING


def test_sumo_needs_whole_millisecond_steps():
    with pytest.raises(ValueError, match="whole milliseconds"):
        run_episode(_sumo("gap", physics_dt=0.0125), 0)
    assert sumo_traffic._ACTIVE == []
