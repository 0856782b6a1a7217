"""``cavplan junctions`` and ``cavplan map show`` on public maps of tests/data/maps: the JSON
listing of every yield route (what to pass to --route, or why not), the picture, and one-line
errors with exit code 2 for bad files and routes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("lanelet2")

from cavplan.cli import main  # noqa: E402

DATA = Path(__file__).parent / "data" / "maps"
EXAMPLE = DATA / "lanelet2" / "mapping_example.osm"
TIER4 = DATA / "autoware" / "scenario_simulator_v2" / "intersection" / "lanelet2_map.osm"


def _run(capsys, *args) -> tuple[int, str, str]:
    try:
        main(list(args))
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_junctions_json_lists_every_yield_route(capsys):
    """Two maps: every yield route with from/to; the qualifying ones with the yield line, the
    merge point, the target lane's length and the speed limit; the others with a reason."""
    code, out, _ = _run(capsys, "junctions", str(EXAMPLE), str(TIER4), "--json")
    assert code == 0
    files = json.loads(out)
    assert [f["file"] for f in files] == [str(EXAMPLE), str(TIER4)]
    example = {(r["from"], r["to"]): r for r in files[0]["routes"]}
    ok = example[(45012, 45166)]
    assert ok["qualifies"] and ok["merge_lanelet"] == 45166 and len(ok["interior"]) == 4
    assert ok["target_lane_length"] >= 85.0 and ok["speed_limit_kmh"] == pytest.approx(30.0)
    assert ok["yield_line"]["s"] < ok["merge_point"]["s"]
    assert example[(45012, 45150)]["reason"] == "crossing"
    tier4 = {(r["from"], r["to"]): r for r in files[1]["routes"]}
    # its left turn bends with radius 3.85 m, tighter than the CAV's 5.09 m: refused, named
    refused = tier4[(577, 584)]
    assert not refused["qualifies"] and refused["reason"] == "geometry"
    assert "lanelet 577 at s = " in refused["message"]
    assert "minimum turning radius 5.09 m" in refused["message"]
    reasons = {r["reason"] for r in files[1]["routes"] if not r["qualifies"]}
    assert reasons == {"traffic light", "geometry"}


def test_junctions_table(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "220")  # (xdist's workers may say 80: rich then cuts cells)
    code, out, _ = _run(capsys, "junctions", str(EXAMPLE))
    words = " ".join(out.split())  # (the table's title wraps at the terminal's width)
    assert code == 0 and "2 of 6 yield routes qualify" in words
    assert "45012" in words and "45166" in words and "crossing" in words


def test_map_show_plots_what_cavplan_understood(capsys, tmp_path):
    png = tmp_path / "junction.png"
    code, out, _ = _run(capsys, "map", "show", str(EXAMPLE), "--route", "45012", "45166",
                        "--plot", str(png))  # fmt: skip
    assert code == 0, out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "4 junction-interior lanelet(s)" in out and "sight distance from the yield line" in out


@pytest.mark.parametrize(
    ("args", "text"),
    [
        (["junctions", "missing.osm"], "no such map file"),
        (["junctions", "."], "a directory"),
        (["map", "show", str(EXAMPLE), "--route", "45012", "45150"], "crosses lanelet"),
        (["map", "show", str(EXAMPLE), "--route", "1", "2"], "no lanelet with id 1"),
        (["junctions", str(EXAMPLE), "--coordinates", "utm"], "coordinates 'utm'"),
    ],
)
def test_bad_files_and_routes_are_one_line_errors(capsys, args, text):
    code, out, err = _run(capsys, *args)
    assert code == 2
    assert text in err and len(err.strip().splitlines()) == 1


def test_a_junction_the_planner_cannot_plan_ahead_for_is_refused(capsys, tmp_path):
    """Kashiwanoha's 34672 → 34696: 110 m from the yield line to the PGA on a 10 km/h road, 81 s
    from a stop: `junctions` says why ("horizon"), `simulate --map` refuses it in one line with
    exit code 2 before any episode runs."""
    kashiwa = DATA / "autoware" / "scenario_simulator_v2" / "kashiwanoha_map" / "lanelet2_map.osm"
    code, out, _ = _run(capsys, "junctions", str(kashiwa), "--json")
    rows = {(r["from"], r["to"]): r for r in json.loads(out)[0]["routes"]}
    assert code == 0 and rows[(34672, 34696)]["reason"] == "horizon"
    code, _, err = _run(capsys, "simulate", "no_traffic", "--seeds", "1", "--map", str(kashiwa),
                        "--route", "34672", "34696", "--out", str(tmp_path / "out"))  # fmt: skip
    assert code == 2 and "more than the 30 s the planner plans ahead" in err
    assert len([ln for ln in err.splitlines() if ln.startswith("error")]) == 1
    assert not (tmp_path / "out" / "summary.json").exists()
