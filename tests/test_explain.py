"""`cavplan explain`: a campaign job replayed, its cycles above the comfort bound found and
judged against an independent run of the same job."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cavplan.cli import main
from cavplan.metrics.episode import FAIL_SAFE
from cavplan.studies import campaign as cm
from cavplan.studies.explain import explain_job, markdown

# Episode 1256 of seed 0 (ghost): the CAV's view contradicts L_ext 1.1 m before the line at
# 3.6 m/s, when even the emergency brake would end in the lane; its merges on L_ego alone leave
# the bound (up to 2.8 m/s³) in five cycles.
EPISODE = 1256


@pytest.fixture(scope="module")
def explained():
    return explain_job(0, EPISODE, "full")


def test_the_cycles_found_are_those_the_campaign_row_counts(explained):
    """An independent run of the job (cm.run_job) gives the row; the explanation's cycles are
    exactly those of that episode above the bound, and their maximum is the row's figure."""
    job, kept, planner = explained
    row = cm.run_job((0, EPISODE, "full"))
    assert job.planned_jerk_max_nominal == pytest.approx(row["planned_jerk_max_nominal"])
    bound = planner.config.limits.jerk_max
    if row["planned_jerk_max_nominal"] <= bound + 1e-6:
        pytest.skip("the episode no longer leaves the bound on this code")
    assert job.cycles, "a row above the bound must have a cycle above it"
    assert job.unmatched == 0
    assert max(c.jerk_next for c in job.cycles) == pytest.approx(row["planned_jerk_max_nominal"])
    assert all(c.jerk_next > bound and c.behavior not in FAIL_SAFE for c in job.cycles)
    assert all(c.replay_matches for c in job.cycles)
    assert len(kept) == 1 and kept[0].candidates


def test_no_comfortable_candidate_was_valid_where_the_bound_was_left(explained):
    """Algorithm 1 with the comfort bound searches every class with I >= 1 first: a cycle that
    left the bound without being risk-relaxed had no candidate within it that passed S_C and
    the risk constraint. Checked on the replayed candidate sets, recomputed here from the
    trajectories' jerk."""
    job, kept, planner = explained
    bound = planner.config.limits.jerk_max
    for c in job.cycles:
        if not c.risk_relaxed:
            assert c.jerk_relaxed
            assert c.comfortable_status.get("feasible", 0) == 0
            if c.comfortable_min_p_risk is not None:
                assert c.comfortable_min_p_risk > c.p_risk_max
    res = kept[0]
    comfy = sum(
        int(np.sum(np.max(np.abs(s.trajectories.j), axis=1) <= bound + 1e-9))
        for s in res.candidates
        if s.bounded and s.importance.size and s.importance[0] >= 1
    )
    assert comfy == job.cycles[0].comfortable
    first = [s for s in res.candidates if s.bounded and s.importance.size
             and s.importance[0] >= 1]  # fmt: skip
    least = min(
        float(np.max(np.abs(s.trajectories.j[k])))
        for s in first
        for k in np.flatnonzero(np.isin(s.status, ("feasible", "risk", "jerk")))
    )
    assert job.cycles[0].least_jerk == pytest.approx(least)
    # nothing that passed S_C and the risk constraint was within the bound
    for s in first:
        ok = s.status == "feasible"
        assert not np.any(np.max(np.abs(s.trajectories.j[ok]), axis=1) <= bound + 1e-9)


def test_markdown_has_a_row_per_cycle(explained):
    job = explained[0]
    md = markdown([job])
    rows = [ln for ln in md.splitlines() if ln.startswith(f"| {EPISODE} |")]
    assert len(rows) == len(job.cycles)
    assert all(ln.count("|") == md.splitlines()[0].count("|") for ln in rows)


def test_explain_from_a_results_file(tmp_path, capsys):
    """--from takes the episodes whose rows are above the bound, and only those."""
    src = tmp_path / "camp"
    src.mkdir()
    common = {"seed": 0, "code": "x", "sampler": cm.SAMPLER}
    rows = [
        {"index": EPISODE, "planner": "full", "planned_jerk_max_nominal": 2.8, **common},
        {"index": 3, "planner": "full", "planned_jerk_max_nominal": 1.2, **common},
        {"index": 4, "planner": "oracle", "planned_jerk_max_nominal": 9.0, **common},
        # another sampler version draws other episodes: not replayed
        {"index": 5, "planner": "full", "planned_jerk_max_nominal": 9.0, **common,
         "sampler": cm.SAMPLER - 1},
    ]  # fmt: skip
    (src / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "ex"
    with pytest.raises(SystemExit) as e:
        main(["explain", "--from", str(src), "--out", str(out), "--json"])
    assert e.value.code == 0
    cap = capsys.readouterr()
    data = json.loads(cap.out)
    assert [j["index"] for j in data["jobs"]] == [EPISODE]
    assert "replayed on" in cap.err  # the rows' code is not the installed one
    md = (out / "explain.md").read_text()
    assert md.count(f"| {EPISODE} |") >= 2  # its verdict, and a row per cycle above the bound
    (v,) = data["verdicts"]
    assert v["index"] == EPISODE and v["cycles"] == len(data["jobs"][0]["cycles"])
    assert f"1 episodes above the bound ({data['jerk_max']:g} m/s³" in md
    assert (out / f"st-{EPISODE}.png").stat().st_size > 0


def test_explain_from_results_without_a_violation(tmp_path, capsys):
    """Rows of the planner within the bound: nothing to replay (exit 0). No row of the
    planner and seed asked for (a wrong --planner or --seed): exit 2 naming what is there."""
    from cavplan.studies import campaign as cm

    row = {"index": 1, "planner": "full", "seed": 0, "sampler": cm.SAMPLER,
           "planned_jerk_max_nominal": 1.0}  # fmt: skip
    (tmp_path / "results.jsonl").write_text(json.dumps(row) + "\n")
    with pytest.raises(SystemExit) as e:
        main(["explain", "--from", str(tmp_path), "--out", str(tmp_path / "o")])
    assert e.value.code == 0
    assert "none of the 1 full episodes of seed 0" in capsys.readouterr().out
    for argv in (["--planner", "oracle"], ["--seed", "3"]):
        with pytest.raises(SystemExit) as e:
            main(["explain", "--from", str(tmp_path), "--out", str(tmp_path / "o"), *argv])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "present: 'full' (seed 0)" in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["explain"], "INDICES or --from"),
        (["explain", "1", "--from", "."], "INDICES or --from"),
        (["explain", "1,x"], "INDICES"),
        (["explain", "1,-3"], "INDICES"),
        (["explain", "1", "--planner", "telepathy"], "--planner"),
        (["explain", "--from", "/nonexistent/dir"], "--from"),
    ],
)
def test_bad_explain_arguments(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and len(err.strip().splitlines()) == 1
