"""Tests of the snapshot format: pose from lane s, the ego-form rule, range and key checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cavplan.planning.snapshot import (
    BUILTIN_SNAPSHOTS,
    SnapshotError,
    load_snapshot,
    parse_snapshot,
    resolve,
)
from cavplan.road.junction import build_junction


@pytest.fixture(scope="module")
def junction():
    return build_junction()


def snap(**fields):
    data = {"ego": {"s": 135.0, "v": 4.2}, "external": {"connected": True}}
    data.update(fields)
    return parse_snapshot(data, "t.yaml")


@pytest.mark.parametrize("s", [0.0, 60.0, 135.0, 149.2732921, 152.3, 157.72, 200.0, 307.7])
def test_ego_pose_from_s_projects_back(junction, s: float) -> None:
    """The map pose computed from ego s projects back onto the ego route at the same s, with
    zero lateral offset and the route's heading."""
    inp = snap(ego={"s": s, "v": 3.0}).to_planning_input(junction)
    s_back, d = junction.ego_route.to_frenet(np.array([[inp.ego.x, inp.ego.y]]))
    assert s_back[0] == pytest.approx(s, abs=1e-6)
    assert d[0] == pytest.approx(0.0, abs=1e-6)
    assert inp.ego.yaw == pytest.approx(float(junction.ego_route.heading_at(s)[0]))


@pytest.mark.parametrize("lane", ["target", "opposite", "ego"])
def test_object_pose_from_lane_s_projects_back(junction, lane: str) -> None:
    """An object given by lane s lies on that lane's centre at the same s, heading along it."""
    obj = {"id": "o", "source": "external", "lane": lane, "s": 123.4, "v": 5.0}
    inp = snap(objects=[obj]).to_planning_input(junction)
    o = inp.objects[0]
    centre = {
        "target": junction.target_lane.centre,
        "opposite": junction.opposite_lane.centre,
        "ego": junction.ego_route,
    }[lane]
    s_back, d = centre.to_frenet(np.array([[o.x, o.y]]))
    assert s_back[0] == pytest.approx(123.4, abs=1e-6)
    assert d[0] == pytest.approx(0.0, abs=1e-6)
    assert o.yaw == pytest.approx(float(centre.heading_at(123.4)[0]))
    assert o.timestamp == 0.0  # defaults to t_now


def test_target_lane_offset_matches_merge_point(junction) -> None:
    """Target-lane s = 200 m is the merge point s_exit of the ego route (same map point)."""
    inp = snap(
        ego={"s": junction.s_exit, "v": 1.0},
        objects=[{"id": "o", "source": "ego", "lane": "target", "s": 200.0, "v": 0.0}],
    ).to_planning_input(junction)
    assert inp.objects[0].x == pytest.approx(inp.ego.x, abs=1e-6)
    assert inp.objects[0].y == pytest.approx(inp.ego.y, abs=1e-6)


def test_ego_pose_form_accepted(junction) -> None:
    """A full map pose (x, y, yaw) without s is a valid ego form and is passed through."""
    inp = snap(ego={"x": 1.0, "y": -1.75, "yaw": 0.0, "v": 2.0, "a": 0.5}).to_planning_input(
        junction
    )
    assert (inp.ego.x, inp.ego.y, inp.ego.yaw, inp.ego.v, inp.ego.a) == (1.0, -1.75, 0.0, 2.0, 0.5)


@pytest.mark.parametrize(
    "ego",
    [
        {"s": 135.0, "x": 1.0, "y": 2.0, "yaw": 0.0, "v": 1.0},  # both forms
        {"s": 135.0, "yaw": 0.0, "v": 1.0},  # s plus part of a pose
        {"x": 1.0, "y": 2.0, "v": 1.0},  # incomplete pose
        {"v": 1.0},  # neither
    ],
)
def test_exactly_one_ego_form(ego: dict) -> None:
    """The ego is given by s or by a full pose x, y, yaw — exactly one of the two."""
    with pytest.raises(SnapshotError, match=r"^t\.yaml: ego: give either s"):
        snap(ego=ego)


def test_object_forms() -> None:
    """An object needs lane with s, or a full pose, not both and not s without lane."""
    base = {"id": "o", "source": "ego", "v": 1.0}
    for bad in (
        {"s": 10.0},
        {"lane": "target"},
        {"lane": "target", "s": 10.0, "x": 0.0, "y": 0.0, "yaw": 0.0},
    ):
        with pytest.raises(SnapshotError, match=r"objects\.0"):
            snap(objects=[{**base, **bad}])


@pytest.mark.parametrize("s", [-0.1, 350.01, 1e6])
def test_object_lane_s_out_of_range(s: float) -> None:
    """An object's lane s outside [0, lane length] is rejected with its field path."""
    obj = {"id": "o", "source": "external", "lane": "target", "s": s, "v": 5.0}
    with pytest.raises(SnapshotError, match=r"^t\.yaml: objects\.0\.s: .* outside the 'target'"):
        snap(objects=[obj])


@pytest.mark.parametrize("s", [-1.0, 307.8])
def test_ego_s_out_of_range(s: float) -> None:
    """An ego s outside the ego route is rejected with its field path."""
    with pytest.raises(SnapshotError, match=r"^t\.yaml: ego\.s: .* outside the 'ego'"):
        snap(ego={"s": s, "v": 1.0})


@pytest.mark.parametrize(
    ("fields", "loc"),
    [
        ({"p_rel": 1.5}, "p_rel"),
        ({"p_rel": float("nan")}, "p_rel"),
        ({"t_now": float("inf")}, "t_now"),
        ({"ego": {"s": 1.0, "v": -0.1}}, "ego.v"),
        (
            {"objects": [{"id": "o", "source": "radar", "lane": "ego", "s": 1.0, "v": 1}]},
            "objects.0.source",
        ),
        (
            {
                "objects": [
                    {"id": "o", "source": "ego", "lane": "ego", "s": 1.0, "v": 1, "sigma_v": -1}
                ]
            },
            "objects.0.sigma_v",
        ),
        ({"external": {"connected": False, "timestamp": 0.0}}, "external"),
        ({"ego": {"s": "135", "v": 1.0}}, "ego.s"),
        ({"config": {"risk": {"p_risk_max": 2.0}}}, "config.risk.p_risk_max"),
    ],
)
def test_field_errors_name_the_field(fields: dict, loc: str) -> None:
    """Invalid values give a one-line SnapshotError 'FILE: FIELD.PATH: message'."""
    with pytest.raises(SnapshotError) as exc:
        snap(**fields)
    msg = str(exc.value)
    assert msg.startswith(f"t.yaml: {loc}: ")
    assert "\n" not in msg


def test_duplicate_object_ids_rejected() -> None:
    """Two objects with the same id are rejected."""
    obj = {"id": "o", "source": "external", "lane": "target", "s": 10.0, "v": 5.0}
    with pytest.raises(SnapshotError, match="duplicate object id 'o'"):
        snap(objects=[obj, {**obj, "s": 20.0}])


def test_external_timestamp_defaults(junction) -> None:
    """external.timestamp defaults to t_now; connected: false gives no external timestamp."""
    assert snap(t_now=3.0).to_planning_input(junction).external_timestamp == 3.0
    off = snap(external={"connected": False}).to_planning_input(junction)
    assert off.external_timestamp is None


def test_prediction_is_converted(junction) -> None:
    """A prediction becomes a LanePrediction on the object's lane; bad ones are rejected."""
    pred = {"t": [0.0, 1.0, 2.0], "mu": [100.0, 108.0, 116.0], "sigma": [0.5, 0.7, 0.9]}
    obj = {"id": "o", "source": "external", "lane": "target", "s": 100.0, "v": 8.0}
    inp = snap(objects=[{**obj, "prediction": pred}]).to_planning_input(junction)
    p = inp.objects[0].prediction
    assert p.lane == "target" and np.allclose(p.mu, pred["mu"])
    assert inp.objects[0].is_finite()
    with pytest.raises(SnapshotError, match=r"objects\.0\.prediction: t must be strictly"):
        snap(objects=[{**obj, "prediction": {**pred, "t": [0.0, 1.0, 1.0]}}])


def test_json_and_yaml_equivalent(tmp_path: Path) -> None:
    """The same content as .json and as .yml loads to the same snapshot."""
    data = {"name": "x", "ego": {"s": 135.0, "v": 4.2}, "p_rel": 0.9}
    (tmp_path / "a.json").write_text(json.dumps(data))
    (tmp_path / "a.yml").write_text("name: x\nego: {s: 135.0, v: 4.2}\np_rel: 0.9\n")
    a, b = load_snapshot(tmp_path / "a.json"), load_snapshot(tmp_path / "a.yml")
    assert a.model_dump() == b.model_dump()
    assert a.source.endswith("a.json") and b.source.endswith("a.yml")


def test_shipped_snapshots_load_and_resolve() -> None:
    """Every shipped snapshot loads; builtin:NAME resolves to it; unknown names list the known."""
    assert BUILTIN_SNAPSHOTS
    for name, path in BUILTIN_SNAPSHOTS.items():
        assert resolve(f"builtin:{name}") == path
        assert load_snapshot(path).name == name
    with pytest.raises(SnapshotError, match="known: .*merge_empty"):
        resolve("builtin:nope")
    assert resolve("some/file.yaml") == Path("some/file.yaml")


@pytest.mark.parametrize(
    "name,text,needle",
    [
        ("alias.yaml", "a: &a [*a]\n", "nested too deep"),  # a recursive alias
        ("deep.yaml", "x: " + "[" * 5000 + "]" * 5000 + "\n", "nested too deep"),
        ("deep.json", '{"x": ' + "[" * 100_000 + "]" * 100_000 + "}", "nested too deep"),
        ("long.yaml", "ego: {s: " + "9" * 5000 + ", v: 4}\n", "invalid YAML"),
    ],
)
def test_files_the_parsers_cannot_take_are_snapshot_errors(tmp_path, name, text, needle):
    """What the YAML/JSON parsers raise on them (RecursionError, ValueError) becomes one
    SnapshotError naming the file, for any caller of load_snapshot."""
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(SnapshotError, match=needle) as e:
        load_snapshot(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)
