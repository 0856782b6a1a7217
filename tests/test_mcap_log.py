"""MCAP logs of a closed-loop episode (cavplan.viz.mcap_log) and the occlusion geometry they draw
(cavplan.viz.occlusion). One short episode (the gap scenario, 25 s) for the whole file."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import os
import sys

import numpy as np
import pytest
from shapely.geometry import MultiPolygon, Point, Polygon, box

from cavplan.config import PlannerConfig
from cavplan.road.junction import load_builtin
from cavplan.road.path import wrap_angle
from cavplan.road.visibility import visible
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import BUILTIN
from cavplan.sim.sensing import EgoPerceptionParams
from cavplan.viz import mcap_log as ml
from cavplan.viz.occlusion import occlusion_shadow, sensor_fov, triangulate


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ImportError:  # a parent package is missing
        return False


_VIZ = all(_installed(m) for m in ("foxglove", "mcap", "google.protobuf"))
viz = pytest.mark.skipif(not _VIZ, reason="needs the 'viz' extra (foxglove-sdk, mcap, protobuf)")
PER_CYCLE = [t for t in ml.TOPICS if t not in ml.STATIC_TOPICS]


@pytest.fixture(scope="module")
def junction():
    return load_builtin("occluded_yield_junction")


@pytest.fixture(scope="module")
def episode():
    return run_episode(BUILTIN["gap"].model_copy(update={"duration": 25.0}), 0)


@pytest.fixture(scope="module")
def log(episode, junction, tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "gap.mcap"
    summary = ml.write_episode_mcap(episode, junction, path, PlannerConfig())
    return path, summary


def _messages(log, topic):
    return ml.read_mcap_messages(log[0], topic)


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def _tri_area(points) -> float:
    p = np.array([[q.x, q.y] for q in points]).reshape(-1, 3, 2)
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return float(0.5 * np.sum(np.abs(cross)))


# ------------------------------------------------------------------------------ the log


@viz
def test_log_reads_back_with_the_expected_topics_and_counts(episode, log):
    path, summary = log
    n = len(episode.frames)
    assert n > 100 and len(episode.plans) == n
    counts = ml.read_mcap_summary(path)
    assert set(counts) == set(ml.TOPICS)
    assert counts == {t: (1 if t in ml.STATIC_TOPICS else n) for t in ml.TOPICS}
    assert {t: c["messages"] for t, c in summary["channels"].items()} == counts
    assert summary["frames"] == n and summary["t_end"] == pytest.approx(episode.frames[-1].t)


@viz
def test_log_times_are_the_frame_times_in_ns_and_strictly_increasing(episode, log):
    expected = [round(f.t * 1e9) for f in episode.frames]
    assert expected[0] == 0
    for topic in PER_CYCLE:
        times = [ns for ns, _ in _messages(log, topic)]
        assert times == expected, topic
        assert np.all(np.diff(times) > 0), topic
    for topic in ml.STATIC_TOPICS:
        assert [ns for ns, _ in _messages(log, topic)] == [0]


@viz
def test_scene_cubes_are_the_frame_poses(episode, log):
    cfg = PlannerConfig()
    msgs = _messages(log, "/scene")
    for (ns, msg), f in zip(msgs, episode.frames, strict=True):
        ents = {e.id: e for e in msg.entities}
        assert set(ents) == {"cav", *f.other_ids}
        assert [d.type for d in msg.deletions] == [1]  # ALL: vanished vehicles do not linger
        assert msg.deletions[0].timestamp.seconds * 10**9 + msg.deletions[0].timestamp.nanos == ns
        cube = ents["cav"].cubes[0]
        assert (cube.pose.position.x, cube.pose.position.y) == pytest.approx(f.ego[:2], abs=1e-9)
        assert float(wrap_angle(_yaw(cube.pose.orientation) - f.ego[2])) == pytest.approx(
            0.0, abs=1e-9
        )
        assert (cube.size.x, cube.size.y) == (cfg.vehicle.length, cfg.vehicle.width)
        for vid, row in zip(f.other_ids, f.others, strict=True):
            c = ents[vid].cubes[0]
            got = (c.pose.position.x, c.pose.position.y, c.size.x, c.size.y)
            assert got == pytest.approx((row[0], row[1], row[4], row[5]), abs=1e-9)
    for (_, tf), f in zip(_messages(log, "/tf"), episode.frames, strict=True):
        assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "cav")
        assert (tf.translation.x, tf.translation.y) == pytest.approx(f.ego[:2], abs=1e-9)
        assert float(wrap_angle(_yaw(tf.rotation) - f.ego[2])) == pytest.approx(0.0, abs=1e-9)


@viz
def test_candidates_are_algorithm_1s_of_the_cycle_on_the_route(episode, junction, log):
    """Per cycle one line per candidate the planner evaluated in Algorithm 1's pass, each on
    the route at the candidate's s every 0.5 s, counted by status in the metadata; the chosen
    plan's profile is among the feasible ones when the cycle did not relax anything."""
    msgs = _messages(log, "/candidates")
    assert len(msgs) == len(episode.frames)
    some = 0
    for (_, upd), f, p in zip(msgs, episode.frames, episode.plans, strict=True):
        ent = upd.entities[0]
        assert len(ent.lines) == len(p.candidates_status) == p.candidates_s.shape[0]
        assert f.candidates_status == p.candidates_status
        counts = {kv.key: int(kv.value) for kv in ent.metadata}
        assert sum(counts.values()) == len(p.candidates_status)
        for line, s in zip(ent.lines, p.candidates_s, strict=True):
            xy = junction.ego_route.point_at(s)
            assert np.allclose([(q.x, q.y) for q in line.points], xy, atol=1e-9)
        if p.feasible and not (p.jerk_relaxed or p.risk_relaxed) and p.behavior != "fail_safe":
            ok = [s for s, st in zip(p.candidates_s, p.candidates_status, strict=True)
                  if st == "feasible"]  # fmt: skip
            chosen = p.plan_s[:: p.plan_s.size // (p.candidates_s.shape[1] - 1) or 1]
            assert any(np.allclose(s, chosen[: s.size]) for s in ok), p.t
            some += 1
    assert some > 100


@viz
def test_objects_plan_and_decision_are_the_cycle_records(episode, log):
    ego, ext = _messages(log, "/objects/ego"), _messages(log, "/objects/ext")
    plan, profile = _messages(log, "/plan"), _messages(log, "/plan/profile")
    decision = _messages(log, "/decision")
    grid_n = round(PlannerConfig().sampling.T_pred / PlannerConfig().sampling.dt) + 1
    seen_ext = 0
    for k, (f, p) in enumerate(zip(episode.frames, episode.plans, strict=True)):
        for msgs, xy in ((ego, f.ego_objects), (ext, f.ext_objects)):
            got = [(s.pose.position.x, s.pose.position.y) for s in msgs[k][1].entities[0].spheres]
            assert np.allclose(np.reshape(got, (-1, 2)), np.reshape(xy, (-1, 2)))
        seen_ext += len(f.ext_objects)
        line = plan[k][1].entities[0].lines[0]
        assert np.allclose([(q.x, q.y) for q in line.points], f.plan_xy)
        prof = profile[k][1]
        assert prof["s"] == pytest.approx(list(p.plan_s)) and prof["v"] == pytest.approx(
            list(p.plan_v)
        )
        assert len(prof["t_rel"]) == grid_n == len(p.plan_s)
        dec = decision[k][1]
        assert (dec["behavior"], dec["feasible"], dec["context"]) == (
            p.behavior, p.feasible, p.context
        )  # fmt: skip
        assert dec["p_risk"] == pytest.approx(p.p_risk) and dec["p_rel"] == pytest.approx(p.p_rel)
        assert dec["t"] == pytest.approx(f.t)
    assert seen_ext > 0  # the gap scenario's L_ext is not empty: the comparison did something


@viz
def test_occlusion_layer_is_the_shadow_and_hides_exactly_what_the_sensor_cannot_see(
    episode, junction, log
):
    sensor = EgoPerceptionParams().sensor
    msgs = _messages(log, "/occlusion")
    areas = []
    for (_, msg), f in zip(msgs, episode.frames, strict=True):
        fov = sensor_fov(f.ego[:2], f.ego[2], sensor.max_range, sensor.fov_half_angle)
        shadow = occlusion_shadow(f.ego[:2], junction.house, fov)
        tris = msg.entities[0].triangles
        got = _tri_area(tris[0].points) if tris else 0.0
        assert got == pytest.approx(shadow.area, rel=1e-9, abs=1e-6)
        areas.append(shadow.area)
    assert max(areas) > 100.0  # the house does cast a shadow during the approach
    # cross-check with the line-of-sight test at the cycle with the largest shadow
    f = episode.frames[int(np.argmax(areas))]
    fov = sensor_fov(f.ego[:2], f.ego[2], sensor.max_range)
    shadow = occlusion_shadow(f.ego[:2], junction.house, fov)
    g = np.stack(np.meshgrid(np.arange(-120, 60, 2.5), np.arange(-90, 30, 2.5)), -1).reshape(-1, 2)
    g = g + 0.123  # off the grid of vertices
    inner = fov.buffer(-0.5)
    pts = [p for p in g if inner.contains(Point(p)) and junction.house.distance(Point(p)) > 0.5]
    pts = np.array([p for p in pts if shadow.boundary.distance(Point(p)) > 0.05])
    vis = visible(f.ego[:2], pts, [junction.house], sensor.max_range)
    in_shadow = np.array([shadow.contains(Point(p)) for p in pts])
    assert in_shadow.sum() > 20 and (~in_shadow).sum() > 20
    assert np.array_equal(vis, ~in_shadow)


@viz
def test_static_layers_list_the_lanes_and_every_building(episode, junction, log, tmp_path):
    (_, lanes), (_, houses) = _messages(log, "/lanes")[0], _messages(log, "/buildings")[0]
    assert {e.id for e in lanes.entities} == {"ego", "target", "opposite"}
    assert [e.id for e in houses.entities] == ["building0"]
    assert _tri_area(houses.entities[0].triangles[0].points) == pytest.approx(junction.house.area)
    # a loaded map can have several buildings (their union: a MultiPolygon) or none
    two = MultiPolygon([junction.house, box(-70.0, -30.0, -60.0, -20.0)])
    short = dataclasses.replace(episode, frames=episode.frames[:3], plans=episode.plans[:3])
    for house, n in ((two, 2), (Polygon(), 0)):
        path = tmp_path / f"houses{n}.mcap"
        ml.write_episode_mcap(short, dataclasses.replace(junction, house=house), path)
        (_, msg), *_ = ml.read_mcap_messages(path, "/buildings")
        assert len(msg.entities) == n
        if n == 0:
            assert all(
                not m.entities[0].triangles for _, m in ml.read_mcap_messages(path, "/occlusion")
            )


# ------------------------------------------------------------------------------ occlusion geometry


def test_shadow_of_a_square_behind_a_point_viewer_is_the_hand_computed_wedge():
    # square x ∈ [2, 4], |y| ≤ 1 seen from the origin: hidden is the wedge |y| ≤ x/2 from x = 2
    # to the FOV's edge x = 10, without the square: ∫_2^10 x dx − 4 = 48 − 4 = 44 m²
    fov = box(-10.0, -10.0, 10.0, 10.0)
    square = box(2.0, -1.0, 4.0, 1.0)
    shadow = occlusion_shadow((0.0, 0.0), square, fov)
    assert shadow.area == pytest.approx(44.0, abs=1e-9)
    wedge = Polygon([(2, 1), (10, 5), (10, -5), (2, -1)]).difference(square)
    assert shadow.symmetric_difference(wedge).area == pytest.approx(0.0, abs=1e-9)
    assert shadow.contains(Point(6.0, 0.0))  # behind the square
    assert shadow.contains(Point(9.0, 4.0))  # behind it, near the wedge's edge (4 < 4.5)
    assert not shadow.contains(Point(6.0, 4.0))  # beside the wedge (4 > 3)
    assert not shadow.contains(Point(-6.0, 0.0))  # in front of the viewer
    assert not shadow.contains(Point(3.0, 0.0))  # inside the building: drawn as the building
    # two buildings (a MultiPolygon), mirrored: twice the area
    mirrored = MultiPolygon([square, box(-4.0, -1.0, -2.0, 1.0)])
    assert occlusion_shadow((0.0, 0.0), mirrored, fov).area == pytest.approx(88.0, abs=1e-9)
    assert occlusion_shadow((0.0, 0.0), Polygon(), fov).is_empty
    assert occlusion_shadow((0.0, 0.0), [], fov).is_empty
    # a viewer inside the building sees nothing: the whole fov less the building
    assert occlusion_shadow((3.0, 0.0), square, fov).area == pytest.approx(400.0 - 4.0)


def test_shadow_is_clipped_to_the_field_of_view():
    square = box(2.0, -1.0, 4.0, 1.0)
    fov = sensor_fov((0.0, 0.0), 0.0, 10.0)  # the 10 m disc
    shadow = occlusion_shadow((0.0, 0.0), square, fov)
    assert fov.buffer(1e-9).contains(shadow)
    # the wedge's half angle atan(1/2) in the disc, less what lies before x = 2, less the square
    half = math.atan(0.5)
    expected = half * 100.0 - 2.0 - 4.0
    assert shadow.area == pytest.approx(expected, rel=2e-3)  # the disc is a 128-gon
    assert not shadow.contains(Point(10.5, 0.0))


def test_sensor_fov_disc_and_sector():
    disc = sensor_fov((1.0, 2.0), 0.3, 80.0)
    assert disc.area == pytest.approx(math.pi * 80.0**2, rel=1e-3)
    assert disc.contains(Point(1.0 - 79.0, 2.0)) and not disc.contains(Point(82.0, 2.0))
    sector = sensor_fov((0.0, 0.0), math.pi / 2, 10.0, math.radians(20.0))
    assert sector.area == pytest.approx(math.radians(20.0) * 100.0, rel=1e-3)
    assert sector.contains(Point(0.0, 9.0)) and not sector.contains(Point(0.0, -1.0))
    assert not sector.contains(Point(9.0 * math.cos(1.1), 9.0 * math.sin(1.1)))  # 27° off
    with pytest.raises(ValueError):
        sensor_fov((0.0, 0.0), 0.0, 0.0)


def test_triangulation_tiles_a_polygon_with_a_hole():
    ring = box(0.0, 0.0, 10.0, 10.0).difference(box(4.0, 4.0, 6.0, 6.0))
    tri = triangulate(ring)
    u, w = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    assert 0.5 * np.sum(np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])) == pytest.approx(96.0)
    assert triangulate(Polygon()).shape == (0, 3, 2)


# ------------------------------------------------------------------------------ errors


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert msg and "\n" not in msg
    return msg


@pytest.mark.parametrize("kind", ["no_dir", "is_dir", "parent_is_file"])
def test_bad_paths_raise_a_one_line_log_error(episode, junction, tmp_path, kind):
    (tmp_path / "file.txt").write_text("x")
    path = {
        "no_dir": tmp_path / "missing" / "run.mcap",
        "is_dir": tmp_path,
        "parent_is_file": tmp_path / "file.txt" / "run.mcap",
    }[kind]
    with pytest.raises(ml.LogError) as exc:
        ml.write_episode_mcap(episode, junction, path)
    assert "cannot write the MCAP log" in _one_line(exc)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_episode_without_frames_says_to_record_them(episode, junction, tmp_path):
    with pytest.raises(ml.LogError) as exc:
        ml.write_episode_mcap(dataclasses.replace(episode, frames=[]), junction, tmp_path / "a")
    assert "record_frames=True" in _one_line(exc)
    assert not list(tmp_path.iterdir())


def test_missing_extra_is_a_one_line_error(episode, junction, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)
    with pytest.raises(ml.LogError) as exc:
        ml.write_episode_mcap(episode, junction, tmp_path / "run.mcap")
    assert _one_line(exc) == "MCAP logs need the 'viz' extra: pip install 'cavplan[viz]'"
    monkeypatch.setitem(sys.modules, "mcap.reader", None)
    with pytest.raises(ml.LogError, match="'viz' extra"):
        ml.read_mcap_summary(tmp_path / "any.mcap")
    assert not list(tmp_path.iterdir())


@viz
def test_failed_write_leaves_no_partial_file_and_keeps_the_old_log(
    episode, junction, tmp_path, monkeypatch
):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"old")

    def boom(*args, **kwargs):
        raise RuntimeError("geometry exploded\nsecond line")

    monkeypatch.setattr(ml, "occlusion_shadow", boom)
    with pytest.raises(ml.LogError) as exc:
        ml.write_episode_mcap(episode, junction, path)
    assert _one_line(exc).endswith("geometry exploded")
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"] and path.read_bytes() == b"old"


@viz
def test_reading_a_file_that_is_not_mcap_is_a_log_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(ml.LogError):
        ml.read_mcap_summary(bad)
    with pytest.raises(ml.LogError):
        ml.read_mcap_summary(tmp_path / "none.mcap")


@viz
def test_the_run_metadata_is_the_logs_metadata_record(episode, junction, tmp_path):
    """A log written with the run's metadata carries it, as text, in one metadata record
    named cavplan.run."""
    from mcap.reader import make_reader

    from cavplan.studies.metadata import as_strings, run_metadata

    meta = as_strings(run_metadata([0], argv=["cavplan", "simulate", "gap", "--log", "x.mcap"]))
    path = tmp_path / "m.mcap"
    ml.write_episode_mcap(episode, junction, path, PlannerConfig(), metadata=meta)
    with path.open("rb") as f:
        records = list(make_reader(f).iter_metadata())
    assert [r.name for r in records] == ["cavplan.run"]
    got = dict(records[0].metadata)
    assert got == meta and got["command"] == "cavplan simulate gap --log x.mcap"
    assert got["seeds"] == "[0]" and got["machine.cpus"] == str(os.cpu_count())


def test_the_foxglove_layout_shows_the_logs_topics():
    """The shipped layout (written beside a log by `simulate --log`) is JSON whose 3D panel
    shows every scene topic of the log, and whose plots and message panel read topics and
    fields the log has."""
    layout = json.loads(ml.LAYOUT.read_text())
    panels = layout["configById"]
    scene = {t for t, s in ml.TOPICS.items() if s == ml.SCENE}
    assert set(panels["3D!cavplan"]["topics"]) == scene
    for key, cfg in panels.items():
        for path in [p["value"] for p in cfg.get("paths", [])] + [cfg.get("topicPath", "")]:
            if path:
                topic, _, field = path.partition(".")
                assert topic in ml.TOPICS, key
                assert not field or field in ml._DECISION_FIELDS, path
    assert ml.layout_path("/a/run.mcap").name == "run.layout.json"
