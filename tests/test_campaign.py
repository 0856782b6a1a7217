"""`cavplan campaign`: reproducible sampling, the Clopper–Pearson bound, aggregation against
hand-computed rows, and a small campaign on a local Dask cluster that resumes."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import pytest
from scipy.stats import beta, binom

from cavplan.cli import main
from cavplan.studies import campaign as cm
from cavplan.studies import runner as crun
from cavplan.studies import statistics as cst
from cavplan.studies.results import locked


def test_sampling_is_reproducible_and_varied():
    a = [cm.sample_scenario(7, i) for i in range(40)]
    b = [cm.sample_scenario(7, i) for i in range(40)]
    assert a == b
    assert cm.sample_scenario(8, 0) != a[0]
    assert len({len(s.vehicles) for s in a}) >= 3
    assert {s.mec_fault for s in a} >= {"none", "outage"}
    assert all(s.link.latency_min <= s.link.latency_max for s in a)


@pytest.mark.parametrize("k,n", [(0, 10), (3, 50), (10, 10), (1, 10000)])
def test_clopper_pearson_bounds_are_exact_binomial_tails(k, n):
    """At the bounds the binomial tail probabilities are 2.5 % (the defining property), and
    they are the beta quantiles of the textbook formula."""
    lo, hi = cst.clopper_pearson(k, n)
    assert lo == (0.0 if k == 0 else pytest.approx(beta.ppf(0.025, k, n - k + 1), rel=1e-9))
    assert hi == (1.0 if k == n else pytest.approx(beta.ppf(0.975, k + 1, n - k), rel=1e-9))
    if k > 0:
        assert binom.sf(k - 1, n, lo) == pytest.approx(0.025, rel=1e-6)
    else:
        assert lo == 0.0
    if k < n:
        assert binom.cdf(k, n, hi) == pytest.approx(0.025, rel=1e-6)
    else:
        assert hi == 1.0
    if (k, n) == (0, 10):
        assert hi == pytest.approx(1 - 0.025 ** (1 / 10))


def test_aggregate_against_hand_computed_rows():
    def row(p, f, coll, t, jerk):
        return {"planner": p, "fault": f, "collision": coll, "t_pga": t, "outcome": "merged",
                "max_abs_jerk": jerk, "p95_abs_jerk": jerk / 2, "min_d_lane": 0.5,
                "plan_p99_ms": 3.0}  # fmt: skip

    rows = [row("full", "none", False, 20.0, 1.0), row("full", "ghost", True, 22.0, 2.0),
            row("ego_only", "none", False, 25.0, 0.5)]  # fmt: skip
    agg = cst.aggregate(rows)
    full = agg["planners"]["full"]
    assert full["episodes"] == 2 and full["collisions"] == 1 and full["t_pga_mean"] == 21.0
    assert full["max_abs_jerk"] == 2.0 and full["collision_rate"] == 0.5
    assert agg["faults"]["full/ghost"]["collisions"] == 1
    assert agg["faults"]["ego_only/none"]["t_pga_mean"] == 25.0


def test_small_campaign_on_dask_resumes(tmp_path, capsys):
    """4 episodes × 2 planners on a 2-worker LocalCluster (loopback); the rerun with 5
    episodes runs only the 2 new jobs; every row is complete."""
    argv = ["campaign", "--episodes", "4", "--workers", "2", "--out", str(tmp_path),
            "--planners", "full,ego_only", "--json"]  # fmt: skip
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    s1 = json.loads(capsys.readouterr().out)
    assert s1["ran_now"] == 8
    rows = cm.load_results(tmp_path / "results.jsonl")
    assert sorted((r["index"], r["planner"]) for r in rows) == sorted(
        (i, p) for i in range(4) for p in ("full", "ego_only")
    )
    assert all(r["outcome"] in ("merged", "stopped", "timeout", "collision") for r in rows)
    with pytest.raises(SystemExit) as e:
        main([*argv[:2], "5", *argv[3:]])
    assert e.value.code == 0
    s2 = json.loads(capsys.readouterr().out)
    assert s2["ran_now"] == 2
    assert s2["planners"]["full"]["episodes"] == 5
    assert len(cm.load_results(tmp_path / "results.jsonl")) == 10


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["campaign", "--episodes", "0"], "--episodes"),
        (["campaign", "--planners", "telepathy"], "--planners"),
    ],
)
def test_bad_campaign_arguments(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err


def test_code_fingerprint_follows_the_sources_but_not_the_cli(tmp_path):
    import shutil

    src = Path(cm.__file__).resolve().parents[1]
    assert all((src / part).exists() for part in cm.FINGERPRINTED)  # (a renamed part: named)
    copies = {}
    for name, rel, text in (("same", None, None), ("cli", "cli/simulate.py", "# another CLI\n"),
                            ("results", "studies/results.py", "# another reader\n"),
                            ("planner", "planning/planner.py", "# another planner\n"),
                            ("model", "vehicle/model.py", "# another vehicle\n")):  # fmt: skip
        root = tmp_path / name
        shutil.copytree(src, root, ignore=shutil.ignore_patterns("__pycache__"))
        if rel:
            (root / rel).write_text(text)
        copies[name] = cm.code_fingerprint(root)
    assert copies["same"] == cm.code_fingerprint(src)
    assert copies["cli"] == copies["same"] == copies["results"]
    assert copies["planner"] != copies["same"] != copies["model"] != copies["planner"]


def test_rows_of_other_code_are_neither_resumed_nor_aggregated(tmp_path):
    """A row of (0, full) from other code is run again; a row of the current code is kept."""
    code = cm.code_fingerprint()
    base = {"index": 0, "seed": 0, "sampler": cm.SAMPLER, "fault": "none", "t_pga": 99.0}
    old = {**base, "planner": "full", "code": "000000000000", "outcome": "merged"}
    kept = {**base, "planner": "ego_only", "code": code, "outcome": "merged"}
    (tmp_path / "results.jsonl").write_text(json.dumps(old) + "\n" + json.dumps(kept) + "\n")
    rows, ran = crun.run_campaign(tmp_path, 1, 0, ("full", "ego_only"))
    assert ran == 1
    assert sorted(r["planner"] for r in rows) == ["ego_only", "full"]
    assert all(r["code"] == code for r in rows)
    assert next(r for r in rows if r["planner"] == "ego_only")["t_pga"] == 99.0
    assert len(cm.load_results(tmp_path / "results.jsonl")) == 3
    with pytest.raises(RuntimeError, match="differs"):
        cm.run_job((0, 0, "full", "000000000000"))


def test_a_second_campaign_on_the_same_results_is_refused(tmp_path, capsys):
    """While one campaign holds results.jsonl (its lock), another neither runs nor appends:
    run_campaign raises CampaignBusy, the CLI exits 2 before it starts a cluster. Once the
    first lets go, a run goes ahead."""
    import fcntl

    import cavplan.cli.campaign as cc

    def no_cluster(workers):
        raise AssertionError("a cluster was started")

    path = tmp_path / "results.jsonl"
    with path.open("a") as held, pytest.MonkeyPatch.context() as mp:
        mp.setattr(cc, "local_cluster", no_cluster)
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert locked(path)
        with pytest.raises(cm.CampaignBusy, match="another campaign"):
            crun.run_campaign(tmp_path, 1, 0, ("ego_only",))
        with pytest.raises(SystemExit) as e:
            main(["campaign", "--episodes", "1", "--planners", "ego_only", "--out",
                  str(tmp_path)])  # fmt: skip
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --out: another campaign is writing to") and "\n" == err[-1]
    assert path.read_text() == "" and not locked(path)
    rows, ran = crun.run_campaign(tmp_path, 1, 0, ("ego_only",))
    assert ran == 1 and len(cm.load_results(path)) == 1
    assert not locked(tmp_path / "none.jsonl")
    assert not (tmp_path / "none.jsonl").exists()  # the check creates no file


def test_a_row_after_a_torn_line_starts_a_line_of_its_own(tmp_path):
    """An interrupted run left half a row without its newline: the next run's first row is
    not glued to it (and lost with it) but read back, and the job is not run a third time."""
    path = tmp_path / "results.jsonl"
    path.write_text('{"index": 0, "planner": "ego_only", "se')
    rows, ran = crun.run_campaign(tmp_path, 1, 0, ("ego_only",))
    assert ran == 1
    lines = path.read_text().splitlines()
    assert len(lines) == 2 and lines[0].endswith('"se') and json.loads(lines[1])["index"] == 0
    assert crun.run_campaign(tmp_path, 1, 0, ("ego_only",))[1] == 0


def test_load_results_names_the_line_of_a_malformed_row(tmp_path):
    """A torn line is skipped; a row of this sampler with a NaN or a missing key is an error
    naming the line; a row of another sampler version is not checked."""
    path = tmp_path / "results.jsonl"
    good = {"index": 0, "planner": "full", "sampler": cm.SAMPLER, "t_pga": 20.0}
    lines = [json.dumps(good), '{"index": 1, "plan', json.dumps({**good, "sampler": -1,
             "t_pga": "soon"})]  # fmt: skip
    path.write_text("\n".join(lines) + "\n")
    assert cm.load_results(path) == [good, {**good, "sampler": -1, "t_pga": "soon"}]
    for bad, why in (({**good, "t_pga": float("nan")}, "t_pga nan is not a finite number"),
                     ({"sampler": cm.SAMPLER, "planner": "full"}, "no index")):  # fmt: skip
        path.write_text("\n".join([*lines, json.dumps(bad)]) + "\n")
        with pytest.raises(cm.ResultsError, match=f"line 4 is not a result row: {why}"):
            cm.load_results(path)


@contextlib.contextmanager
def _one_worker():
    """A client of the campaign's 1-worker LocalCluster on loopback (closed on exit)."""
    from distributed import Client

    from cavplan.studies.runner import local_cluster

    with local_cluster(1) as cluster, Client(cluster) as client:
        yield client


def test_local_cluster_serves_only_health_on_a_free_loopback_port():
    """The campaign's cluster: scheduler and HTTP server on 127.0.0.1, the HTTP server not on
    8787 (taken here by a socket, so a default port would warn "already in use"), /health
    answers and the bokeh dashboard (/status) does not exist; profiler off on the worker."""
    import socket
    import urllib.error
    import urllib.request
    import warnings

    from distributed import Client

    from cavplan.studies.runner import local_cluster

    with contextlib.ExitStack() as stack:
        s = stack.enter_context(socket.socket())
        with contextlib.suppress(OSError):  # 8787 may be taken already: then it stays taken
            s.bind(("127.0.0.1", 8787))
            s.listen()
        with warnings.catch_warnings():
            warnings.filterwarnings("error", message=".*already in use")
            cluster = stack.enter_context(local_cluster(1))
        client = stack.enter_context(Client(cluster))
        http = cluster.scheduler.http_server
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert http.address == "127.0.0.1" and http.port != 8787
        base = f"http://127.0.0.1:{http.port}"
        with urllib.request.urlopen(base + "/health", timeout=5) as r:
            assert r.status == 200
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(base + "/status", timeout=5)
        import dask

        assert client.run(lambda: dask.config.get("distributed.worker.profile.enabled")) == {
            w: False for w in client.scheduler_info()["workers"]
        }


def test_campaign_keeps_few_jobs_in_flight_and_releases_them(tmp_path):
    """6 jobs on a 1-worker cluster (loopback): whenever a row is recorded at most 2·1 + 1
    futures exist (all 6 would, if every job were submitted at once and kept), none after."""
    with _one_worker() as client:
        seen: list[int] = []
        rows, ran = crun.run_campaign(
            tmp_path, 3, 0, ("ego_only", "creeper"), client,
            progress=lambda r: seen.append(len(client.futures)),
        )  # fmt: skip
        for _ in range(50):  # a release reaches the client's event loop asynchronously
            if not client.futures:
                break
            time.sleep(0.05)
        left = len(client.futures)
    assert ran == 6 and len(rows) == 6 and len(seen) == 6
    assert max(seen) <= 3 and left == 0
    assert sorted((r["index"], r["planner"]) for r in rows) == sorted(
        (i, p) for i in range(3) for p in ("ego_only", "creeper")
    )


def _hang_first(job):
    """A job that hangs (60 s) on its first attempt only (its marker file does not exist)."""
    index, marker = job
    if index == 0 and not Path(marker).exists():
        Path(marker).write_text("started")
        time.sleep(60.0)
    return {"index": index}


def _hang(job):
    time.sleep(60.0)
    return {"index": job[0]}


def test_a_hung_worker_is_restarted_and_its_jobs_run_again(tmp_path, monkeypatch, capsys):
    """The first job hangs: after the stall time (10 s here) the workers are restarted with
    one line on stderr and the jobs in flight run again; every job is recorded once. A
    worker that always hangs stops the campaign at the first stall past MAX_RESTARTS (0
    here), and its job is cancelled.

    The stall times leave a restarted worker room to start and take its first job on a
    loaded machine (at 2 s, with the test processes beside it, a fresh worker's first job
    counted as another stall). The give-up needs no second restart: on a loaded machine
    distributed's nanny at times closed instead of bringing a second restarted worker back
    (the campaign then stops with "did not restart; rerun to resume")."""
    import sys

    import cloudpickle

    me = sys.modules[__name__]
    cloudpickle.register_pickle_by_value(me)  # the workers cannot import the test module
    with _one_worker() as client:
        rows: list[dict] = []
        todo = [(i, str(tmp_path / f"m{i}")) for i in range(4)]
        crun._run_windowed(client, todo, rows.append, fn=me._hang_first, stall_s=10.0)
        assert sorted(r["index"] for r in rows) == [0, 1, 2, 3]
        assert "restarting the workers (1/3)" in capsys.readouterr().err
        monkeypatch.setattr(crun, "MAX_RESTARTS", 0)
        with pytest.raises(RuntimeError, match="stalled once"):
            crun._run_windowed(client, [(0, "x")], rows.append, fn=me._hang, stall_s=5.0)
        for _ in range(50):  # the hung job was cancelled, not left behind
            if not client.futures:
                break
            time.sleep(0.05)
        assert not client.futures
    cloudpickle.unregister_pickle_by_value(me)


def test_local_cluster_workers_run_without_the_profiler(tmp_path, monkeypatch, capsys):
    """The CLI builds its LocalCluster with the workers' statistical profiler off."""
    import dask
    import distributed

    real, seen = distributed.LocalCluster, []

    def spy(*args, **kwargs):
        seen.append(dask.config.get("distributed.worker.profile.enabled"))
        return real(*args, **kwargs)

    monkeypatch.setattr(distributed, "LocalCluster", spy)
    argv = ["campaign", "--episodes", "1", "--workers", "1", "--out", str(tmp_path),
            "--planners", "ego_only", "--json"]  # fmt: skip
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0 and seen == [False]
    assert json.loads(capsys.readouterr().out)["ran_now"] == 1


def test_same_as_compares_two_campaigns_job_by_job(tmp_path, capsys):
    """--same-as: rows equal but for timing and code are identical (exit 0); a changed field,
    a field one row lacks and a job only one side has are each found (exit 1)."""
    row = {"index": 0, "seed": 0, "sampler": cm.SAMPLER, "planner": "full", "fault": "none",
           "outcome": "merged", "t_pga": 21.5, "wall_s": 3.0, "code": "aaaaaaaaaaaa"}  # fmt: skip
    base, new = tmp_path / "base", tmp_path / "new"

    def write(d, rows):
        d.mkdir(exist_ok=True)
        (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))

    def run() -> tuple[int, str]:
        with pytest.raises(SystemExit) as e:
            main(["campaign", "--out", str(new), "--same-as", str(base)])
        return e.value.code, capsys.readouterr().out

    other = {**row, "planner": "oracle", "t_pga": 20.0}
    write(base, [row, other])
    write(new, [{**row, "wall_s": 9.0, "code": "bbbbbbbbbbbb"}, other])
    code, out = run()
    assert code == 0 and "2 jobs in both, 2 identical" in out and "0 differ" in out
    write(new, [{**row, "t_pga": 21.6}, {k: v for k, v in other.items() if k != "outcome"}])
    code, out = run()
    assert code == 1 and "2 differ" in out and "episode 0 full: t_pga" in out
    assert "episode 0 oracle: outcome" in out
    write(new, [row])
    code, out = run()
    assert code == 1 and "1 jobs in both, 1 identical" in out and f"1 only in {base}" in out
    for argv, needle in (
        (["--workers", "2"], "--same-as runs nothing"),
        (["--episodes", "5"], "--same-as runs nothing"),
    ):
        with pytest.raises(SystemExit) as e:
            main(["campaign", "--out", str(new), "--same-as", str(base), *argv])
        assert e.value.code == 2 and needle in capsys.readouterr().err
    for rows, needle in (([{"index": 1, "sampler": cm.SAMPLER}], "planner"),
                         ([{"index": 1}], "no rows of sampler version")):  # fmt: skip
        write(new, rows)
        with pytest.raises(SystemExit) as e:
            main(["campaign", "--out", str(new), "--same-as", str(base)])
        assert e.value.code == 2 and needle in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["campaign", "--out", str(base), "--same-as", str(base)])
    assert e.value.code == 2 and "--out itself" in capsys.readouterr().err
