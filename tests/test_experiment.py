"""`cavplan experiment paper`: the comparison against hand-computed rows, and the whole run."""

from __future__ import annotations

import json

import pytest

from cavplan.cli import main
from cavplan.studies import experiment as ex


def _row(fig, cat, t_pga, d_lane=0.3, jerk=0.2, peak=0.4, stop=0.0, collision=False):
    return {"figure": fig, "category": cat, "t_pga": t_pga, "min_d_lane": d_lane,
            "p95_abs_jerk": jerk, "max_abs_jerk": peak, "stop_time": stop,
            "collision": collision, "outcome": "merged"}  # fmt: skip


def test_compare_against_hand_computed_values():
    rows = [
        _row("fig3_fig4", "no_traffic", 20.0, 0.5), _row("fig3_fig4", "no_traffic", 20.1, 0.4),
        _row("fig3_fig4", "before", 20.0), _row("fig3_fig4", "before", 20.3),
        _row("fig3_fig4", "behind", 23.0), _row("fig3_fig4", "behind", 25.5, 0.15),
        _row("fig3_fig4", "stop", 30.0, stop=3.0, jerk=0.6, peak=1.1),
        _row("fig3_fig4", "stop", 31.2, stop=4.0),
        _row("fig3_fig4", "gap", 21.0),
        _row("fig5", "gap", 20.5), _row("fig5", "gap", 20.8), _row("fig5", "gap", 22.0),
        _row("fig6", "turn_off", 22.0), _row("fig6", "turn_off", 25.0),
    ]  # fmt: skip
    m = ex.compare(rows)
    assert m["t_free_s"] == pytest.approx(20.05)
    assert m["spread_no_traffic_s"] == pytest.approx(0.1)
    assert m["spread_before_s"] == pytest.approx(0.3)
    assert m["spread_behind_s"] == pytest.approx(2.5)
    assert m["spread_stop_s"] == pytest.approx(1.2)
    assert m["d_lane_worst_m"] == pytest.approx(0.15)
    # class 1: t_f ≤ 20.05 + 0.75 = 20.8 → 20.5 and 20.8; class 2: 22.0
    assert m["gap_class_sizes"] == (2, 1)
    assert m["spread_gap_class1_s"] == pytest.approx(0.3)
    assert m["spread_turn_off_s"] == pytest.approx(3.0)
    # examples stop, gap, behind (the first of each): p95 0.6 (stop), peak 1.1 (stop)
    assert m["jerk_typical_max"] == pytest.approx(0.6)
    assert m["jerk_peak_max"] == pytest.approx(1.1)
    assert m["episodes"] == len(rows) and m["collisions"] == 0
    labels = [r[0] for r in ex.table_rows(m)]
    assert len(labels) == len(ex.LABELS)


def test_jobs_cover_the_paper_figures():
    jobs = ex.jobs()
    figs = [f for f, _, _ in jobs]
    assert figs.count("fig3_fig4") == 15 and figs.count("fig5") == 9 and figs.count("fig6") == 6
    leads = [s.vehicles[0].t_merge for f, s, _ in jobs if f == "fig5"]
    assert leads == sorted(leads, reverse=True)  # front vehicle further ahead each time


def test_experiment_paper_runs_and_writes_the_report(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["experiment", "paper", "--out", str(tmp_path), "--json"])
    assert e.value.code == 0
    doc = json.loads(capsys.readouterr().out)
    m = doc["measured"]
    assert m["episodes"] == 30 and m["collisions"] == 0 and m["merged"] == 30
    assert m["d_lane_worst_m"] > 0.0
    assert m["spread_behind_s"] > m["spread_no_traffic_s"]
    for name in ("fig3_d_lane.png", "fig4_st.png", "fig5_gap_classes.png", "fig6_st.png",
                 "fig7_v_a_jerk.png", "report.md", "experiment.json"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 500, name
    assert (
        "| Fig. 4: t_f spread behind another [s] | 1.65 |" in (tmp_path / "report.md").read_text()
    )


def test_unknown_experiment_exits_with_code_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["experiment", "nonsense"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "unknown experiment" in err
