"""Tests of the ``cavplan`` command line: JSON output, plots and one-line error handling."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cavplan.cli import main
from cavplan.planning.snapshot import BUILTIN_SNAPSHOTS, load_snapshot

REQUIRED_KEYS = {
    "behavior",
    "importance",
    "cost",
    "p_risk",
    "options_evaluated",
    "feasible",
    "trajectory",
}
SHIPPED = (
    "merge_empty",
    "merge_before",
    "merge_gap",
    "merge_behind",
    "stop_yield",
    "low_prel",
)

VALID = """\
name: test
t_now: 0.0
p_rel: 0.98
external: {connected: true}
ego: {s: 135.0, v: 4.2, a: 0.0}
objects:
  - {id: car1, source: external, lane: target, s: 170.0, v: 8.0}
"""


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    """Run main(argv) in-process; return (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    code = exc.value.code
    return (0 if code is None else int(code)), out.out, out.err


def assert_one_line_error(code: int, out: str, err: str) -> None:
    assert code == 2, (code, out, err)
    assert err.startswith("error:"), err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err and "Traceback" not in out


@pytest.mark.parametrize("name", SHIPPED)
def test_plan_json_on_shipped_snapshots(name: str, capsys) -> None:
    """`plan --json builtin:NAME` prints exactly one JSON object with the required keys and a
    trajectory of equal-length arrays whose s starts at the snapshot's ego s."""
    code, out, err = run(["plan", f"builtin:{name}", "--json"], capsys)
    assert code == 0, err
    data = json.loads(out)  # the whole stdout is one JSON document
    assert isinstance(data, dict)
    assert REQUIRED_KEYS <= set(data)
    traj = data["trajectory"]
    assert set(traj) >= {"t", "s", "v", "a"}
    lengths = {len(traj[k]) for k in ("t", "s", "v", "a")}
    assert len(lengths) == 1 and lengths.pop() > 1
    s_ego = load_snapshot(BUILTIN_SNAPSHOTS[name]).ego.s
    assert traj["s"][0] == pytest.approx(s_ego, abs=1e-6)
    assert traj["t"][0] == pytest.approx(0.0)


def test_all_shipped_snapshots_are_listed() -> None:
    """BUILTIN_SNAPSHOTS contains every shipped merge category."""
    assert set(SHIPPED) <= set(BUILTIN_SNAPSHOTS)


def test_plan_table_output(capsys) -> None:
    """Without --json, `plan` prints a table with the behaviour and the risk."""
    code, out, err = run(["plan"], capsys)
    assert code == 0, err
    assert "behavior" in out and "p_risk" in out and "t_PGA" in out


def test_plot_writes_png(tmp_path: Path, capsys) -> None:
    """`--plot FILE.png` writes a non-empty PNG file (and --json still prints only JSON)."""
    png = tmp_path / "st.png"
    code, out, err = run(["plan", "builtin:merge_gap", "--json", "--plot", str(png)], capsys)
    assert code == 0, err
    json.loads(out)
    data = png.read_bytes()
    assert len(data) > 1000
    assert data[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_bad_directory_is_usage_error(tmp_path: Path, capsys) -> None:
    """A --plot path in a missing directory is a one-line usage error (exit 2)."""
    code, out, err = run(["plan", "--plot", str(tmp_path / "nope" / "x.png")], capsys)
    assert_one_line_error(code, out, err)


BAD_SNAPSHOTS = {
    "malformed_yaml": ("snap.yaml", "ego: {s: 135.0, v: 4.2\nobjects: [\n", "invalid YAML"),
    "unknown_key": ("snap.yaml", VALID + "colour: red\n", "colour"),
    "unknown_nested_key": ("snap.yaml", VALID.replace("a: 0.0", "a: 0.0, jerk: 1"), "ego.jerk"),
    "nan_value": ("snap.yaml", VALID.replace("v: 8.0", "v: .nan"), "objects.0.v"),
    "inf_value": ("snap.json", '{"ego": {"s": 135.0, "v": Infinity}}', "ego.v"),
    "negative_speed": ("snap.yaml", VALID.replace("v: 8.0", "v: -1.0"), "objects.0.v"),
    "p_rel_above_one": ("snap.yaml", VALID.replace("p_rel: 0.98", "p_rel: 1.5"), "p_rel"),
    "lane_s_out_of_range": ("snap.yaml", VALID.replace("s: 170.0", "s: 999.0"), "objects.0.s"),
    "both_ego_forms": ("snap.yaml", VALID.replace("a: 0.0", "a: 0.0, x: 1.0"), "ego"),
    "bad_config": ("snap.yaml", VALID + "config: {limits: {a_min: 1.0}}\n", "config.limits.a_min"),
    "bad_map_param": (
        "snap.yaml",
        VALID + "map: {builtin: occluded_yield_junction, params: {lane_width: -1}}\n",
        "map.params.lane_width",
    ),
    "duplicate_key": ("snap.yaml", VALID + "t_now: 1.0\n", "duplicate key"),
    "not_a_mapping": ("snap.yaml", "- 1\n- 2\n", "mapping"),
    "empty_file": ("snap.yaml", "", "mapping"),
    "bad_extension": ("snap.txt", VALID, "extension"),
    "off_route_pose": (
        "snap.yaml",
        "ego: {x: 500.0, y: 500.0, yaw: 0.0, v: 4.2}\n",
        "off its route",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_SNAPSHOTS))
def test_bad_snapshot_is_one_line_error(case: str, tmp_path: Path, capsys) -> None:
    """A bad snapshot exits with code 2 and one `error:` line on stderr naming the file and the
    offending field, without a traceback."""
    filename, text, needle = BAD_SNAPSHOTS[case]
    path = tmp_path / filename
    path.write_text(text)
    code, out, err = run(["plan", str(path), "--json"], capsys)
    assert_one_line_error(code, out, err)
    assert str(path) in err
    assert needle in err
    assert out == ""


def test_valid_snapshot_file_runs(tmp_path: Path, capsys) -> None:
    """The valid template used by the error cases plans successfully (the cases isolate one
    fault each)."""
    path = tmp_path / "snap.yaml"
    path.write_text(VALID)
    code, out, err = run(["plan", str(path), "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["trajectory"]["s"][0] == pytest.approx(135.0)


def test_missing_file(tmp_path: Path, capsys) -> None:
    """A missing snapshot file is a one-line error with exit code 2."""
    code, out, err = run(["plan", str(tmp_path / "missing.yaml")], capsys)
    assert_one_line_error(code, out, err)
    assert "not found" in err


def test_unknown_builtin_lists_known_names(capsys) -> None:
    """An unknown builtin:NAME is a one-line error listing the shipped snapshots."""
    code, out, err = run(["plan", "builtin:does_not_exist"], capsys)
    assert_one_line_error(code, out, err)
    assert "merge_empty" in err and "stop_yield" in err


@pytest.mark.parametrize(
    "argv", [["plan", "--bogus"], ["frobnicate"], ["plan", "a.yaml", "b.yaml"]]
)
def test_usage_errors(argv: list[str], capsys) -> None:
    """Unknown options, commands or extra arguments exit with code 2 and one `error:` line."""
    code, out, err = run(argv, capsys)
    assert_one_line_error(code, out, err)


def test_version(capsys) -> None:
    """`version` prints the package version and exits 0."""
    from cavplan import __version__

    code, out, _ = run(["version"], capsys)
    assert code == 0 and __version__ in out


def test_module_entry_point_unknown_option() -> None:
    """`python -m cavplan.cli plan --bogus` (a real process) exits 2 with one `error:` line."""
    proc = subprocess.run(
        [sys.executable, "-m", "cavplan.cli", "plan", "--bogus"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert_one_line_error(proc.returncode, proc.stdout, proc.stderr)


def test_plan_does_not_import_matplotlib() -> None:
    """`plan --json` without --plot never imports matplotlib (the planner runs without it)."""
    code = (
        "import sys\n"
        "from cavplan.cli import main\n"
        "try:\n    main(['plan', '--json'])\nexcept SystemExit as e:\n    rc = e.code\n"
        "sys.stderr.write('MPL=%s RC=%s' % ('matplotlib' in sys.modules, rc))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "MPL=False RC=0" in proc.stderr, proc.stderr
    json.loads(proc.stdout)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["mec", "--help"], "time the fault starts [s]"),
        (["bench", "--help"], "pip install cavplan[peers]"),
    ],
)
def test_help_keeps_units_and_brackets(argv: list[str], needle: str, capsys) -> None:
    """Help texts are plain text: '[s]' or '[peers]' are not taken for markup and dropped."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    assert needle in " ".join(capsys.readouterr().out.split())


def test_snapshots_json_lists_every_shipped_snapshot(capsys):
    from cavplan.planning.snapshot import BUILTIN_SNAPSHOTS

    code, out, _ = run(["snapshots", "--json"], capsys)
    items = json.loads(out)
    assert code == 0 and [i["name"] for i in items] == [f"builtin:{n}" for n in
                                                         sorted(BUILTIN_SNAPSHOTS)]  # fmt: skip
    assert all(Path(i["path"]).is_file() and i["description"] for i in items)


def test_version_help_and_output_options(capsys):
    from cavplan import __version__

    assert run(["--version"], capsys)[:2] == (0, f"cavplan {__version__}\n")
    code, out, _ = run(["-h"], capsys)
    assert code == 0 and "--quiet" in out and "--verbose" in out and "Commands" in out
    code, out, _ = run(["plan", "-h"], capsys)
    assert code == 0 and "SNAPSHOT" in out.upper()
    code, out, err = run(["-q", "-v", "version"], capsys)
    assert_one_line_error(code, out, err)
    assert "exclude each other" in err


def test_line_progress_without_a_terminal_ends_with_the_final_count():
    """Plain progress lines: at most one per period, always one when a task completes, also
    when its total is only known at the end."""
    import io

    from cavplan.cli.util import LineProgress

    out = io.StringIO()
    bar = LineProgress(period=3600.0, stream=out)
    task = bar.add_task("episodes", total=10)
    for _ in range(3):
        bar.advance(task)
    assert out.getvalue().count("\n") == 1  # the first, then none within the period
    bar.update(task, description="written", total=4, completed=4)
    last = out.getvalue().splitlines()[-1]
    assert last.startswith("written: 4/4 (100 %)")


def test_verbose_logs_and_quiet_does_not(tmp_path, capsys):
    argv = ["simulate", "no_traffic:duration=3", "--seeds", "1", "--animate", "none", "--out"]
    code, _, err = run(["-v", *argv, str(tmp_path / "v")], capsys)
    assert code == 0 and "INFO: simulate: 1 scenarios × 1 seeds" in err
    code, _, err = run(["-q", *argv, str(tmp_path / "q")], capsys)
    assert code == 0 and "INFO" not in err and "1/" not in err
