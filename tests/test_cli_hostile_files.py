"""Hostile files (issue 26, section 2): every file a command reads, made to hurt — an alias
bomb, deep nesting, huge integers, binary junk, an empty file, a directory, a FIFO, a
character device, wrong types, an OSM way with a missing node, duplicate ids, NaN
coordinates, an XML entity bomb, a one-state solution, a malformed middle line of
results.jsonl — gives one ``error:`` line on stderr and exit code 2: no traceback, no hang, no
death by a signal, no episode run, and quickly.

Cases marked ``proc`` run ``cavplan`` in a subprocess (the hang and segfault cases, where only
a real process shows the failure, and a FIFO per command); the others run ``main`` in this
process (about 0.1 s each instead of 2 s of interpreter and import start-up). A FIFO read in
this process is guarded: a thread opens its write end after a few seconds, so a reader that
blocked gets EOF and the case fails on its message instead of hanging the test run.

Time: a subprocess reports the CPU time of ``main()`` alone (start-up excluded) and must stay
below CPU_BOUND_S (the issue's 2 s; CPU time, so a busy machine does not make it flaky, and a
CPU-bound hang such as the alias bomb shows), its wall time below WALL_BOUND_S (interpreter
and imports included: about 2 s here, a hang guard; the subprocess timeout ends a hang). An
in-process case must end within WALL_BOUND_S wall time (lazy imports of lanelet2 or commonroad
included).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from test_campaign_report import _row
from test_cli import assert_one_line_error, run

CPU_BOUND_S = 2.0  # CPU seconds of main() in the subprocess (the "within 2 s")
# wall seconds, interpreter start-up and lazy imports included: a guard against hangs only
# (the lazy import of the CommonRoad checker alone took 8.8 s on a loaded 2-core machine);
# CPU_BOUND_S is the measure, and a blocked FIFO read is released after 4 s (wrong message)
WALL_BOUND_S = 30.0
TIMEOUT_S = 40.0  # a subprocess still running then has hung
needs_fifo = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")

# main() in a child, its CPU time written to argv[1] at exit (none if it dies by a signal)
CHILD = """import atexit, sys, time
from cavplan.cli import main
t0 = time.process_time()
atexit.register(lambda: open(sys.argv[1], "w").write(str(time.process_time() - t0)))
main(sys.argv[2:])
"""


# ---------------------------------------------------------------------------- runners


def run_child(argv: list[str], tmp_path: Path) -> tuple[int, str, str, float, float | None]:
    """(exit code, stdout, stderr, wall time [s], CPU time of main() [s] or None)."""
    cpu_file = tmp_path / "cpu.txt"
    env = {**os.environ, "COLUMNS": "160"}
    env.pop("CAVPLAN_TRACEBACK", None)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD, str(cpu_file), *argv], env=env,
                          capture_output=True, text=True, timeout=TIMEOUT_S)  # fmt: skip
    wall = time.perf_counter() - t0
    cpu = float(cpu_file.read_text()) if cpu_file.exists() else None
    return proc.returncode, proc.stdout, proc.stderr, wall, cpu


def _unblock_later(fifos: list[Path], after: float = 4.0) -> threading.Event:
    """Open the write end of each FIFO after ``after`` s (only if a reader is blocked on it:
    O_NONBLOCK fails without one), so a blocked read in this process gets EOF; set the
    returned event to cancel."""
    done = threading.Event()

    def rescue() -> None:
        if done.wait(after):
            return
        for f in fifos:
            try:
                os.close(os.open(f, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass

    threading.Thread(target=rescue, daemon=True).start()
    return done


def check_case(case: dict, tmp_path: Path, capsys) -> str:
    """Run the case; assert the one-line error, exit code 2 and the time bounds; the
    stderr line."""
    argv, mode = case["argv"], case["mode"]
    if mode == "proc":
        code, out, err, wall, cpu = run_child(argv, tmp_path)
        assert code == 2, (code, out[-500:], err[-2000:])  # (−11: a segmentation fault)
        assert cpu is not None and cpu < CPU_BOUND_S, (cpu, wall)
    else:
        rescue = _unblock_later(case.get("fifos", []))
        t0 = time.perf_counter()
        try:
            code, out, err = run(argv, capsys)
        finally:
            rescue.set()
        wall = time.perf_counter() - t0
    assert_one_line_error(code, out, err)
    assert [line for line in err.splitlines() if line.strip()] == [err.strip()]
    assert wall < WALL_BOUND_S, wall
    for needle in case["needles"]:
        assert needle in err, (needle, err)
    return err


# ---------------------------------------------------------------------------- files


def _fifo(path: Path) -> Path:
    os.mkfifo(path, 0o600)
    return path


def _device(path: Path) -> Path:
    """A symbolic link named ``path`` to the character device os.devnull."""
    path.symlink_to(os.devnull)
    return path


def _junk(path: Path, n: int = 4096) -> Path:
    path.write_bytes(bytes((i * 7919 + 13) % 256 for i in range(n)))
    return path


def _text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _alias_bomb() -> str:
    """Billion laughs in YAML (~360 bytes): 9 levels of 9 aliases, 9^9 strings expanded."""
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    names = "abcdefghi"
    for prev, name in zip(names, names[1:], strict=False):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    return "\n".join(lines) + "\n"


ENTITY_BOMB_DTD = (
    '<!DOCTYPE lolz [<!ENTITY lol "lol">'
    + "".join(f'<!ENTITY lol{i} "{("&lol" + (str(i - 1) if i > 2 else "") + ";") * 10}">'
              for i in range(2, 10))
    + "]>\n"
)  # fmt: skip


def _entity_bomb(xml: str, tag: str) -> str:
    """``xml`` with the DTD of a billion-laughs entity bomb, expanded in the first ``tag``."""
    head, body = xml.split("\n", 1) if xml.startswith("<?xml") else ('<?xml version="1.0"?>', xml)
    body = body.replace(f"<{tag}", f"<{tag} note='&lol9;'", 1)
    return head + "\n" + ENTITY_BOMB_DTD + body


GOOD_SNAPSHOT = "ego: {s: 130.0, v: 4.2}\n"


def plan_cases() -> dict[str, dict]:
    """Snapshots of ``cavplan plan``: name -> (file maker, needles, mode)."""
    deep40 = "[" * 40 + "]" * 40
    return {
        "alias_bomb": (lambda d: _text(d / "bomb.yaml", _alias_bomb()),
                       ["more than 10,000 values (YAML aliases expanded)"], "proc"),
        "recursive_alias": (lambda d: _text(d / "rec.yaml", "a: &a [*a]\n"),
                            ["nested too deep"], "in"),
        "deep_yaml": (lambda d: _text(d / "deep.yaml", f"config: {deep40}\n" + GOOD_SNAPSHOT),
                      ["nested too deep"], "in"),
        "deep_yaml_5000": (lambda d: _text(d / "deep5k.yaml", "x: " + "[" * 5000 + "]" * 5000),
                           ["nested too deep"], "in"),
        "deep_json": (lambda d: _text(d / "deep.json", '{"x": ' + "[" * 100_000 + "]" * 100_000
                                      + "}"), ["nested too deep"], "in"),
        "deep_json_40": (lambda d: _text(d / "deep40.json", f'{{"ego": {{"s": 1, "v": 1}}, '
                                         f'"config": {deep40}}}'), ["nested too deep"], "in"),
        "huge_int_yaml": (lambda d: _text(d / "int.yaml", "ego: {s: 130.0, v: " + "9" * 4000
                                          + "}\n"), ["ego.v: integer of 4000 digits"], "in"),
        "huge_int_json": (lambda d: _text(d / "int.json", '{"ego": {"s": 130.0, "v": 4}, '
                                          '"config": {"sampling": {"merge_times": 1' + "0" * 30
                                          + "}}}"), ["config.sampling.merge_times: integer"],
                          "in"),
        "binary_junk": (lambda d: _junk(d / "junk.yaml"), ["cannot read: not UTF-8"], "in"),
        "empty": (lambda d: _text(d / "empty.yaml", ""), ["top level must be a mapping"], "in"),
        "directory": (lambda d: (d / "dir.yaml").mkdir() or d / "dir.yaml",
                      ["not a regular file but a directory"], "in"),
        "fifo": (lambda d: _fifo(d / "fifo.yaml"), ["not a regular file but a FIFO"], "proc"),
        "device": (lambda d: _device(d / "null.json"),
                   ["not a regular file but a character device"], "in"),
        "wrong_type_top": (lambda d: _text(d / "list.json", "[1, 2, 3]"),
                           ["top level must be a mapping, got list"], "in"),
        "wrong_type_field": (lambda d: _text(d / "type.yaml", "ego: {s: 130.0, v: fast}\n"),
                             ["ego.v"], "in"),
        "nan": (lambda d: _text(d / "nan.yaml", "ego: {s: .nan, v: 4.2}\n"),
                ["ego.s: Input should be a finite number"], "in"),
        "too_large": (lambda d: _text(d / "big.yaml", GOOD_SNAPSHOT + "#" * 300_000 + "\n"),
                      ["larger than 256 KiB"], "in"),
        "too_many_values": (lambda d: _text(d / "many.json", '{"ego": {"s": 1, "v": 1}, "x": ['
                                            + ",".join(["1"] * 12_000) + "]}"),
                            ["more than 10,000 values"], "in"),
        "unhashable_key": (lambda d: _text(d / "key.yaml", "? [1, 2]\n: 3\n"),
                           ["a key must be a string"], "in"),
    }  # fmt: skip


@pytest.mark.parametrize("name", sorted(plan_cases()))
def test_plan(name, tmp_path, capsys):
    make, needles, mode = plan_cases()[name]
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    path = make(tmp_path)
    case = {"argv": ["plan", str(path)], "needles": [str(path), *needles], "mode": mode}
    check_case(case, tmp_path, capsys)


# ---------------------------------------------------------------------------- Lanelet2 maps


@pytest.fixture(scope="module")
def osm(tmp_path_factory):
    """(text of the built-in junction as a Lanelet2 map, its route FROM TO)."""
    pytest.importorskip("lanelet2")
    from cavplan.maps.lanelet2_export import export_lanelet2
    from cavplan.road.junction import load_builtin

    path = tmp_path_factory.mktemp("osm") / "builtin.osm"
    ids = export_lanelet2(load_builtin("occluded_yield_junction"), path)
    return path.read_text(), [str(ids["ego"]), str(ids["main_east"])]


def _first(pattern: str, text: str) -> re.Match:
    m = re.search(pattern, text, re.S)
    assert m is not None, pattern
    return m


def _missing_node(t: str) -> str:
    return t.replace(_first(r'<nd ref="\d+" */>', t)[0], '<nd ref="987654321"/>', 1)


def _duplicate_relation(t: str) -> str:
    block = _first(r"  <relation .*?</relation>\n", t)[0]
    return t.replace(block, block + block, 1)


def _duplicate_node(t: str) -> str:
    block = _first(r"  <node .*?</node>\n", t)[0]
    return t.replace(block, block + block.replace('lat="', 'lat="1', 1), 1)


def _no_left_border(t: str) -> str:
    return t.replace(_first(r'\s*<member type="way" ref="\d+" role="left" */>', t)[0], "", 1)


def _left_border_missing(t: str) -> str:
    m = _first(r'<member type="way" ref="(\d+)" role="left" */>', t)
    return t.replace(m[0], m[0].replace(m[1], "987654321"), 1)


def _empty_way(t: str) -> str:
    m = _first(r'(<way id="\d+"[^>]*>)(.*?)(</way>)', t)
    return t.replace(m[0], m[1] + re.sub(r'\s*<nd ref="\d+" */>', "", m[2]) + m[3], 1)


def _attr(name: str, value: str):
    return lambda t: re.sub(rf'{name}="[^"]*"', f'{name}="{value}"', t, count=1)


def _tag_nan(key: str):
    return lambda t: t.replace("</node>", f'  <tag k="{key}" v="nan"/>\n  </node>', 1)


def _no_lat(t: str) -> str:
    return re.sub(r' lat="[^"]*"', "", t, count=1)


def _missing_stop_line(t: str) -> str:
    m = _first(r'<member type="way" ref="(\d+)" role="ref_line" */>', t)
    return t.replace(m[0], m[0].replace(m[1], "987654321"), 1)


def _outer_is_node(t: str) -> str:
    node = _first(r'<node id="(\d+)"', t)[1]
    rel = (
        f'  <relation id="987654321"><member type="node" ref="{node}" role="outer"/>'
        '<tag k="type" v="multipolygon"/><tag k="building" v="yes"/></relation>\n</osm>'
    )
    return t.replace("</osm>", rel)  # fmt: skip


MAP_EDITS = {  # name -> (edit of the exported map, needles, mode); proc: lanelet2 segfaulted
    "missing_node": (_missing_node, ["refers to node 987654321, which is not in the file"],
                     "proc"),
    "duplicate_relation": (_duplicate_relation, ["appears twice (first at line"], "proc"),
    "lanelet_without_left": (_no_left_border, ["0 left members (a lanelet needs one)"], "proc"),
    "way_without_nodes": (_empty_way, ["has no nodes"], "proc"),
    "left_border_missing": (_left_border_missing, ["refers to way 987654321"], "in"),
    "text_id": (_attr("id", "abc"), ["id 'abc' is not a 64-bit integer"], "in"),
    "huge_id": (_attr("id", "9" * 30), ["is not a 64-bit integer"], "in"),
    "duplicate_node": (_duplicate_node, ["appears twice"], "in"),
    "nan_lat": (_attr("lat", "nan"), ["lat 'nan' is not a finite number"], "in"),
    "inf_lon": (_attr("lon", "inf"), ["lon 'inf' is not a finite number"], "in"),
    "lat_out_of_range": (_attr("lat", "123.0"), ["lat '123.0' is not a finite number within"],
                         "in"),
    "no_lat": (_no_lat, ["lat is missing"], "in"),
    "nan_ele": (_tag_nan("ele"), ["tag ele 'nan' is not a finite number"], "in"),
    "nan_local_x": (_tag_nan("local_x"), ["tag local_x 'nan'"], "in"),
    "entity_bomb": (lambda t: _entity_bomb(t, "node"), ["a DOCTYPE (lolz) is not allowed"],
                    "in"),
    "missing_stop_line": (_missing_stop_line, ["refers to way 987654321"], "in"),
    "building_outer_is_node": (_outer_is_node, ["its outer member node"], "in"),
}  # fmt: skip
MAP_FILES = {  # name -> (file maker, needles, mode)
    "binary_junk": (lambda d: _junk(d / "junk.osm"), ["not a valid OSM file"], "in"),
    "empty": (lambda d: _text(d / "empty.osm", ""), ["not a valid OSM file (no element found"],
              "in"),
    "directory": (lambda d: (d / "dir.osm").mkdir() or d / "dir.osm",
                  ["not a regular file but a directory"], "in"),
    "fifo": (lambda d: _fifo(d / "fifo.osm"), ["not a regular file but a FIFO"], "proc"),
    "device": (lambda d: Path(os.devnull), ["not a regular file but a character device"], "in"),
    "not_osm": (lambda d: _text(d / "x.osm", "<html><body/></html>"), ["root element is <html>"],
                "in"),
}  # fmt: skip


def _map_file(name: str, osm, d: Path) -> tuple[Path, list[str], str]:
    if name in MAP_EDITS:
        edit, needles, mode = MAP_EDITS[name]
        path = d / f"{name}.osm"
        text = edit(osm[0])
        assert text != osm[0]
        path.write_text(text)
        return path, needles, mode
    make, needles, mode = MAP_FILES[name]
    return make(d), needles, mode


@pytest.mark.parametrize("name", sorted(MAP_EDITS) + sorted(MAP_FILES))
def test_map_show(name, osm, tmp_path, capsys):
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    path, needles, mode = _map_file(name, osm, tmp_path)
    case = {"argv": ["map", "show", str(path), "--route", *osm[1]], "mode": mode,
            "needles": [str(path), *needles]}  # fmt: skip
    check_case(case, tmp_path, capsys)


@pytest.mark.parametrize(("name", "mode"), [("missing_node", "proc"), ("nan_lat", "in"),
                                            ("fifo", "in")])  # fmt: skip
def test_simulate_map(name, mode, osm, tmp_path, capsys):
    """Refused before an episode runs: nothing is written to OUT."""
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    path, needles, _ = _map_file(name, osm, tmp_path)
    out = tmp_path / "out"
    case = {"argv": ["simulate", "gap", "--seeds", "1", "--map", str(path), "--route", *osm[1],
                     "--out", str(out)], "mode": mode, "needles": needles,
            "fifos": [path] if name == "fifo" else []}  # fmt: skip
    check_case(case, tmp_path, capsys)
    assert not (out / "summary.json").exists()


# ---------------------------------------------------------------------------- CommonRoad


@pytest.fixture(scope="module")
def scenario_xml(tmp_path_factory) -> Path:
    """The T junction of test_commonroad (without cars) as a CommonRoad scenario file."""
    pytest.importorskip("commonroad.common.file_reader")
    pytest.importorskip("commonroad_dc.feasibility.feasibility_checker")
    from test_commonroad import t_junction

    path = tmp_path_factory.mktemp("cr") / "scenario.xml"
    t_junction(path, cars=False)
    return path


def _solution(n: int, x: str = "-10.0", time0: str = "0") -> str:
    """A KS solution of planning problem 7 (the T junction's) with ``n`` states."""
    states = "".join(
        f"<ksState><x>{x if k == 0 else '-10.0'}</x><y>{-65.25 + 0.833 * k:.3f}</y>"
        f"<steeringAngle>0.0</steeringAngle><velocity>8.33</velocity>"
        f"<orientation>1.5707963267948966</orientation>"
        f"<time>{time0 if k == 0 else k}</time></ksState>"
        for k in range(n)
    )
    return (
        '<?xml version="1.0" ?>\n<CommonRoadSolution benchmark_id="KS3:SA1:DEU_TestT-1:2020a">'
        f'<ksTrajectory planningProblem="7">{states}</ksTrajectory></CommonRoadSolution>\n'
    )


SOLUTIONS = {  # name -> (file maker, needles, mode)
    "one_state": (lambda d: _text(d / "one.xml", _solution(1)),
                  ["planning problem 7 has 1 state(s); a solution needs at least 2"], "in"),
    "no_state": (lambda d: _text(d / "none.xml", _solution(0)),
                 ["not a valid CommonRoad solution"], "in"),
    "nan_position": (lambda d: _text(d / "nan.xml", _solution(3, x="nan")),
                     ["state 0 (time step 0): position is [nan"], "in"),
    "huge_time_step": (lambda d: _text(d / "time.xml", _solution(3, time0="9" * 12)),
                       ["time step 999999999999 is outside"], "in"),
    "entity_bomb": (lambda d: _text(d / "bomb.xml", _entity_bomb(_solution(3), "ksState")),
                    ["DOCTYPE or entity declaration (lolz)"], "in"),
    "binary_junk": (lambda d: _junk(d / "junk.xml"), ["not a valid CommonRoad solution"], "in"),
    "empty": (lambda d: _text(d / "empty.xml", ""), ["not a valid CommonRoad solution"], "in"),
    "directory": (lambda d: (d / "dir.xml").mkdir() or d / "dir.xml",
                  ["cannot read the solution (not a regular file but a directory)"], "in"),
    "fifo": (lambda d: _fifo(d / "fifo.xml"), ["not a regular file but a FIFO"], "proc"),
    "device": (lambda d: Path(os.devnull), ["not a regular file but a character device"], "in"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(SOLUTIONS))
def test_check_solution(name, scenario_xml, tmp_path, capsys):
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    make, needles, mode = SOLUTIONS[name]
    path = make(tmp_path)
    case = {"argv": ["check", str(path), "--scenario", str(scenario_xml)], "mode": mode,
            "needles": needles}  # fmt: skip
    check_case(case, tmp_path, capsys)


def test_check_a_two_state_solution_is_checked(scenario_xml, tmp_path, capsys):
    """The control: two states are a solution (accepted, exit code 0)."""
    path = _text(tmp_path / "two.xml", _solution(2))
    code, out, err = run(["check", str(path), "--scenario", str(scenario_xml)], capsys)
    assert code == 0 and "accepted" in out, (out, err)


SCENARIOS = {  # name -> (file maker, needles, mode)
    "entity_bomb": (lambda d, s: _text(d / "bomb.xml", _entity_bomb(s.read_text(), "lanelet")),
                    ["DOCTYPE or entity declaration (lolz)"], "in"),
    "binary_junk": (lambda d, s: _junk(d / "junk.xml"), ["not a valid CommonRoad scenario"],
                    "in"),
    "empty": (lambda d, s: _text(d / "empty.xml", ""), ["not a valid CommonRoad scenario"], "in"),
    "directory": (lambda d, s: (d / "dir.xml").mkdir() or d / "dir.xml",
                  ["not a regular file but a directory"], "in"),
    "fifo": (lambda d, s: _fifo(d / "fifo.xml"), ["not a regular file but a FIFO"], "proc"),
    "device": (lambda d, s: Path(os.devnull), ["not a regular file but a character device"],
               "in"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_simulate_commonroad(name, scenario_xml, tmp_path, capsys):
    """Refused before an episode runs: nothing is written to OUT."""
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    make, needles, mode = SCENARIOS[name]
    path, out = make(tmp_path, scenario_xml), tmp_path / "out"
    case = {"argv": ["simulate", "--commonroad", str(path), "--out", str(out)], "mode": mode,
            "needles": ["--commonroad", *needles]}  # fmt: skip
    check_case(case, tmp_path, capsys)
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("name", ["entity_bomb", "fifo"])
def test_check_scenario(name, scenario_xml, tmp_path, capsys):
    make, needles, _ = SCENARIOS[name]
    path, solution = make(tmp_path, scenario_xml), _text(tmp_path / "s.xml", _solution(3))
    case = {"argv": ["check", str(solution), "--scenario", str(path)], "mode": "in",
            "needles": needles, "fifos": [path]}  # fmt: skip
    check_case(case, tmp_path, capsys)


# ---------------------------------------------------------------------------- results.jsonl

ROWS = [json.dumps(_row(i, p, 20.0 + i)) for i in range(4) for p in ("full", "oracle")]
RESULTS = {  # name -> (content or maker, needles, mode)
    "malformed_middle_line": (ROWS[:3] + ["garbage"] + ROWS[3:],
                              ["results.jsonl line 4 is not JSON"], "in"),
    "bad_syntax_middle_line": (ROWS[:3] + ['{"index": 1,, "planner": "oracle"}'] + ROWS[3:],
                               ["results.jsonl line 4 is not JSON"], "in"),
    "two_rows_on_a_line": (ROWS[:2] + [ROWS[2] + ROWS[3]] + ROWS[4:],
                           ["results.jsonl line 3 is not JSON"], "in"),
    "deep_line": (ROWS[:1] + ["[" * 100_000 + "]" * 100_000] + ROWS[1:],
                  ["results.jsonl line 2 is not JSON (nested too deep)"], "in"),
    "fifo": (_fifo, ["not a regular file but a FIFO"], "proc"),
    "directory": (lambda p: p.mkdir() or p, ["not a regular file but a directory"], "in"),
    "device": (_device, ["not a regular file but a character device"], "in"),
}  # fmt: skip


def _results_dir(name: str, d: Path) -> Path:
    content = RESULTS[name][0]
    d.mkdir(parents=True, exist_ok=True)
    if callable(content):
        content(d / "results.jsonl")
    else:
        (d / "results.jsonl").write_text("".join(line + "\n" for line in content))
    return d


@pytest.mark.parametrize("name", sorted(RESULTS))
def test_campaign_report(name, tmp_path, capsys):
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    d = _results_dir(name, tmp_path / "camp")
    _, needles, mode = RESULTS[name]
    case = {"argv": ["campaign", "--report", "--out", str(d)], "mode": mode,
            "needles": [str(d / "results.jsonl"), *needles]}  # fmt: skip
    check_case(case, tmp_path, capsys)
    assert not (d / "report").exists()


@pytest.mark.parametrize("name", ["malformed_middle_line", "fifo"])
def test_explain_from(name, tmp_path, capsys):
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    d = _results_dir(name, tmp_path / "camp")
    case = {"argv": ["explain", "--from", str(d), "--out", str(d / "explain")], "mode": "in",
            "needles": ["--from:", *RESULTS[name][1]], "fifos": [d / "results.jsonl"]}  # fmt: skip
    check_case(case, tmp_path, capsys)


def test_a_torn_last_line_and_blank_lines_are_skipped(tmp_path, capsys):
    """The control: all 8 jobs count (4 episodes of each planner) despite a blank line and the
    torn last line of an interrupted run."""
    d = tmp_path / "camp"
    d.mkdir()
    (d / "results.jsonl").write_text("\n".join(ROWS[:4] + [""] + ROWS[4:]) + "\n" + ROWS[0][:40])
    code, out, err = run(["campaign", "--report", "--out", str(d), "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["episodes"] == 4


def test_torn_rows_are_recognised():
    """Every prefix of a row is a torn row; lines with an error before their end are not."""
    from cavplan.studies.results import torn_row

    row = json.dumps({**_row(0, "full", 1.5e-3), "s": 'a"b\\c\u00e9', "x": [True, None, {}]})
    assert all(torn_row(row[:i]) for i in range(1, len(row)))
    for line in ("garbage", '{"a": 1,, "b": 2}', '{"a": 1}}', '{"a": 1} x', '{"a": 1]',
                 "[1, 2", '{"a": tx', '{"a": "\\x', "\0\0", row + row[:10]):  # fmt: skip
        assert not torn_row(line), line


def test_a_lock_file_held_refuses_a_second_campaign(tmp_path, capsys, monkeypatch):
    """The portable lock (filelock on results.jsonl.lock) held by another writer: the CLI
    exits 2 before it starts a cluster, and the probe creates no file where there is none."""
    from filelock import FileLock

    import cavplan.cli.campaign as cc
    from cavplan.studies.results import lock_path, locked

    def no_cluster(workers):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(cc, "local_cluster", no_cluster)
    path = tmp_path / "results.jsonl"
    assert not locked(path) and not path.exists() and not lock_path(path).exists()
    with FileLock(lock_path(path), thread_local=False):
        assert locked(path)
        code, out, err = run(["campaign", "--episodes", "1", "--planners", "ego_only", "--out",
                              str(tmp_path)], capsys)  # fmt: skip
        assert_one_line_error(code, out, err)
        assert "another campaign is writing to" in err
    assert not locked(path)


# ---------------------------------------------------------------------------- keys, ASN.1


def _keys(d: Path) -> Path:
    from cavplan.v2x.keys import generate_keys

    generate_keys(d, "mec")
    return d


def _private(d: Path, make) -> Path:
    """A --key-file made by ``make`` (mode 0600 where it is a file)."""
    path = make(d / "k.key.pem")
    if path.is_file() and not path.is_symlink():
        path.chmod(0o600)
    return path


KEY_FILES = {  # name -> (file maker, needles, mode)
    "fifo": (_fifo, ["not a regular file"], "proc"),
    "directory": (lambda p: p.mkdir() or p, ["is a directory"], "in"),
    "device": (_device, ["not a regular file"], "in"),
    "binary_junk": (_junk, ["not a PEM key file"], "in"),
    "empty": (lambda p: _text(p, ""), ["not a PEM key file"], "in"),
    "too_large": (lambda p: _text(p, "-----BEGIN PRIVATE KEY-----\n" + "A" * 100_000),
                  ["larger than"], "in"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(KEY_FILES))
def test_mec_key_file(name, tmp_path, capsys):
    """Refused before the MEC opens a Zenoh session."""
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    make, needles, mode = KEY_FILES[name]
    path = _private(tmp_path, make)
    case = {"argv": ["mec", "--key-file", str(path), "--idle-timeout", "1"], "mode": mode,
            "needles": ["--key-file", *needles]}  # fmt: skip
    check_case(case, tmp_path, capsys)


KEY_DIRS = {  # name -> (edit of a fresh key directory, needles, mode)
    "private_key_fifo": (lambda d: (d / "mec.key.pem").unlink() or _fifo(d / "mec.key.pem"),
                         ["mec.key.pem is not a regular file"], "proc"),
    "trusted_key_fifo": (lambda d: _fifo(d / "other.pub.pem"),
                         ["other.pub.pem is not a regular file"], "in"),
    "trusted_key_junk": (lambda d: _junk(d / "other.pub.pem"), ["other.pub.pem"], "in"),
    "trusted_key_device": (lambda d: _device(d / "other.pub.pem"), ["other.pub.pem"], "in"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(KEY_DIRS))
def test_simulate_keys(name, tmp_path, capsys):
    """Refused before a process starts or an episode runs."""
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    edit, needles, mode = KEY_DIRS[name]
    d = _keys(tmp_path / "keys")
    fifo = edit(d)
    out = tmp_path / "out"
    case = {"argv": ["simulate", "gap", "--seeds", "1", "--link", "zenoh", "--keys", str(d),
                     "--out", str(out)], "mode": mode, "needles": ["--keys", *needles],
            "fifos": [fifo]}  # fmt: skip
    check_case(case, tmp_path, capsys)
    assert not (out / "summary.json").exists()


def _asn1_dir(d: Path, cdd) -> Path:
    """An ASN.1 directory whose CPM-PDU-Descriptions.asn is junk and whose ETSI-ITS-CDD.asn
    ``cdd`` makes."""
    d.mkdir()
    _junk(d / "CPM-PDU-Descriptions.asn")
    cdd(d / "ETSI-ITS-CDD.asn")
    return d


ASN1 = {  # name -> (directory maker, needles, mode)
    "binary_junk": (lambda d: _asn1_dir(d, _junk), ["cannot read the modules", "not UTF-8"],
                    "in"),
    "module_fifo": (lambda d: _asn1_dir(d, _fifo), ["found 1 CPM module(s), 0 CDD"], "proc"),
    "module_directory": (lambda d: _asn1_dir(d, lambda p: p.mkdir()),
                         ["found 1 CPM module(s), 0 CDD"], "in"),
    "module_device": (lambda d: _asn1_dir(d, _device), ["found 1 CPM module(s), 0 CDD"], "in"),
    "directory_is_a_fifo": (lambda d: _fifo(d), ["not found or not a directory"], "in"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(ASN1))
def test_simulate_asn1(name, tmp_path, capsys):
    """Refused before a process starts or an episode runs."""
    if "fifo" in name and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    make, needles, mode = ASN1[name]
    d, out = make(tmp_path / "asn1"), tmp_path / "out"
    case = {"argv": ["simulate", "gap", "--seeds", "1", "--link", "zenoh", "--asn1", str(d),
                     "--out", str(out)], "mode": mode, "needles": ["--asn1", *needles]}  # fmt: skip
    check_case(case, tmp_path, capsys)
    assert not (out / "summary.json").exists()
