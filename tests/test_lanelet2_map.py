"""Lanelet2 maps: the built-in junction written as a Lanelet2 map and read back; a yield T
junction built here with the lanelet2 API, checked against its hand geometry and driven in
closed loop; malformed files and routes (one-line errors, exit code 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

lanelet2 = pytest.importorskip("lanelet2")

from lanelet2.core import (  # noqa: E402
    AttributeMap,
    Lanelet,
    LaneletMap,
    LineString3d,
    Point3d,
    Polygon3d,
    RightOfWay,
    getId,
)
from lanelet2.io import Origin  # noqa: E402
from lanelet2.projection import LocalCartesianProjector  # noqa: E402

from cavplan.cli import main  # noqa: E402
from cavplan.maps.lanelet2 import MapError, load_lanelet2  # noqa: E402
from cavplan.maps.lanelet2_export import export_lanelet2  # noqa: E402
from cavplan.metrics.episode import episode_metrics  # noqa: E402
from cavplan.planning.planner import Planner  # noqa: E402
from cavplan.road.junction import load_builtin  # noqa: E402
from cavplan.sim.episode import run_episode  # noqa: E402
from cavplan.sim.scenario import BUILTIN, MainRoadVehicle  # noqa: E402
from junction_checks import assert_same_junction  # noqa: E402

ORIGIN = (49.0, 8.4)
BUILT_IN = load_builtin("occluded_yield_junction")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    path = tmp_path_factory.mktemp("maps") / "builtin.osm"
    ids = export_lanelet2(BUILT_IN, path, ORIGIN)
    return path, ids, load_lanelet2(path, ids["ego"], ids["main_east"], origin=ORIGIN)


def test_the_built_in_junction_survives_the_round_trip(exported):
    """Written as lanelets (boundaries, stop line, right_of_way, building) and read back, the
    junction has the same key positions, route, lanes, occluder, FOV and priority area."""
    _, _, j = exported
    assert_same_junction(j, BUILT_IN)


@pytest.mark.parametrize("name", ["gap", "stop"])
def test_closed_loop_on_the_lanelet2_map_yields_and_merges(exported, name):
    """The same episode on the loaded map as on the built-in one: no collision, merged, and in
    the stop scenario the CAV stands at the yield line first; t_PGA within 0.5 s. The map is
    read with its default origin (its first node), so its frame is shifted from the built-in
    one: nothing may depend on the built-in coordinates."""
    path, ids, _ = exported
    j = load_lanelet2(path, ids["ego"], ids["main_east"])
    shift = j.ego_route.point_at(np.array([j.s_exit]))[0]
    assert np.hypot(*shift) > 50.0  # the merge point is far from (0, −1.75) in this frame
    p_map, p_ref = Planner(j), Planner(BUILT_IN)
    m = episode_metrics(run_episode(BUILTIN[name], 0, p_map, record_frames=False), p_map)
    r = episode_metrics(run_episode(BUILTIN[name], 0, p_ref, record_frames=False), p_ref)
    assert m["outcome"] == "merged" and not m["collision"]
    assert m["t_pga"] == pytest.approx(r["t_pga"], abs=0.5)
    if name == "stop":
        assert m["stop_time"] > 1.0


R, APPROACH, W = 10.0, 50.0, 3.5  # turn radius, straight approach, lane width [m]


def _t_junction(path, stop_s: float | None = 60.0, speed: str = "50", yield_element: bool = True):
    """A yield T junction: a straight approach north along x = −R, a right quarter turn of
    radius R into the eastbound lane (centre y = −W/2) at the merge point (0, −W/2), the main
    road from x = −100 to 100, a building west of the approach; stop line at route s = stop_s.
    Returns the lanelet ids (approach, turn, main_east)."""
    cy = -W / 2 - R  # centre of the turn: (0, cy)

    def pt(x, y):
        return Point3d(getId(), float(x), float(y), 0.0)

    def ls(points, kind="line_thin"):
        return LineString3d(getId(), points, AttributeMap({"type": kind, "subtype": "solid"}))

    def ll(left, right):
        attrs = {"type": "lanelet", "subtype": "road", "speed_limit": speed}
        return Lanelet(getId(), left, right, AttributeMap(attrs))

    # left bound (west/outer side, radius R + W/2) and right bound (radius R − W/2)
    y0 = cy - APPROACH
    a_l0, a_r0 = pt(-R - W / 2, y0), pt(-R + W / 2, y0)
    a_l1, a_r1 = pt(-R - W / 2, cy), pt(-R + W / 2, cy)
    approach = ll(ls([a_l0, a_l1]), ls([a_r0, a_r1]))
    th = np.linspace(np.pi, np.pi / 2, 61)[1:-1]  # from west of the centre round to north
    m_l, m_r = pt(0.0, 0.0), pt(0.0, -W)  # the merge point's boundary points
    outer = [a_l1, *[pt((R + W / 2) * np.cos(t), cy + (R + W / 2) * np.sin(t)) for t in th], m_l]
    inner = [a_r1, *[pt((R - W / 2) * np.cos(t), cy + (R - W / 2) * np.sin(t)) for t in th], m_r]
    turn = ll(ls(outer), ls(inner))
    main_west = ll(ls([pt(-100.0, 0.0), m_l]), ls([pt(-100.0, -W), m_r]))
    main_east = ll(ls([m_l, pt(100.0, 0.0)]), ls([m_r, pt(100.0, -W)]))
    opposite = ll(ls([pt(100.0, 0.0), pt(-100.0, 0.0)]), ls([pt(100.0, W), pt(-100.0, W)]))
    if yield_element:
        t = ((stop_s or APPROACH) - APPROACH) / R  # angle turned at the stop line

        def at(r):  # noqa: E306
            return pt(-r * np.cos(t), cy + r * np.sin(t))

        stop = None if stop_s is None else ls([at(R + W / 2), at(R - W / 2)], kind="stop_line")
        attrs = AttributeMap({"type": "regulatory_element", "subtype": "right_of_way"})
        row = RightOfWay(getId(), attrs, [main_west, opposite], [turn], stop)
        for lanelet in (turn, main_west, opposite):
            lanelet.addRegulatoryElement(row)
    m = LaneletMap()  # after the regulatory element: adding a lanelet adds its elements
    for lanelet in (approach, turn, main_west, main_east, opposite):
        m.add(lanelet)
    house = [pt(-40, -30), pt(-15, -30), pt(-15, -8), pt(-40, -8)]
    m.add(Polygon3d(getId(), house, AttributeMap({"type": "building", "area": "yes"})))
    lanelet2.io.write(str(path), m, LocalCartesianProjector(Origin(*ORIGIN)))
    return approach.id, turn.id, main_east.id


def test_a_t_junction_built_here_matches_its_hand_geometry(tmp_path):
    """Route: approach → turn → eastbound. By hand: the merge point lies at s = 50 + πR/2, the
    yield line at s = 60 (the stop line), the PGA 10 m past the merge point; the eastbound
    lane starts 100 m west of the merge point; 50 km/h; the building is 25 m × 22 m."""
    path = tmp_path / "t.osm"
    first, _, last = _t_junction(path)
    j = load_lanelet2(path, first, last, origin=ORIGIN, approach=None)
    s_exit = APPROACH + np.pi * R / 2
    assert j.s_exit == pytest.approx(s_exit, abs=0.05)
    assert j.s_stop == pytest.approx(60.0, abs=0.05)
    assert j.s_pga == pytest.approx(j.s_exit + 10.0)
    assert j.target_offset == pytest.approx(100.0 - s_exit, abs=0.05)
    assert j.v_sl == pytest.approx(50 / 3.6)
    assert j.house.area == pytest.approx(25 * 22, rel=1e-6)
    assert j.params.turn_radius == pytest.approx(R, rel=0.05)
    assert j.s_curve_start == pytest.approx(APPROACH, abs=0.5)
    np.testing.assert_allclose(j.ego_route.point_at(np.array([j.s_exit]))[0], [0, -W / 2],
                               atol=0.02)  # fmt: skip
    # the planner builds its contexts on it: the merge context holds the yield line
    planner = Planner(j)
    merge = next(c for c in planner.contexts if c.kind == "merge")
    assert merge.s_start < planner.s_stop_ref < merge.s_end


def test_without_a_stop_line_the_yield_line_lies_1_m_before_the_priority_road(tmp_path):
    """No ref_line: by hand, the route's centre (−R cos θ, −W/2 − R + R sin θ) on the turn
    reaches the main road's edge y = −W where R sin θ = R − W/2, at s = 50 + Rθ; the yield
    line lies 1 m before it."""
    path = tmp_path / "nostop.osm"
    first, _, last = _t_junction(path, stop_s=None)
    j = load_lanelet2(path, first, last, origin=ORIGIN, approach=None)
    theta = np.arcsin((R - W / 2) / R)
    assert j.s_stop == pytest.approx(APPROACH + R * theta - 1.0, abs=0.05)


@pytest.mark.parametrize(("tag", "kmh"), [("50", 50.0), ("50 km/h", 50.0), ("30 mph", 48.28)])
def test_speed_limit_tags(tmp_path, tag, kmh):
    path = tmp_path / "v.osm"
    first, _, last = _t_junction(path, speed=tag)
    j = load_lanelet2(path, first, last, origin=ORIGIN, approach=None)
    assert j.v_sl * 3.6 == pytest.approx(kmh, abs=0.01)


def test_malformed_maps_and_routes_give_one_line_errors(tmp_path, exported):
    path, ids, _ = exported
    bad = tmp_path / "bad.osm"
    bad.write_text("not xml at all")
    empty = tmp_path / "empty.osm"
    empty.write_text('<?xml version="1.0"?><osm version="0.6"></osm>')
    no_yield = tmp_path / "noyield.osm"
    a, _, c = _t_junction(no_yield, yield_element=False)
    bad_speed = tmp_path / "speed.osm"
    a2, _, c2 = _t_junction(bad_speed, speed="fast")
    zero_speed = tmp_path / "zero.osm"
    a3, _, c3 = _t_junction(zero_speed, speed="0")
    cases = [
        (lambda: load_lanelet2(tmp_path / "missing.osm", 1, 2), "no such map file"),
        (lambda: load_lanelet2(bad, 1, 2), "not a valid OSM file"),
        (lambda: load_lanelet2(empty, 1, 2), "no node"),
        (lambda: load_lanelet2(path, 999999, ids["main_east"], ORIGIN), "no lanelet with id"),
        (lambda: load_lanelet2(path, ids["main_east"], ids["ego"], ORIGIN), "no route"),
        (lambda: load_lanelet2(path, ids["main_west"], ids["main_east"], ORIGIN), "no yield"),
        (lambda: load_lanelet2(no_yield, a, c, ORIGIN), "no yield"),
        (lambda: load_lanelet2(bad_speed, a2, c2, ORIGIN), "speed_limit"),
        (lambda: load_lanelet2(zero_speed, a3, c3, ORIGIN), "speed_limit"),
    ]
    for call, text in cases:
        with pytest.raises(MapError) as err:
            call()
        assert text in str(err.value) and "\n" not in str(err.value)


def _cli(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    return e.value.code, capsys.readouterr()


def test_cli_map_commands_and_simulate_on_a_map(tmp_path, capsys):
    osm = tmp_path / "b.osm"
    code, out = _cli(["map", "export", str(osm)], capsys)
    assert code == 0 and osm.is_file()
    route = out.out.split("--route")[1].split("--origin")[0].split()
    code, out = _cli(["map", "show", str(osm), "--route", *route, "--origin", "49.0,8.4"], capsys)
    assert code == 0 and "merge point 157.72 m" in " ".join(out.out.split())
    run = tmp_path / "run"
    code, out = _cli(["simulate", "gap", "--seeds", "1", "--workers", "1", "--animate", "none",
                      "--map", str(osm), "--route", *route, "--origin", "49.0,8.4",
                      "--out", str(run), "--json"], capsys)  # fmt: skip
    assert code == 0
    row = next(r for r in json.loads(out.out)["episodes"] if r["scenario"] == "gap")
    assert row["outcome"] == "merged" and not row["collision"]
    for argv, text in (
        (["simulate", "gap", "--map", str(osm)], "--map needs --route"),
        (["simulate", "gap", "--route", "1", "2"], "--route and --origin need --map"),
        (["simulate", "gap", "--map", str(osm), "--route", "1", "2"], "no lanelet with id"),
        (["simulate", "gap", "--map", str(osm), "--route", *route, "--origin", "x"], "LAT,LON"),
        (["map", "show", str(tmp_path / "nope.osm"), "--route", "1", "2"], "no such map file"),
    ):
        code, out = _cli(argv, capsys)
        assert code == 2 and text in out.err and out.err.count("\n") == 1, (argv, out.err)


@pytest.mark.parametrize("t_car", [11.0, 13.0])
def test_closed_loop_on_the_t_junction_yields_to_two_cars_then_merges(tmp_path, t_car):
    """On the T junction built here (30 km/h), two cars reach the merge point at t_car and
    t_car + 1.5 s, when the CAV alone would (it merges at about 12 s on an empty road): the
    CAV stands at the yield line, lets both pass, and merges behind them without a
    collision."""
    path = tmp_path / "t.osm"
    first, _, last = _t_junction(path, stop_s=57.0, speed="30")
    j = load_lanelet2(path, first, last, origin=ORIGIN, approach=None)
    planner = Planner(j)
    cars = (MainRoadVehicle(t_merge=t_car), MainRoadVehicle(t_merge=t_car + 1.5))
    scn = BUILTIN["no_traffic"].model_copy(update={"ego_s0": 5.0, "vehicles": cars})
    m = episode_metrics(run_episode(scn, 0, planner, record_frames=False), planner)
    assert m["outcome"] == "merged" and not m["collision"]
    assert m["t_merge"] > t_car + 1.5 + 2.0  # behind the second car
    assert m["stop_time"] > 0.5 and m["min_gap"] > 1.0
