"""The paired comparison of a campaign (:mod:`cavplan.studies.report`) against
hand-computed rows and the delta method, and `cavplan campaign --report` on written rows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cavplan.cli import main
from cavplan.studies import campaign as cm
from cavplan.studies import report as cr


def _row(index, planner, t, fault="none", code=None, **kw):
    row = {k: None for k in cm.KEEP}
    ctx = None if t is None else t - 5.0
    row.update(outcome="merged", collision=False, t_pga=t, t_pga_context=ctx,
               min_d_lane=0.5, max_abs_jerk=1.0, p95_abs_jerk=0.5, planned_jerk_max=1.0,
               planned_jerk_max_all=1.0, planned_jerk_max_nominal=1.0, fail_safe_cycles=0,
               jerk_relaxed_cycles=0, emergency_cycles=0, risk_relaxed_cycles=0,
               plan_p99_ms=3.0, p_rel_min=1.0, wall_s=1.0, index=index, seed=0,
               sampler=cm.SAMPLER, code=code or cm.code_fingerprint(), planner=planner,
               fault=fault, vehicles=1, loss=0.0)  # fmt: skip
    row.update(kw)
    return row


def test_paired_ratio_against_hand_computed_rows():
    """full (22, 33, 11) s against the oracle's (20, 30, 10) s: ratio 66/60 = 1.1 in every
    episode, so every bootstrap resample gives 1.1; excess (2, 3, 1) s."""
    rows = [_row(i, "full", t) for i, t in enumerate((22.0, 33.0, 11.0))]
    rows += [_row(i, "oracle", t) for i, t in enumerate((20.0, 30.0, 10.0))]
    rows.append(_row(3, "full", None, outcome="timeout"))  # no PGA: not paired
    r = cr.paired_ratio(rows, "full", "oracle")
    assert r["episodes"] == 3
    assert r["ratio_of_means"] == pytest.approx(1.1)
    assert r["ci95"] == pytest.approx((1.1, 1.1))
    assert r["excess_mean"] == pytest.approx(2.0) and r["excess_sd"] == pytest.approx(1.0)
    assert r["excess_se"] == pytest.approx(1 / np.sqrt(3)) and r["excess_median"] == 2.0
    assert r["share_slower"] == 0.0
    assert cr.paired_ratio(rows, "full", "creeper") is None
    one = cr.paired_ratio(rows[:1] + rows[3:4], "full", "oracle")
    assert one["episodes"] == 1 and one["ci95"] is None and one["excess_se"] is None
    ctx = cr.paired_ratio(rows, "full", "oracle", key="t_pga_context")
    assert ctx["ratio_of_means"] == pytest.approx(51 / 45)


def test_bootstrap_interval_matches_the_delta_method():
    """400 random episodes: the bootstrap 95 % interval of the ratio of means has the width
    of the delta method's ±1.96 SE (within 15 %) and contains the estimate."""
    rng = np.random.default_rng(3)
    b = rng.uniform(15.0, 35.0, 400)
    a = 1.1 * b + rng.normal(0.0, 3.0, 400)
    rows = [_row(i, "full", x) for i, x in enumerate(a)]
    rows += [_row(i, "oracle", y) for i, y in enumerate(b)]
    r = cr.paired_ratio(rows, "full", "oracle")
    q = a.mean() / b.mean()
    se = np.std(a - q * b, ddof=1) / (np.sqrt(len(a)) * b.mean())  # delta method
    lo, hi = r["ci95"]
    assert lo < r["ratio_of_means"] < hi
    assert hi - lo == pytest.approx(2 * 1.96 * se, rel=0.15)
    assert r["share_slower"] == pytest.approx(np.mean(a - b > 5.0))


def test_complete_keeps_the_episodes_every_planner_ran():
    rows = [_row(0, "full", 20.0), _row(0, "oracle", 19.0), _row(1, "full", 21.0)]
    assert {(r["index"], r["planner"]) for r in cr.complete(rows)} == {(0, "full"), (0, "oracle")}
    assert len(cr.complete(rows, ["full"])) == 2


def test_fault_table_counts_per_class():
    rows = [
        _row(0, "full", 22.0, "ghost", planned_jerk_max_all=3.0, p_rel_min=0.2),
        _row(1, "full", 24.0, "ghost", planned_jerk_max_nominal=1.6, planned_jerk_max_all=1.6,
             risk_relaxed_cycles=4),
        _row(2, "full", 20.0, "none", collision=True),
    ]  # fmt: skip
    rows += [_row(i, "oracle", 20.0, f) for i, f in enumerate(("ghost", "ghost", "none"))]
    table = {t["fault"]: t for t in cr.fault_table(rows, "full", "oracle")}
    assert list(table) == ["ghost", "none"]  # most episodes first
    g = table["ghost"]
    assert g["episodes"] == 2 and g["jerk_over"] == 1 and g["jerk_over_all"] == 2
    assert g["risk_relaxed"] == 1 and g["p_rel_low"] == 1 and g["collisions"] == 0
    assert g["ratio"]["ratio_of_means"] == pytest.approx(46 / 40)
    assert table["none"]["collisions"] == 1
    md = cr.report_markdown(rows)
    assert "| ghost | 2 | 0 | 2 | 23.00 | 20.00 | 1.150 |" in md
    assert "| none | 1 | 1 | 1 | 20.00 | 20.00 | 1.000 | — |" in md  # one episode: no interval


def _write(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_report_aggregates_the_complete_episodes_without_running(tmp_path, capsys):
    rows = [_row(i, p, 20.0 + i + (p == "full")) for i in range(3) for p in ("full", "oracle")]
    rows.append(_row(3, "full", 30.0))  # oracle missing: left out
    _write(tmp_path / "results.jsonl", rows)
    with pytest.raises(SystemExit) as e:
        main(["campaign", "--report", "--out", str(tmp_path), "--json"])
    assert e.value.code == 0
    s = json.loads(capsys.readouterr().out)
    assert s["ran_now"] == 0 and s["episodes"] == 3 and list(s["planners"]) == ["full", "oracle"]
    assert s["planners"]["full"]["t_pga_mean"] == pytest.approx(22.0)
    assert s["ratios"]["full/oracle"]["ratio_of_means"] == pytest.approx(66 / 63)
    md = (tmp_path / "report" / "report.md").read_text()
    assert not (tmp_path / "report.md").exists()  # a run's own files are left alone
    assert "3 complete episodes" in md and "| full/oracle | start | 3 | 1.0476 |" in md
    assert len(cm.load_results(tmp_path / "results.jsonl")) == 7  # nothing ran


def test_report_counts_a_job_written_twice_once_with_its_last_row(tmp_path, capsys):
    """Two processes that appended to one file (or rows concatenated by hand): episode 0 of
    ``full`` is there twice, at 40 s and then at 22 s. The report sees 2 episodes and full's
    mean (22 + 23) / 2 = 22.5 s, not three rows with a mean of 85/3 s."""
    rows = [_row(0, "full", 40.0)]
    rows += [_row(i, p, 20.0 + i + 2 * (p == "full")) for i in range(2) for p in ("full", "oracle")]
    _write(tmp_path / "results.jsonl", rows)
    with pytest.raises(SystemExit) as e:
        main(["campaign", "--report", "--out", str(tmp_path), "--json"])
    assert e.value.code == 0
    s = json.loads(capsys.readouterr().out)
    assert s["episodes"] == 2 and s["planners"]["full"]["episodes"] == 2
    assert s["planners"]["full"]["t_pga_mean"] == pytest.approx(22.5)
    assert s["ratios"]["full/oracle"]["ratio_of_means"] == pytest.approx(45 / 41)
    assert [r["t_pga"] for r in cm.unique_rows(rows)] == [22.0, 20.0, 23.0, 21.0]


def test_report_of_other_code_and_its_errors(tmp_path, capsys):
    rows = [_row(0, p, 20.0, code="aaaaaaaaaaaa") for p in ("full", "oracle")]
    _write(tmp_path / "results.jsonl", rows)
    with pytest.raises(SystemExit) as e:  # the only code present
        main(["campaign", "--report", "--out", str(tmp_path), "--json"])
    assert e.value.code == 0 and json.loads(capsys.readouterr().out)["code"] == "aaaaaaaaaaaa"
    _write(tmp_path / "results.jsonl", [*rows, _row(1, "full", 21.0, code="bbbbbbbbbbbb")])
    for argv, needle in (
        (["--report"], "--code"),
        (["--report", "--code", "cccccccccccc"], "present: aaaaaaaaaaaa, bbbbbbbbbbbb"),
        (["--report", "--code", "bbbbbbbbbbbb", "--planners", "full,oracle"], "every planner"),
        (["--code", "aaaaaaaaaaaa"], "--report"),
        (["--report", "--seed", "9"], "no rows of seed 9"),
    ):
        with pytest.raises(SystemExit) as e:
            main(["campaign", "--out", str(tmp_path), *argv])
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.startswith("error:") and needle in err, (argv, err)
    with pytest.raises(SystemExit) as e:
        main(["campaign", "--report", "--out", str(tmp_path), "--code", "bbbbbbbbbbbb"])
    assert e.value.code == 0
    assert "1 complete episodes" in (tmp_path / "report" / "report.md").read_text()
    with pytest.raises(SystemExit) as e:
        main(["campaign", "--report", "--out", str(tmp_path / "nowhere")])
    assert e.value.code == 2 and "results.jsonl is missing" in capsys.readouterr().err


def test_report_table_is_not_cut_in_a_pipe(tmp_path, capsys, monkeypatch):
    """Printed to a pipe, the table keeps the planner/fault class names whole."""
    monkeypatch.delenv("COLUMNS", raising=False)
    rows = [_row(0, p, 20.0, "latency_spikes") for p in ("full", "oracle")]
    _write(tmp_path / "results.jsonl", rows)
    with pytest.raises(SystemExit) as e:
        main(["campaign", "--report", "--out", str(tmp_path)])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "full/latency_spikes" in out and "[0.000, 0.975]" in out


def test_progress_log_lines_and_time_to_go(capsys):
    """Plain progress lines for a log: at most one per interval and one after the last job;
    the time to go from this run's rate (7 jobs in 150 s → the 1 left takes 150/7 s more)."""
    from cavplan.cli.campaign import ProgressLog

    now = [0.0]
    log = ProgressLog(total=10, done=2, every_s=60.0, clock=lambda: now[0])
    lines = []
    for t in (30.0, 59.0, 90.0, 120.0, 130.0, 140.0, 150.0, 160.0):
        now[0] = t
        lines.append(log.row())
    assert [x is not None for x in lines] == [False, False, True, False, False, False, True, True]
    assert lines[2] == "campaign: 5/10 jobs, 0:01:30 elapsed, 0:02:30 to go (2.0 jobs/min)"
    assert lines[6] == "campaign: 9/10 jobs, 0:02:30 elapsed, 0:00:21 to go (2.8 jobs/min)"
    assert lines[-1].startswith("campaign: 10/10 jobs, 0:02:40 elapsed, 0:00:00 to go")
    assert capsys.readouterr().err.count("campaign: ") == 3


def test_run_report_compares_the_planners_of_the_run(tmp_path, capsys):
    """A run's report.md pairs the planners it was asked for, on all their episodes, even if
    OUT holds rows of another planner for some of them (nothing is left to run here)."""
    rows = [_row(i, p, 20.0 + i) for i in range(3) for p in ("full", "ego_only")]
    rows.append(_row(0, "oracle", 19.0))
    _write(tmp_path / "results.jsonl", rows)
    argv = ["campaign", "--episodes", "3", "--workers", "1", "--out", str(tmp_path),
            "--planners", "full,ego_only", "--json"]  # fmt: skip
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0 and json.loads(capsys.readouterr().out)["ran_now"] == 0
    md = (tmp_path / "report.md").read_text()
    assert md.startswith("# Paired comparison: 3 complete episodes (full, ego_only)")


def test_incidents_list_collisions_and_episodes_without_a_merge():
    """Collisions and outcomes other than "merged" are listed by planner, then episode, with
    counts; a campaign without any says so."""
    rows = [_row(i, p, 20.0) for i in range(4) for p in ("full", "oracle")]
    rows[6] = _row(3, "full", None, "missing", outcome="collision", collision=True,
                   collision_with="target0", risk_relaxed_cycles=32)  # fmt: skip
    rows[2] = _row(1, "full", None, "ghost", outcome="stopped")
    rows[5] = _row(2, "oracle", None, outcome="timeout")
    got = [(r["planner"], r["index"]) for r in cr.incidents(rows)]
    assert got == [("full", 1), ("full", 3), ("oracle", 2)]
    text = cr.report_markdown(rows)
    assert "full: 1 stopped; full: 1 collision; oracle: 1 timeout." in text
    assert "| full | 3 | missing | collision | target0 | 32 | 0 | 0 |" in text
    clean = cr.report_markdown([_row(i, p, 20.0) for i in range(2) for p in ("full", "oracle")])
    assert "None: every planner merged in every episode" in clean


def test_fallback_table_against_hand_counted_rows():
    """full: 4 episodes, two with fall-back cycles (one new-style count, one old), one of them
    above the bound; one row without any counts is reported as unknown, not as unaffected."""
    rows = [
        _row(0, "full", 20.0),
        _row(1, "full", 20.0, fallback_cycles=2, planned_jerk_max_nominal=3.0),
        _row(2, "full", 20.0, emergency_cycles=1),
        {**_row(3, "full", 20.0), "jerk_relaxed_cycles": None, "risk_relaxed_cycles": None,
         "emergency_cycles": None},
        _row(0, "oracle", 18.0),
    ]  # fmt: skip
    t = {r["planner"]: r for r in cr.fallback_table(rows)}
    assert t["full"] == {"planner": "full", "episodes": 4, "known": 3, "first_pass_failed": 2,
                         "jerk_over": 1, "jerk_over_all_rows": 1}  # fmt: skip
    assert t["oracle"]["first_pass_failed"] == 0
    md = cr.report_markdown(rows[:3] + [_row(i, "oracle", 18.0) for i in range(3)])
    assert "## Fall-back passes" in md and "| full | 3 | 2 | 1 | 1 |" in md


def _cycle(t, past_pnr=True, least_jerk=4.0, risk=None):
    return {"t": t, "past_pnr": past_pnr, "least_jerk": least_jerk,
            "comfortable_min_p_risk": risk, "p_risk_max": 0.05}  # fmt: skip


def _job(index, cycles, fault="ghost", start=10.0):
    return {"index": index, "fault": fault, "fault_start": start, "cycles": cycles}


def test_job_verdict_against_hand_made_cycles():
    """Committed after the fault only if every cycle above the bound is past the PNR and at or
    after the fault's start; the bound is out of reach if the first such cycle's least S_C-valid
    jerk is above it (or nothing passed S_C)."""
    from cavplan.studies.explain import job_verdict

    v = job_verdict(_job(1, [_cycle(10.0), _cycle(10.1, least_jerk=1.0)]), 1.5)
    assert v["committed_after_fault"] and v["out_of_reach"] and v["cycles"] == 2
    assert not job_verdict(_job(2, [_cycle(9.9)]), 1.5)["committed_after_fault"]  # before it
    assert not job_verdict(_job(3, [_cycle(11.0), _cycle(11.1, past_pnr=False)]), 1.5)[
        "committed_after_fault"
    ]
    assert not job_verdict(_job(4, [_cycle(11.0)], fault="none", start=None), 1.5)[
        "committed_after_fault"
    ]
    v = job_verdict(_job(5, [_cycle(11.0, least_jerk=0.6, risk=0.56)]), 1.5)
    assert not v["out_of_reach"] and v["risk_needed"] == 0.56
    assert job_verdict(_job(6, [_cycle(11.0, least_jerk=None)]), 1.5)["out_of_reach"]
    assert not job_verdict(_job(7, []), 1.5)["committed_after_fault"]


def test_sensor_noise_begins_with_the_episode():
    """Noise ×5 acts from t = 0 (whatever the scenario's fault_start), the MEC's and the
    link's faults at their start, no fault never: a committed cycle of a noise episode counts
    as after its fault."""
    from cavplan.studies.explain import fault_began, job_verdict

    assert fault_began("noise5", 12.0) == 0.0
    assert fault_began("ghost", 12.0) == 12.0 and fault_began("none", 12.0) is None
    job = _job(8, [_cycle(3.0)], fault="noise5", start=fault_began("noise5", 12.0))
    assert job_verdict(job, 1.5)["committed_after_fault"]


def test_explained_lines_count_the_replayed_episodes_of_the_rows():
    """Rows: full episodes 0-3, 1 and 2 above the bound (3 is above it but incomplete: no
    oracle row); explain.json replayed 1 (committed, out of reach) and 9 (not in the rows)."""
    rows = [_row(i, p, 20.0, planned_jerk_max_nominal=3.0 if i in (1, 2) else 1.0)
            for i in range(3) for p in ("full", "oracle")]  # fmt: skip
    rows.append(_row(3, "full", 20.0, planned_jerk_max_nominal=3.0))
    explained = {"planner": "full", "code": cm.code_fingerprint(), "jerk_max": 1.5,
                 "jobs": [_job(1, [_cycle(11.0)]), _job(9, [_cycle(11.0)])]}  # fmt: skip
    text = "\n".join(cr.explained_lines(rows, explained))
    assert "1 of the 2 full episodes above the bound; in 1 of them" in text
    assert "in 1 no candidate that passes S_C" in text
    assert "Not replayed: 2 (run" in text and "other code" not in text
    other = {**explained, "code": "0123456789ab"}
    assert "the replay ran on other code" in "\n".join(cr.explained_lines(rows, other))
    seed9 = "\n".join(cr.explained_lines(rows, {**explained, "seed": 9}))
    assert "of seed 9, the rows of seed 0: left out" in seed9 and "Replayed" not in seed9
    md = cr.report_markdown(rows, explained=explained)
    assert md.index("## Fall-back passes") < md.index("Replayed with `cavplan explain`")


def test_report_reads_explain_json_and_notes_a_broken_one(tmp_path, capsys):
    code = cm.code_fingerprint()
    rows = [_row(i, p, 20.0, planned_jerk_max_nominal=3.0 if i == 1 else 1.0, code=code)
            for i in range(2) for p in ("full", "oracle")]  # fmt: skip
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    argv = ["campaign", "--report", "--out", str(tmp_path), "--code", code]
    explained = {"planner": "full", "code": code, "jobs": [_job(1, [_cycle(11.0)])]}
    (tmp_path / "explain.json").write_text(json.dumps(explained))
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    assert (
        "1 of the 1 full episodes above the bound"
        in (tmp_path / "report" / "report.md").read_text()
    )
    capsys.readouterr()
    (tmp_path / "explain.json").write_text(json.dumps({"jobs": [{"index": 1}]}))
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    err = capsys.readouterr().err
    assert "is not a readable explain.json" in err and "Traceback" not in err
    assert "Replayed with" not in (tmp_path / "report" / "report.md").read_text()
