"""`cavplan simulate` and `cavplan scenarios`: outputs on disk, JSON keys, one-line errors."""

from __future__ import annotations

import json

import pytest

from cavplan.sim.scenario import BUILTIN
from test_cli import assert_one_line_error, run

SUMMARY_KEYS = {"scenario", "seed", "outcome", "t_pga", "min_d_lane", "max_abs_jerk", "collision",
                "plan_p99_ms", "max_abs_a", "max_lat_acc", "min_gap", "min_ttc", "p_risk_decision",
                "stop_time"}  # fmt: skip


def test_simulate_writes_the_report(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = run(
        ["simulate", "no_traffic:duration=25", "stop:duration=6", "--seeds", "2", "--seed", "5",
         "--out", str(out), "--animate", "stop@6"], capsys,
    )  # fmt: skip
    assert code == 0, err
    for name in ("summary.json", "report.html", "st_by_category.png", "d_lane.png",
                 "v_a_jerk.png", "t_pga.png", "episode.gif"):  # fmt: skip
        assert (out / name).stat().st_size > 500, name
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["episodes"]
    assert [(r["scenario"], r["seed"]) for r in rows] == [
        ("no_traffic", 5),
        ("no_traffic", 6),
        ("stop", 5),
        ("stop", 6),
    ]
    for r in rows:
        assert SUMMARY_KEYS <= set(r)
    assert {r["outcome"] for r in rows if r["scenario"] == "no_traffic"} == {"merged"}
    assert {r["outcome"] for r in rows if r["scenario"] == "stop"} == {"timeout"}  # 6 s only
    assert [s["scenario"] for s in summary["scenarios"]] == ["no_traffic", "stop"]
    html = (out / "report.html").read_text()
    assert "episode.gif" in html and "st_by_category.png" in html and "<table>" in html
    assert "report:" in stdout


def test_simulate_json_to_stdout(tmp_path, capsys):
    code, stdout, err = run(
        ["simulate", "behind:duration=3", "--seeds", "1", "--out", str(tmp_path), "--animate",
         "none", "--json"], capsys,
    )  # fmt: skip
    assert code == 0, err
    data = json.loads(stdout)
    assert data["episodes"][0]["scenario"] == "behind"
    assert not (tmp_path / "episode.gif").exists()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "nope"], "unknown scenario"),
        (["simulate", "gap:p_rel=2"], "p_rel"),
        (["simulate", "gap:foo=1"], "unknown scenario parameter"),
        (["simulate", "gap:duration"], "key=value"),
        (["simulate", "gap:vehicles=1"], "cannot be set"),
        (["simulate", "gap", "gap"], "twice"),
        (["simulate", "--seeds", "0"], "--seeds"),
        (["simulate", "gap", "--animate", "stop"], "--animate"),
        (["simulate", "gap", "--animate", "gap@x"], "--animate"),
        (["simulate", "--bogus"], "bogus"),
        (["simulate", "gap:jitter_t=inf"], "finite"),
        (["simulate", "gap:ego_s0=nan"], "finite"),
        (["simulate", "gap:plan_rate=30"], "whole number of physics steps"),
        (["simulate", "gap:physics_dt=0.05,plan_rate=100"], "whole number"),
        (["simulate", "gap:infra_phase=0.5"], "infra_phase"),
        (["simulate", "gap:physics_dt=1e-9"], "physics_dt"),
    ],
)
def test_simulate_bad_input_is_a_one_line_error(argv, needle, capsys, tmp_path):
    code, out, err = run([*argv, "--out", str(tmp_path / "o")], capsys)
    assert_one_line_error(code, out, err)
    assert needle in err


def test_scenarios_lists_the_builtins(capsys):
    code, out, _ = run(["scenarios", "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    assert list(data) == list(BUILTIN)
    assert {d["category"] for d in data.values()} == {
        "no_traffic",
        "before",
        "gap",
        "behind",
        "stop",
        "turn_off",
        "follow",
    }
    code, out, _ = run(["scenarios"], capsys)
    assert code == 0 and "turn_off" in out


def test_simulate_log_writes_the_animated_episode_as_mcap(tmp_path, capsys):
    """--log: every per-cycle topic has one message per planning cycle of the episode (a
    6 s stop episode at 10 Hz: 61 cycles); the static layers once."""
    pytest.importorskip("mcap")
    pytest.importorskip("foxglove")
    from cavplan.viz.mcap_log import STATIC_TOPICS, TOPICS, read_mcap_summary

    log = tmp_path / "run.mcap"
    code, _, err = run(
        ["simulate", "stop:duration=6", "--seeds", "1", "--out", str(tmp_path / "o"),
         "--animate", "stop@0", "--log", str(log), "--workers", "1"], capsys,
    )  # fmt: skip
    assert code == 0, err
    counts = read_mcap_summary(log)
    assert set(counts) == set(TOPICS)
    for topic, n in counts.items():
        assert n == (1 if topic in STATIC_TOPICS else 61), topic


@pytest.mark.parametrize(
    "extra,needle",
    [(["--animate", "none"], "--animate"), (["--animate", "stop@0"], "--log")],
)
def test_simulate_log_errors(tmp_path, capsys, extra, needle):
    bad = str(tmp_path / "missing" / "run.mcap") if needle == "--log" else str(tmp_path / "a.mcap")
    code, out, err = run(["simulate", "stop:duration=2", "--seeds", "1", *extra, "--log", bad,
                          "--out", str(tmp_path / "o")], capsys)  # fmt: skip
    assert_one_line_error(code, out, err)
    assert needle in err


def test_simulate_commonroad_then_check_accepts_the_solution(tmp_path, capsys):
    """The built-in junction as a CommonRoad file: `simulate --commonroad` merges and writes
    the animated episode as a solution beside its scenario; `cavplan check` accepts it (exit
    0) and prints both verdicts; a missing solution is a one-line error."""
    pytest.importorskip("commonroad_dc")
    from cavplan.maps.commonroad_export import export_commonroad
    from cavplan.road.junction import load_builtin

    xml = tmp_path / "builtin.xml"
    export_commonroad(load_builtin("occluded_yield_junction"), xml)
    out = tmp_path / "run"
    code, stdout, err = run(["simulate", "--commonroad", str(xml), "--seeds", "1", "--out",
                             str(out), "--workers", "1", "--json"], capsys)  # fmt: skip
    assert code == 0, err
    rows = json.loads(stdout)["episodes"]
    assert [r["outcome"] for r in rows] == ["merged"] and not rows[0]["collision"]
    solution = out / "commonroad" / "solution.xml"
    assert solution.is_file() and (out / "commonroad" / "scenario.xml").is_file()
    code, stdout, err = run(["check", str(solution)], capsys)
    assert code == 0, (stdout, err)
    assert "collision-free" in stdout and "feasible" in stdout and "accepted" in stdout
    code, stdout, err = run(["check", str(tmp_path / "none.xml")], capsys)
    assert_one_line_error(code, stdout, err)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["simulate", "gap", "--traffic", "tram"], "--traffic"),
        (["simulate", "--commonroad", "missing.xml"], "--commonroad"),
    ],
)
def test_simulate_traffic_and_commonroad_errors(argv, needle, capsys):
    code, out, err = run(argv, capsys)
    assert_one_line_error(code, out, err)
    assert needle in err


@pytest.mark.parametrize(
    "argv,module,needle",
    [
        (
            ["--animate", "no_traffic@0", "--log", "{tmp}/x.mcap"],
            "foxglove",
            "--log needs the 'viz'",
        ),
        (["--traffic", "sumo"], "libsumo", "traffic 'sumo' needs the 'sumo' extra"),
    ],
)
def test_a_missing_extra_is_found_before_the_run(argv, module, needle, tmp_path, monkeypatch,
                                                 capsys):  # fmt: skip
    """Without the extra a run needs (its module not importable), the command stops at once
    with one line naming the extra and how to install it — before any episode ran."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == module else real(name, *a))  # fmt: skip
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code, _, err = run(["simulate", "no_traffic:duration=5", "--seeds", "1", "--out",
                        str(tmp_path / "o"), *argv], capsys)  # fmt: skip
    assert code == 2 and needle in err and "pip install 'cavplan[" in err
    assert not (tmp_path / "o" / "summary.json").exists()
