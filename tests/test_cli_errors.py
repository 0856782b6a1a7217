"""Bad input to every command is one ``error:`` line on stderr with exit code 2, before any
work starts: files the parsers cannot take, malformed campaign results, Zenoh endpoints and
key prefixes, scheduler addresses, non-finite times, options given twice, unwritable output
directories."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from cavplan.studies import campaign as cm
from test_campaign_report import _row
from test_cli import assert_one_line_error, run

PROC = Path("/proc/self")  # a directory no file can be created in (Linux)
needs_proc = pytest.mark.skipif(not PROC.is_dir(), reason="needs /proc")


def _results(directory: Path, lines: list[str]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "results.jsonl").write_text("".join(line + "\n" for line in lines))
    return directory


# ---------------------------------------------------------------------------- plan


UNPARSABLE = {
    "alias.yaml": ("a: &a [*a]\n", "nested too deep"),  # a recursive alias
    "deep.yaml": ("x: " + "[" * 5000 + "]" * 5000 + "\n", "nested too deep"),
    "deep.json": ('{"x": ' + "[" * 100_000 + "]" * 100_000 + "}", "nested too deep"),
    "long.yaml": ("ego: {s: " + "9" * 5000 + ", v: 4}\n", "invalid YAML"),  # 5000 digits
}


@pytest.mark.parametrize("name", sorted(UNPARSABLE))
def test_plan_snapshot_the_parser_cannot_take(name, tmp_path, capsys):
    text, needle = UNPARSABLE[name]
    path = tmp_path / name
    path.write_text(text)
    code, out, err = run(["plan", str(path)], capsys)
    assert_one_line_error(code, out, err)
    assert str(path) in err and needle in err


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_plan_snapshot_that_is_no_regular_file(tmp_path, capsys):
    """A FIFO would block the read: refused."""
    fifo = tmp_path / "snap.yaml"
    os.mkfifo(fifo)
    code, out, err = run(["plan", str(fifo)], capsys)
    assert_one_line_error(code, out, err)
    assert "not a regular file" in err


def test_plan_plot_is_a_directory(tmp_path, capsys):
    d = tmp_path / "st.png"
    d.mkdir()
    code, out, err = run(["plan", "--plot", str(d)], capsys)
    assert_one_line_error(code, out, err)
    assert "is a directory" in err


def test_plan_plot_that_cannot_be_written(tmp_path, capsys, monkeypatch):
    import cavplan.viz.st_plot as st_plot

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(st_plot, "plot_st", refuse)
    code, out, err = run(["plan", "--plot", str(tmp_path / "st.png")], capsys)
    assert_one_line_error(code, out, err)
    assert "--plot: cannot write" in err and "Permission denied" in err


# ---------------------------------------------------------------------------- mec, vehicle


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["mec", "--connect", "garbage"], "--connect"),
        (["mec", "--listen", "tcp/127.0.0.1:99999"], "port between 1 and 65535"),
        (["mec", "--connect", "tcp/127.0.0.1"], "--connect"),
        (["mec", "--prefix", "/x"], "--prefix"),
        (["mec", "--prefix", "a/**/b"], "wildcards"),
        (["mec", "--prefix", "a#b"], "--prefix"),
        (["mec", "--signer-id", ""], "--signer-id"),
        (["mec", "--signer-id", "a b"], "--signer-id"),
        (["mec", "--fault", "ghost", "--fault-start", "inf"], "--fault-start"),
        (["mec", "--fault-start", "3"], "goes with --fault"),
        (["mec", "--max-runtime", "inf"], "--max-runtime"),
        (["mec", "--idle-timeout", "nan"], "--idle-timeout"),
        (["vehicle", "--connect", "garbage"], "--connect"),
        (["vehicle", "--prefix", ""], "--prefix"),
        (["vehicle", "--prefix", "a//b"], "--prefix"),
        (["vehicle", "--idle-timeout", "-1"], "--idle-timeout"),
        (["vehicle", "--idle-timeout", "nan"], "--idle-timeout"),
        (["vehicle", "--max-runtime", "0"], "--max-runtime"),
    ],
)
def test_mec_and_vehicle_bad_link_arguments(argv, needle, capsys):
    """Refused before a Zenoh session opens (none of these reaches zenoh)."""
    code, out, err = run(argv, capsys)
    assert_one_line_error(code, out, err)
    assert needle in err and "internal error" not in err


# ---------------------------------------------------------------------------- simulate, bench


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["simulate", "gap:duration=5,duration=6"], "duration given twice"),
        (["simulate", "gap:"], "no parameters after ':'"),
        (["simulate", "--endpoint", "tcp/127.0.0.1:7447"], "need --link zenoh"),
        (["simulate", "--link", "zenoh", "--endpoint", "garbage"], "--endpoint"),
        (["simulate", "--link", "zenoh", "--endpoint", "tcp/127.0.0.1:0"], "--endpoint"),
        (["bench", "lateral", "--cycles", "0"], "--cycles"),
        (["bench", "lateral", "--options", "abc"], "--options"),
        (["bench", "link", "--every", "0"], "--every"),
        (["bench", "peers", "--messages", "1"], "--messages"),
        (["bench", "--repeats", "0"], "--repeats"),
        (["bench", "link", "--endpoint", "tcp/127.0.0.1:99999"], "--endpoint"),
        (["bench", "link", "--endpoint", "127.0.0.1:7448"], "--endpoint"),
    ],
)
def test_simulate_and_bench_bad_arguments(argv, needle, tmp_path, capsys):
    """Options of another bench target are checked too: a bad value is never ignored."""
    code, out, err = run([*argv, *(["--out", str(tmp_path)] if argv[0] == "simulate" else [])],
                         capsys)  # fmt: skip
    assert_one_line_error(code, out, err)
    assert needle in err


@needs_proc
@pytest.mark.parametrize("command", [["simulate", "gap"], ["experiment", "paper"]])
def test_unwritable_out_is_refused_before_the_episodes(command, capsys):
    code, out, err = run([*command, "--out", str(PROC)], capsys)
    assert_one_line_error(code, out, err)
    assert "--out: cannot write to" in err


# ---------------------------------------------------------------------------- campaign, explain


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--planners", "full,full"], "full given twice"),
        (["--scheduler", "not-an-address"], "--scheduler"),
        (["--scheduler", ""], "--scheduler"),
        (["--scheduler", "http://127.0.0.1:8786"], "--scheduler"),
        (["--scheduler", "tcp://127.0.0.1:99999"], "--scheduler"),
        (["--seed", "-1"], "--seed"),
        (["--workers", "1", "--scheduler", "tcp://127.0.0.1:8786"], "not with --scheduler"),
        (["--report", "--workers", "2"], "--workers goes with a run"),
        (["--report", "--scheduler", "tcp://127.0.0.1:8786"], "--scheduler goes with a run"),
    ],
)
def test_campaign_bad_arguments(argv, needle, tmp_path, capsys):
    """Refused before a cluster starts or a scheduler is contacted."""
    code, out, err = run(["campaign", "--episodes", "1", "--out", str(tmp_path), *argv], capsys)
    assert_one_line_error(code, out, err)
    assert needle in err


GOOD = json.dumps(_row(0, "full", 20.0))
BAD_RESULTS = {
    "list": ("[1, 2]", "not a JSON object"),
    "number": ("3", "not a JSON object"),
    "missing_fields": (json.dumps({"seed": 0, "sampler": cm.SAMPLER}), "no index, planner"),
    "nan": (GOOD.replace('"t_pga": 20.0', '"t_pga": NaN'), "t_pga nan"),
    "infinity": (GOOD.replace('"max_abs_jerk": 1.0', '"max_abs_jerk": Infinity'), "max_abs_jerk"),
    "string_number": (GOOD.replace('"t_pga": 20.0', '"t_pga": "x"'), "t_pga 'x'"),
    "string_index": (GOOD.replace('"index": 0', '"index": "zero"'), "index 'zero'"),
    "negative_index": (GOOD.replace('"index": 0', '"index": -1'), "index -1"),
    "bool_number": (GOOD.replace('"wall_s": 1.0', '"wall_s": true'), "wall_s True"),
}


@pytest.mark.parametrize("case", sorted(BAD_RESULTS))
@pytest.mark.parametrize(
    "command",
    [
        ["campaign", "--report", "--out", "{d}"],
        ["campaign", "--redo-from", "{d}", "--out", "{d}/redo"],
        ["campaign", "--episodes", "1", "--out", "{d}"],  # a run resumes OUT's rows
        ["explain", "--from", "{d}", "--out", "{d}/explain"],
    ],
)
def test_malformed_results_rows(case, command, tmp_path, capsys):
    """The line of results.jsonl that is no result row is named (the good row before it and a
    torn line are not the matter); nothing runs."""
    line, needle = BAD_RESULTS[case]
    d = _results(tmp_path / "camp", [GOOD, '{"torn": ', line])
    code, out, err = run([a.replace("{d}", str(d)) for a in command], capsys)
    assert_one_line_error(code, out, err)
    assert "results.jsonl line 3 is not a result row" in err and needle in err, err
    assert not (d / "report").exists()


@pytest.mark.parametrize(
    "command", [["campaign", "--report", "--out"], ["explain", "--from"], ["campaign", "--out"]]
)
def test_binary_results_file(command, tmp_path, capsys):
    (tmp_path / "results.jsonl").write_bytes(bytes(range(256)) * 8)
    code, out, err = run([*command, str(tmp_path)], capsys)
    assert_one_line_error(code, out, err)
    assert "cannot read" in err


def test_rows_of_another_sampler_version_are_not_checked(tmp_path, capsys):
    """--report reads only rows of this sampler version: an old row of another form is no
    error."""
    old = json.dumps({"index": "old", "sampler": cm.SAMPLER - 1, "seed": 0})
    rows = [json.dumps(_row(i, p, 20.0 + i)) for i in range(2) for p in ("full", "oracle")]
    d = _results(tmp_path / "camp", [old, *rows])
    code, out, err = run(["campaign", "--report", "--out", str(d), "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["episodes"] == 2


@needs_proc
def test_campaign_unwritable_out(capsys):
    code, out, err = run(["campaign", "--episodes", "1", "--out", str(PROC)], capsys)
    assert_one_line_error(code, out, err)
    assert "--out: cannot write to" in err


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["explain", "1000000"], "INDICES"),
        (["explain", "0", "--seed", "-1"], "--seed"),
    ],
)
def test_explain_bad_arguments(argv, needle, tmp_path, capsys):
    code, out, err = run([*argv, "--out", str(tmp_path)], capsys)
    assert_one_line_error(code, out, err)
    assert needle in err
