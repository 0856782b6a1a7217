"""The real-junction benchmark (cavplan.bench.real, ``cavplan benchmark real``): which routes it
drives, a route that cannot be built reported with its reason, and one-line CLI errors. (The
closed-loop rows themselves are measured by the benchmark, not here.)"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("lanelet2")

from cavplan.bench.real import PACKAGE_MAPS, RouteTask, map_files, route_tasks, run_task  # noqa: E402
from cavplan.cli import main  # noqa: E402

DATA = Path(__file__).parent / "data" / "maps"


def test_the_tasks_are_every_qualifying_route_and_every_planning_problem():
    """Every qualifying route of a Lanelet2 map; every planning problem of a CommonRoad file,
    and each qualifying route of its road network that no problem covers."""
    files = map_files(DATA)
    tasks, failed = route_tasks(files)
    lanelet2 = {(Path(t.path).name, t.route) for t in tasks if t.kind == "lanelet2"}
    assert ("mapping_example.osm", (45012, 45166)) in lanelet2
    assert ("mapping_example.osm", (45098, 45156)) in lanelet2
    assert ("mapping_example.osm", (45012, 45150)) not in lanelet2  # a crossing
    moelln = {
        t.problem
        for t in tasks
        if t.path.endswith("derived/DEU_Moelln-4_4_T-1.xml") and t.problem is not None
    }
    assert moelln == {1, 3, 5, 6}
    # and the qualifying routes of its road network whose merge lanelet is no problem's goal
    # (51944 and 52801; the problems' goals are 51937, 51902, 52800, 52234)
    routes = {t.route for t in tasks if t.path.endswith("derived/DEU_Moelln-4_4_T-1.xml")}
    assert routes == {None, (51899, 55211), (55210, 52804)}
    assert not failed


def test_the_shipped_maps_are_found():
    names = {p.name for p in map_files(PACKAGE_MAPS)}
    assert {"mapping_example.osm", "tier4_intersection.osm", "DEU_Moelln-4_4_T-1.xml"} <= names


def test_a_route_that_cannot_be_built_is_a_row_with_its_reason():
    """Kashiwanoha's 34981 → 34690 qualifies as a route but its priority road bends tighter
    than half a lane: the row says so, and no episode runs."""
    path = DATA / "autoware" / "scenario_simulator_v2" / "kashiwanoha_map" / "lanelet2_map.osm"
    row = run_task(RouteTask(str(path), "lanelet2", (34981, 34690)), seeds=1)
    assert row["loaded"] is False and "bends with radius" in row["error"]
    assert "episodes" not in row


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["benchmark", "real", "--maps", "no/such/folder"], "not a folder"),
        (["benchmark", "real", "--scenarios", "nope"], "--scenarios: unknown nope"),
    ],
)
def test_bad_arguments_are_one_line_errors(capsys, args, text):
    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and text in err and len(err.strip().splitlines()) == 1
