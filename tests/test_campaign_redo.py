"""`cavplan campaign --redo-from`: the jobs of a base campaign whose first pass failed are run
again on the installed code, and the report patches them into the base's episodes."""

from __future__ import annotations

import json

import pytest

from cavplan.cli import main
from cavplan.studies import campaign as cm
from test_campaign_report import _row


def test_first_pass_failed_reads_the_fallback_counts():
    assert not cm.first_pass_failed(_row(0, "full", 20.0))
    for k in cm.FALLBACK_COUNTS:  # rows of code before fallback_cycles
        assert cm.first_pass_failed(_row(0, "full", 20.0, **{k: 2}))
    # fallback_cycles counts every such cycle (the second chance shows in no other count)
    assert cm.first_pass_failed(_row(0, "full", 20.0, fallback_cycles=1))
    assert not cm.first_pass_failed(_row(0, "full", 20.0, fallback_cycles=0))
    with pytest.raises(ValueError, match="no fall-back counts"):
        cm.first_pass_failed({"index": 0, "planner": "full"})


def test_patched_replaces_only_the_redone_rows():
    base = [_row(0, "full", 20.0), _row(0, "oracle", 18.0), _row(1, "full", 30.0)]
    redo = [_row(1, "full", 25.0, code="new"), _row(7, "full", 1.0, code="new")]
    out = cm.patched(base, redo)
    assert [(r["index"], r["planner"], r["t_pga"]) for r in out] == [
        (0, "full", 20.0), (0, "oracle", 18.0), (1, "full", 25.0)
    ]  # fmt: skip
    assert out[2]["code"] == "new" and out[0]["code"] == base[0]["code"]


def _base(tmp_path):
    """Episodes 0–2 × full of code "base"; in episode 1 the first pass failed."""
    d = tmp_path / "base"
    d.mkdir()
    rows = [_row(i, "full", 20.0 + i, code="base", emergency_cycles=int(i == 1))
            for i in range(3)]  # fmt: skip
    (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return d


def _main(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    cap = capsys.readouterr()
    return e.value.code, cap


def test_redo_runs_only_the_failed_jobs_and_the_report_patches_them(tmp_path, capsys):
    base, out = _base(tmp_path), tmp_path / "redo"
    code, cap = _main(["campaign", "--redo-from", str(base), "--out", str(out), "--workers",
                       "1"], capsys)  # fmt: skip
    assert code == 0, cap.err
    rows = cm.load_results(out / "results.jsonl")
    assert [(r["index"], r["planner"], r["code"]) for r in rows] == [
        (1, "full", cm.code_fingerprint())
    ]
    # a rerun has nothing left to do
    code, cap = _main(["campaign", "--redo-from", str(base), "--out", str(out), "--workers",
                       "1"], capsys)  # fmt: skip
    assert code == 0 and "0 run now" in cap.out
    code, cap = _main(["campaign", "--report", "--redo-from", str(base), "--out", str(out),
                       "--json"], capsys)  # fmt: skip
    assert code == 0, cap.err
    s = json.loads(cap.out)
    assert s["episodes"] == 3 and s["redone"] == 1
    assert s["code"] == f"base+{cm.code_fingerprint()}"
    assert rows[0]["t_pga"] is not None  # episode 1 merges
    t_mean = (20.0 + rows[0]["t_pga"] + 22.0) / 3  # the redone row replaced the base's 21 s
    assert s["planners"]["full"]["t_pga_mean"] == pytest.approx(t_mean)
    assert (out / "report" / "table.md").is_file()


def test_a_redo_with_nothing_to_redo_reports_the_base(tmp_path, capsys):
    """No base row failed its first pass: the redo runs nothing and writes no rows; its
    --report is the base's figures (full's mean t_PGA (20 + 21 + 22) / 3 = 21 s)."""
    base, out = tmp_path / "base", tmp_path / "redo"
    base.mkdir()
    rows = [_row(i, "full", 20.0 + i, code="base") for i in range(3)]
    (base / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    code, cap = _main(["campaign", "--redo-from", str(base), "--out", str(out)], capsys)
    assert code == 0, cap.err
    assert "0 jobs whose first pass failed, 0 run now" in cap.out
    assert not (out / "results.jsonl").exists()
    code, cap = _main(["campaign", "--report", "--redo-from", str(base), "--out", str(out),
                       "--json"], capsys)  # fmt: skip
    assert code == 0, cap.err
    s = json.loads(cap.out)
    assert s["redone"] == 0 and s["episodes"] == 3
    assert s["planners"]["full"]["t_pga_mean"] == pytest.approx(21.0)


def test_redo_report_refuses_while_jobs_are_missing(tmp_path, capsys):
    base, out = _base(tmp_path), tmp_path / "redo"
    out.mkdir()
    (out / "results.jsonl").write_text(json.dumps(_row(0, "full", 19.0)) + "\n")
    code, cap = _main(["campaign", "--report", "--redo-from", str(base), "--out", str(out)],
                      capsys)  # fmt: skip
    assert code == 2 and "1 of the 1 jobs to redo have no row" in cap.err


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--out", "SAME"], "must differ"),
        (["--out", "NONE", "--report"], "no redo in"),
        (["--out", "NONE", "--code", "other"], "--code other"),
    ],
)
def test_bad_redo_arguments(tmp_path, capsys, extra, needle):
    base = _base(tmp_path)
    extra = [str(base) if x == "SAME" else str(tmp_path / "none") if x == "NONE" else x
             for x in extra]  # fmt: skip
    code, cap = _main(["campaign", "--redo-from", str(base), *extra], capsys)
    assert code == 2
    assert cap.err.startswith("error:") and needle in cap.err


def test_row_differences_leave_out_the_timing():
    a = _row(0, "full", 20.0, wall_s=1.0, plan_p99_ms=3.0, code="a")
    b = _row(0, "full", 20.0, wall_s=2.0, plan_p99_ms=4.0, code="b")
    assert cm.row_differences(a, b) == []
    assert cm.row_differences(a, {**b, "t_pga": 21.0, "collision": True}) == ["collision", "t_pga"]


def test_verify_sample_draws_only_jobs_left_alone():
    rows = [_row(i, "full", 20.0, risk_relaxed_cycles=int(i % 3 == 0)) for i in range(30)]
    s = cm.verify_sample(rows, 5, seed=1)
    assert len(s) == 5 and all(i % 3 != 0 for i, _ in s)
    assert s == cm.verify_sample(rows, 5, seed=1)
    assert len(cm.verify_sample(rows, 100)) == 20  # all there are


def test_verify_reruns_jobs_left_alone_and_a_difference_stops_the_report(tmp_path, capsys):
    """Episode 0's base row is a real one (run here), episode 2's is made up: the check finds
    the first identical and the second different, and the report refuses; with only the
    identical one it tabulates and says so."""
    base, out = _base(tmp_path), tmp_path / "redo"
    real = {**cm.run_job((0, 0, "full")), "code": "base"}
    rows = cm.load_results(base / "results.jsonl")
    rows[0] = real
    (base / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    code, cap = _main(["campaign", "--redo-from", str(base), "--out", str(out), "--workers",
                       "1", "--verify", "2"], capsys)  # fmt: skip
    assert code == 2 and "1 of 2 jobs the redo leaves alone differ" in cap.err
    assert "verify: 2 jobs left alone run again, 1 differ" in " ".join(cap.out.split())
    code, cap = _main(["campaign", "--report", "--redo-from", str(base), "--out", str(out)],
                      capsys)  # fmt: skip
    assert code == 2 and "1 of 2 verified jobs differ" in cap.err and "episode 2" in cap.err
    vpath = out / "verify" / "results.jsonl"
    kept = [r for r in cm.load_results(vpath) if r["index"] == 0]
    vpath.write_text("".join(json.dumps(r) + "\n" for r in kept))
    code, cap = _main(["campaign", "--report", "--redo-from", str(base), "--out", str(out),
                       "--json"], capsys)  # fmt: skip
    assert code == 0, cap.err
    assert json.loads(cap.out)["verified_identical"] == 1


def test_verify_needs_redo_from(capsys):
    code, cap = _main(["campaign", "--verify", "3"], capsys)
    assert code == 2 and "--verify goes with --redo-from" in cap.err


def test_verify_is_not_for_the_report(tmp_path, capsys):
    base = _base(tmp_path)
    code, cap = _main(["campaign", "--report", "--redo-from", str(base), "--out",
                       str(tmp_path / "o"), "--verify", "3"], capsys)  # fmt: skip
    assert code == 2 and "not with --report" in cap.err
