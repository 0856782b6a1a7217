"""`cavplan bench campaign`: the same campaign jobs on 1 and on 2 local workers, timed after
a warm-up, and the speed-up (the machinery; the figure itself is measured alone)."""

from __future__ import annotations

import json

import pytest

from cavplan.cli import main


def test_bench_campaign_times_the_same_jobs_on_each_worker_count(capsys):
    with pytest.raises(SystemExit) as e:
        main(["bench", "campaign", "--episodes", "2", "--workers", "1,2", "--planners",
              "creeper", "--json"])  # fmt: skip
    assert e.value.code == 0
    out = json.loads(capsys.readouterr().out)
    one, two = out["cases"]
    assert (one["workers"], two["workers"]) == (1, 2)
    assert one["jobs"] == two["jobs"] == 2  # the warm-up job is not among them
    for c in out["cases"]:
        assert c["jobs_per_min"] == pytest.approx(60 * c["jobs"] / c["wall_s"])
        # the jobs' own times fit in the wall time of the workers
        assert 0 < c["job_wall_s_sum"] <= c["workers"] * c["wall_s"] * 1.01
        assert c["utilisation"] == pytest.approx(c["job_wall_s_sum"] / (c["workers"] * c["wall_s"]))
    assert one["speedup"] == 1.0
    assert out["speedup"] == pytest.approx(two["jobs_per_min"] / one["jobs_per_min"])
    assert out["planners"] == ["creeper"] and out["target_speedup"] == 1.8


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--workers", "1,x"], "--workers"),
        (["--workers", "0"], "--workers"),
        (["--workers", "2,2"], "--workers"),
        (["--planners", "full,full"], "--planners"),
        (["--planners", "telepathy"], "--planners"),
        (["--episodes", "0"], "--episodes"),
    ],
)
def test_bench_campaign_bad_arguments(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(["bench", "campaign", *argv])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error:") and needle in err
