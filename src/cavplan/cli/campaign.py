"""`cavplan campaign`: randomized closed-loop episodes on Dask (:mod:`cavplan.studies.campaign`).

A LocalCluster of ``--workers`` processes on loopback (:func:`local_cluster`: dashboard and the
workers' profiler off; the scheduler's HTTP health endpoint on a free port of 127.0.0.1) by
default, or an existing scheduler (``--scheduler tcp://HOST:PORT``). Results are appended to
OUT/results.jsonl; a rerun with the same OUT and seed runs only what is missing. Writes
OUT/summary.json (per planner and per fault class; ``wall_s`` with the cluster's start,
``jobs_wall_s`` from the first submission to the last result), OUT/table.md (the comparison
tables), OUT/report.md (the paired comparison with the oracle and the creeper: bootstrap
95 % intervals of the t_PGA ratios, excess times, per fault class;
:mod:`cavplan.studies.report`) and the figures OUT/t_pga.png and OUT/faults.png.
``--report`` runs nothing and writes the same files to OUT/report/ from the complete episodes
OUT holds (of the installed code's fingerprint, or ``--code``): a campaign part way, or one
run by other code. User errors raise :class:`UsageError` (exit code 2).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cavplan.cli.util import LOG, UsageError, progress_bar
from cavplan.studies.results import REPORT_FIELDS

SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def scheduler_error(address: str) -> str | None:
    """Why ``address`` is not the address of a Dask scheduler (SCHEME://HOST:PORT), None if it
    is one."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        host, port = parse_host_port(location) if scheme in SCHEDULER_SCHEMES else ("", 0)
    except (ValueError, TypeError):
        scheme, host, port = "", "", 0
    if scheme not in SCHEDULER_SCHEMES or not host or not 1 <= int(port) <= 65535:
        return (f"{address!r} is not a scheduler address (tcp://HOST:PORT, port 1-65535; "
                f"schemes {', '.join(SCHEDULER_SCHEMES)})")  # fmt: skip
    return None


def load_rows(path: Path, opt: str, required: tuple[str, ...] = REPORT_FIELDS,
              error: type[Exception] = UsageError) -> list[dict]:  # fmt: skip
    """The rows of a results.jsonl at ``path`` (:func:`cavplan.studies.results.load_results`: no
    file, none; a line that is not JSON, such as a torn last line, skipped); an unreadable file
    or a malformed row raise ``error`` naming the option ``opt``, the file and the line."""
    from cavplan.studies.results import ResultsError, load_results

    try:
        return load_results(path, required)
    except ResultsError as exc:
        raise error(f"{opt}: {exc}") from None


def campaign(
    episodes: Annotated[
        int | None, typer.Option(help="episodes, each run once per planner (default 100)")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="local Dask worker processes (default 2)")
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="address of an existing Dask scheduler (instead)")
    ] = None,
    out: Annotated[Path, typer.Option(help="output directory (resumable)")] = Path("runs/campaign"),
    seed: Annotated[int, typer.Option(help="campaign seed")] = 0,
    planners: Annotated[
        str | None,
        typer.Option(
            help="comma-separated planners: full, t2t_ci, ego_only, creeper, set_based, oracle "
            "(default: all; with --report: those in the results)"
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print summary.json")] = False,
    report: Annotated[
        bool,
        typer.Option(
            "--report",
            help="run nothing: aggregate the complete episodes OUT/results.jsonl holds "
            "(a campaign part way, or of other code)",
        ),
    ] = False,
    code: Annotated[
        str | None,
        typer.Option(
            help="with --report: the code fingerprint of the rows to aggregate "
            "(default: the installed code's, else the only one present); with --redo-from: "
            "that of the base's rows"
        ),
    ] = None,
    redo_from: Annotated[
        Path | None,
        typer.Option(
            "--redo-from",
            help="a base campaign directory: run only its jobs in which Algorithm 1's first "
            "pass failed in some cycle, on the installed code, into OUT; with --report: the "
            "base's complete episodes with those rows replaced by OUT's",
        ),
    ] = None,
    verify: Annotated[
        int,
        typer.Option(
            help="with --redo-from: also run this many of the jobs it leaves alone (drawn at "
            "random) and check that their rows come out as in the base"
        ),
    ] = 0,
    same_as: Annotated[
        Path | None,
        typer.Option(
            "--same-as",
            help="run nothing: compare OUT's rows with those of this campaign directory, job "
            "by job, all fields but timing and code; exit code 1 if any job differs or only one "
            "of them has it",
        ),
    ] = None,
) -> None:
    """Monte Carlo campaign: randomized traffic, speeds, turning share, link latency and loss,
    faults of the MEC, the link and the sensors; per planner the collision rate with its
    Clopper–Pearson bound, time to PGA (and its ratio to the oracle's and the creeper's),
    jerk, d_Lane, planning time; per fault class the same."""
    from cavplan.studies import campaign as cm
    from cavplan.studies import statistics as cst

    if episodes is not None and not 1 <= episodes <= 1_000_000:
        raise UsageError("--episodes must be between 1 and 1000000")
    if workers is not None and not 1 <= workers <= 256:
        raise UsageError("--workers must be between 1 and 256")
    if workers is not None and scheduler is not None:
        raise UsageError("--workers goes with a local cluster, not with --scheduler "
                                    "(the scheduler's workers run the jobs)")  # fmt: skip
    if report and (workers is not None or scheduler is not None):
        opt = "--workers" if workers is not None else "--scheduler"
        raise UsageError(f"{opt} goes with a run, not with --report (it runs "
                                    "nothing)")  # fmt: skip
    if seed < 0:
        raise UsageError(f"--seed must be an integer >= 0, not {seed}")
    if same_as is None:
        workers = 2 if workers is None else workers
    given = ",".join(cm.PLANNERS) if planners is None else planners
    names = tuple(p.strip() for p in given.split(",") if p.strip())
    bad = [p for p in names if p not in cm.PLANNERS]
    if not names or bad:
        raise UsageError(f"--planners: unknown {bad or planners!r} (known: "
                                    f"{', '.join(cm.PLANNERS)})")  # fmt: skip
    twice = sorted({p for p in names if names.count(p) > 1})
    if twice:
        raise UsageError(f"--planners: {', '.join(twice)} given twice")
    if scheduler is not None and (why := scheduler_error(scheduler)) is not None:
        raise UsageError(f"--scheduler: {why}")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} is not a directory")
    if code is not None and not (report or redo_from):
        raise UsageError("--code goes with --report or --redo-from (a run uses the "
                                    "installed code)")  # fmt: skip
    if verify and redo_from is None:
        raise UsageError("--verify goes with --redo-from")
    if not 0 <= verify <= 100_000:
        raise UsageError("--verify must be between 0 and 100000")
    if same_as is not None:
        if (report or redo_from is not None or workers is not None or scheduler is not None
                or episodes is not None or planners is not None or seed or as_json
                or code is not None or verify):  # fmt: skip
            raise UsageError("--same-as runs nothing: it goes with --out only")
        _same_as(same_as, out)
        return
    if redo_from is not None:
        _redo(redo_from, out, seed, code, episodes, planners, names, report, as_json, workers,
              scheduler, verify)  # fmt: skip
        return
    if report:
        from cavplan.studies.report import complete

        rows, code = _report_rows(out, seed, code, episodes)
        names = tuple(dict.fromkeys(r["planner"] for r in rows)) if planners is None else names
        rows = complete(rows, list(names))
        if not rows:
            raise UsageError(f"--report: no episode in {out} has rows of every "
                                        f"planner of {', '.join(names)}")  # fmt: skip
        n_ep = len({r["index"] for r in rows})
        summary = {"episodes": n_ep, "seed": seed, "planners": list(names), "ran_now": 0,
                   "code": code, **cst.aggregate(rows)}  # fmt: skip
        dest = out / "report"
        if not _write(dest, rows, summary, as_json, names, out / "explain.json"):
            _print(summary, rows, dest, out, f"cavplan campaign report — {n_ep} complete "
                   f"episodes × {len(names)} planners, code {code}")  # fmt: skip
        return
    episodes = 100 if episodes is None else episodes
    _check_out(out)
    t0 = time.perf_counter()
    LOG.info("campaign: %d episodes × %s, seed %d, code %s, out %s", episodes,
             ",".join(names), seed, cm.code_fingerprint(), out)  # fmt: skip
    rows, ran, t_jobs = _run(out, episodes, seed, names, workers, scheduler)
    LOG.info("campaign: %d jobs run now, %d rows", ran, len(rows))
    rows = [r for r in rows if r["planner"] in names]  # (OUT may hold others: --report)
    summary = {"episodes": episodes, "seed": seed, "planners": list(names), "ran_now": ran,
               "wall_s": time.perf_counter() - t0, "jobs_wall_s": t_jobs,
               "workers": workers if scheduler is None
               else None, "code": cm.code_fingerprint(), **cst.aggregate(rows)}  # fmt: skip
    if not _write(out, rows, summary, as_json, names, out / "explain.json"):
        _print(summary, rows, out, out, f"cavplan campaign — {episodes} episodes × {len(names)} "
               f"planners, {ran} run now in {summary['wall_s']:.0f} s")  # fmt: skip


def _redo(base: Path, out: Path, seed: int, code: str | None, episodes: int | None,
          planners: str | None, names: tuple, report: bool, as_json: bool, workers: int,
          scheduler: str | None, verify: int = 0) -> None:  # fmt: skip
    """``--redo-from BASE``: run the base's jobs whose first pass failed somewhere
    (:func:`cavplan.studies.campaign.redo_keys`) into OUT, and ``verify`` of the others into
    OUT/verify/ (their rows must equal the base's); or with ``report`` tabulate the base's
    complete episodes with those rows replaced by OUT's (to OUT/report/), refused if a
    verified row differs."""
    from cavplan.studies import campaign as cm
    from cavplan.studies import statistics as cst
    from cavplan.studies.report import complete

    if base.resolve() == out.resolve():
        raise UsageError("--redo-from: the base and --out must differ")
    if verify and report:
        raise UsageError("--verify goes with a redo run, not with --report")
    base_rows, base_code = _report_rows(base, seed, code, episodes, "--redo-from")
    if planners is None:
        names = tuple(dict.fromkeys(r["planner"] for r in base_rows))
    base_rows = complete(base_rows, list(names))
    if not base_rows:
        raise UsageError(f"--redo-from: no episode in {base} has rows of every "
                                    f"planner of {', '.join(names)}")  # fmt: skip
    keys = cm.redo_keys(base_rows)
    n_ep = max(r["index"] for r in base_rows) + 1
    if not report:
        _check_out(out)
        if verify:
            _check_out(out / "verify")
        t0 = time.perf_counter()
        here = cm.code_fingerprint()
        if here == base_code:
            _say(f"note: the installed code is the base's ({here}): the redo reproduces it",
                 err=True)  # fmt: skip
        ran = _run(out, n_ep, seed, names, workers, scheduler, only=keys)[1] if keys else 0
        _say(f"redo of {base} (code {base_code}): {len(keys)} jobs whose first pass "
             f"failed, {ran} run now in {time.perf_counter() - t0:.0f} s on code "
             f"{cm.code_fingerprint()}, rows in {out / 'results.jsonl'}; tabulate "
             "with --report")  # fmt: skip
        if verify:
            sample = cm.verify_sample(base_rows, verify, seed)
            _run(out / "verify", n_ep, seed, names, workers, scheduler, only=sample)
            checked, differ = _verified(base_rows, out, here)
            _say(f"verify: {checked} jobs left alone run again, {len(differ)} "
                 f"differ from the base{_differ_text(differ)}")  # fmt: skip
            if differ:
                msg = (f"--verify: {len(differ)} of {checked} jobs the redo leaves alone "
                       "differ from the base: the change is not confined to the fall-back "
                       "passes")  # fmt: skip
                raise UsageError(msg)
        return
    if keys and not (out / "results.jsonl").is_file():
        raise UsageError(f"--report: no redo in {out}: run --redo-from {base} "
                                    f"--out {out} first")  # fmt: skip
    # nothing to redo: the base's rows stand as they are
    redo, redo_code = _report_rows(out, seed, None, None) if keys else ([], cm.code_fingerprint())
    redo = [r for r in redo if cm._key(r) in keys]
    missing = keys - {cm._key(r) for r in redo}
    if missing:
        raise UsageError(f"--report: {len(missing)} of the {len(keys)} jobs to redo "
                                    f"have no row in {out}: run --redo-from {base} --out "
                                    f"{out} first")  # fmt: skip
    checked, differ = _verified(base_rows, out, redo_code)
    if not checked:
        _say(f"note: not verified: no row of code {redo_code} in {out / 'verify'} (run the "
             "redo with --verify K)", err=True)  # fmt: skip
    if differ:
        raise UsageError(f"--report: {len(differ)} of {checked} verified jobs "
                                    f"differ from the base{_differ_text(differ)}: the change "
                                    "is not confined to the fall-back passes; rerun the "
                                    "campaign")  # fmt: skip
    rows = cm.patched(base_rows, redo)
    label = f"{base_code}+{redo_code}"
    summary = {"episodes": len({r["index"] for r in rows}), "seed": seed,
               "planners": list(names), "ran_now": 0, "code": label, "base_code": base_code,
               "redo_code": redo_code, "redone": len(keys), "verified_identical": checked,
               **cst.aggregate(rows)}  # fmt: skip
    dest = out / "report"
    if not _write(dest, rows, summary, as_json, names, out / "explain.json"):
        _print(summary, rows, dest, out, f"cavplan campaign report — {summary['episodes']} "
               f"complete episodes of {base} (code {base_code}), {len(keys)} jobs redone on "
               f"{redo_code}")  # fmt: skip


def _check_out(out: Path) -> None:
    """Before a run starts a cluster: OUT is a directory that can be written to, the rows
    already in OUT/results.jsonl (a run resumes them) are readable result rows, and no other
    campaign is appending to it."""
    from cavplan.cli.util import writable_dir_error
    from cavplan.studies.results import CampaignBusy, locked

    if (why := writable_dir_error(out)) is not None:
        raise UsageError(f"--out: cannot write to {out} ({why})")
    path = out / "results.jsonl"
    load_rows(path, "--out")
    try:
        busy = locked(path)  # (creates no file)
    except OSError as exc:
        raise UsageError(f"--out: cannot write to {path} ({exc.strerror or exc})"
                                    ) from None  # fmt: skip
    if busy:
        raise UsageError(f"--out: {CampaignBusy(path)}")


def _same_as(base: Path, out: Path) -> None:
    """``--same-as``: OUT's rows against BASE's (:func:`cavplan.studies.campaign.compare_rows`),
    one line of result; exit code 1 unless every job is in both and identical."""
    from cavplan.studies import campaign as cm

    if base.resolve() == out.resolve():
        raise UsageError("--same-as: the campaign to compare with is --out itself")
    rows = {}
    for opt, d in (("--same-as", base), ("--out", out)):
        if not (d / "results.jsonl").is_file():
            raise UsageError(f"{opt}: no results in {d} (results.jsonl is missing)")
        got = load_rows(d / "results.jsonl", opt, ("index", "planner", "seed", "sampler"))
        rows[opt] = [r for r in got if r.get("sampler") == cm.SAMPLER]  # (this sampler's)
        if not rows[opt]:
            raise UsageError(f"{opt}: no rows of sampler version {cm.SAMPLER} in {d}")
    c = cm.compare_rows(rows["--same-as"], rows["--out"])
    _say(f"same-as: {c.compared} jobs in both, {c.compared - len(c.differ)} identical (all "
         f"fields but {', '.join(cm.ROW_TIMING)}), {len(c.differ)} differ; "
         f"{len(c.only_base)} only in {base}, {len(c.only_other)} only in {out}"
         f"{_differ_text(c.differ)}")  # fmt: skip
    if not c.identical:
        raise typer.Exit(1)


def _verified(base_rows: list[dict], out: Path, code: str) -> tuple[int, list]:
    """(rows of ``code`` in OUT/verify/ of jobs the redo left alone, those that differ from
    the base's as (index, planner, fields))."""
    from cavplan.studies import campaign as cm

    base = {cm._key(r): r for r in base_rows}
    redo = cm.redo_keys(base_rows)
    rows = cm.campaign_rows(load_rows(out / "verify" / "results.jsonl", "--verify"),
                            base_rows[0]["seed"], code)  # fmt: skip
    rows = [r for r in rows if cm._key(r) in base and cm._key(r) not in redo]
    differ = [(*cm._key(r), d) for r in rows if (d := cm.row_differences(r, base[cm._key(r)]))]
    return len(rows), differ


def _say(msg: str, err: bool = False) -> None:
    """One message line on stdout (stderr with ``err``), never wrapped (it may hold paths)."""
    Console(stderr=err, soft_wrap=True).print(msg, markup=False, highlight=False)


def _differ_text(differ: list) -> str:
    return "".join(f"; episode {i} {p}: {', '.join(d[:4])}" for i, p, d in differ[:3])


def local_cluster(workers: int):
    """:func:`cavplan.studies.runner.local_cluster` (imported when a campaign starts: the
    command line starts without Dask)."""
    from cavplan.studies.runner import local_cluster as cluster

    return cluster(workers)


def _run(
    out: Path,
    episodes: int,
    seed: int,
    names: tuple,
    workers: int,
    scheduler: str | None,
    only: set | None = None,
) -> tuple[list[dict], int, float]:
    """Run the campaign's missing jobs (those in ``only``, if given) on a LocalCluster or the
    scheduler, with the progress bar; returns (rows, number run, wall time of the jobs)."""
    from distributed import Client

    from cavplan.studies import campaign as cm
    from cavplan.studies import runner as crun

    try:
        if scheduler is not None:
            client = Client(scheduler, timeout="10s")
            cluster = None
        else:
            cluster = local_cluster(workers)
            client = Client(cluster)
    except (OSError, TimeoutError) as exc:
        raise UsageError(f"--scheduler: cannot connect ({exc})") from None
    except ValueError as exc:  # an address distributed cannot parse
        if scheduler is None:
            raise
        raise UsageError(f"--scheduler: {exc}") from None
    try:
        tty = sys.stderr.isatty()
        with progress_bar(remaining=True) as bar:
            total = episodes * len(names) if only is None else len(only)
            done_before = _done(out, seed, names, episodes, only)
            task = bar.add_task("jobs", total=total, completed=done_before)
            log = None if tty else ProgressLog(total, done_before)

            def on_row(row: dict) -> None:
                bar.advance(task)
                if log is not None:
                    log.row()

            t_jobs = time.perf_counter()
            try:
                rows, ran = crun.run_campaign(out, episodes, seed, names, client,
                                            progress=on_row, only=only)  # fmt: skip
            except (cm.CampaignBusy, cm.ResultsError) as exc:  # since _check_out
                raise UsageError(f"--out: {exc}") from None
            t_jobs = time.perf_counter() - t_jobs
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return rows, ran, t_jobs


LOG_EVERY_S = 60.0  # [s] between progress lines when stderr is not a terminal


class ProgressLog:
    """Progress of a campaign as plain lines on stderr (for a log file or a batch job, where
    the bar is off): "campaign: K/N jobs, ... elapsed, ... to go" at most every
    :data:`LOG_EVERY_S` and after the last job; the time to go from this run's rate."""

    def __init__(self, total: int, done: int, every_s: float = LOG_EVERY_S, clock=time.monotonic):
        self.total, self.done, self.start_done = total, done, done
        self.every_s, self.clock = every_s, clock
        self.t0 = self.last = clock()

    def row(self) -> str | None:
        """Count one finished job; returns the line written, if one was."""
        self.done += 1
        now = self.clock()
        if now - self.last < self.every_s and self.done < self.total:
            return None
        self.last = now
        ran, el = self.done - self.start_done, now - self.t0
        togo = (self.total - self.done) * el / ran if ran else float("nan")
        line = (f"campaign: {self.done}/{self.total} jobs, {_hms(el)} elapsed, "
                f"{_hms(togo)} to go ({60 * ran / max(el, 1e-9):.1f} jobs/min)")  # fmt: skip
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
        return line


def _hms(seconds: float) -> str:
    if not seconds == seconds:  # NaN
        return "?"
    m, s = divmod(int(round(seconds)), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}"


def _done(out: Path, seed: int, names: tuple, episodes: int, only: set | None = None) -> int:
    """Jobs of this campaign (seed, sampler, installed code, planners, episodes, and in
    ``only`` if given) already in OUT/results.jsonl."""
    from cavplan.studies import campaign as cm

    rows = cm.campaign_rows(load_rows(out / "results.jsonl", "--out"), seed,
                            cm.code_fingerprint())  # fmt: skip
    return len({(r["index"], r["planner"]) for r in rows
                if r.get("planner") in names and r.get("index", episodes) < episodes
                and (only is None or (r["index"], r["planner"]) in only)})  # fmt: skip


def choose_code(rows: list[dict], code: str | None, opt: str, path: Path,
                error: type[Exception] = UsageError) -> str:  # fmt: skip
    """The code fingerprint of ``rows`` (of ``path``) to use: ``code`` if given (``error`` if
    no row has it), else the installed code's if a row has it, else the only one present
    (several, none of them the installed code's: ``error`` naming the option ``opt``)."""
    from cavplan.studies import campaign as cm

    codes = list(dict.fromkeys(str(r.get("code")) for r in rows))
    if code is not None:
        if code not in codes:
            raise error(f"--code {code}: not in {path} (present: {', '.join(codes)})")
        return code
    here = cm.code_fingerprint()
    if here in codes or len(codes) == 1:
        return here if here in codes else codes[0]
    raise error(f"{opt}: rows of several code fingerprints in {path} ({', '.join(codes)}); "
                "choose one with --code")  # fmt: skip


def _report_rows(out: Path, seed: int, code: str | None, episodes: int | None,
                 opt: str = "--report") -> tuple:  # fmt: skip
    """The rows of OUT/results.jsonl for ``--report`` (errors name the option ``opt``): this
    seed and sampler version, the code fingerprint ``code`` (default: the installed code's if
    present, else the only one), and index < ``episodes`` if given; returns (rows, code)."""
    from cavplan.studies import campaign as cm

    path = out / "results.jsonl"
    if not path.exists():  # (a FIFO, a directory: refused by load_rows, by name)
        raise UsageError(f"{opt}: no results in {out} ({path.name} is missing)")
    rows = [r for r in load_rows(path, opt) if r.get("seed") == seed
            and r.get("sampler") == cm.SAMPLER]  # fmt: skip
    if not rows:
        raise UsageError(f"{opt}: no rows of seed {seed} and sampler version "
                                    f"{cm.SAMPLER} in {path}")  # fmt: skip
    code = choose_code(rows, code, opt, path)
    rows = cm.unique_rows(r for r in rows if str(r.get("code")) == code)
    if episodes is not None:
        rows = [r for r in rows if r["index"] < episodes]
    return rows, code


def _write(out: Path, rows: list[dict], summary: dict, as_json: bool, names: tuple,
           explain: Path) -> bool:  # fmt: skip
    """OUT/summary.json, table.md, report.md (paired comparison of the planners ``names``,
    on the episodes all of them ran, with the `cavplan explain` file ``explain`` summed up if
    it exists), t_pga.png, faults.png; the summary on stdout with ``as_json`` (returns
    ``as_json``). An unwritable OUT is a :class:`UsageError`."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        return _write_files(out, rows, summary, as_json, names, _explained(explain))
    except OSError as exc:
        raise UsageError(f"--out: cannot write to {out} ({exc.strerror or exc})") from None


def _explained(path: Path) -> dict | None:
    """The content of a `cavplan explain` explain.json at ``path`` (None if there is none;
    one note on stderr and None if it is unreadable or not of that form)."""
    from cavplan.studies.explain import job_verdict

    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        for job in data["jobs"]:
            job_verdict(job, 0.0)  # reads every key the report reads
        return data
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        _say(f"note: {path} is not a readable explain.json ({exc!r}); left out", err=True)
        return None


def _write_files(out: Path, rows: list[dict], summary: dict, as_json: bool, names,
                 explained: dict | None) -> bool:  # fmt: skip
    from cavplan.io.jsonable import jsonable
    from cavplan.studies import statistics as cst
    from cavplan.studies.metadata import run_metadata
    from cavplan.studies.plots import faults_by_planner, t_pga_by_planner
    from cavplan.studies.report import report_markdown

    summary.setdefault("run", run_metadata(summary.get("seed")))
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=1))
    (out / "table.md").write_text(cst.table_markdown(jsonable(summary)))
    (out / "report.md").write_text(
        report_markdown([r for r in rows if r["planner"] in names], explained=explained)
    )
    t_pga_by_planner(rows, out / "t_pga.png")
    faults_by_planner(jsonable(summary), out / "faults.png")
    if as_json:
        sys.stdout.write(json.dumps(jsonable(summary)) + "\n")
    return as_json


def _print(summary: dict, rows: list[dict], out: Path, source: Path, title: str) -> None:
    """The per planner and per fault class table and the t_PGA ratios (bootstrap 95 %
    intervals) on the console; ``out``: where the files went, ``source``: the campaign's
    directory."""
    from cavplan.studies.report import paired_ratio

    t = Table(title=title)
    for c in ("planner", "n", "merged", "coll.", "rate 95 % CI", "t_PGA mean", "|j| plan I≥1",
              "fail-safe eps", "|j| exec max", "d_Lane min", "plan p99 max"):  # fmt: skip
        t.add_column(c, justify="right", no_wrap=True)

    def f(v, d=2):
        return "—" if v is None else f"{v:.{d}f}"

    for key, st in (*summary["planners"].items(), *summary["faults"].items()):
        lo, hi = st["collision_rate_ci95"]
        t.add_row(key, str(st["episodes"]), str(st["merged"]), str(st["collisions"]),
                  f"[{lo:.3f}, {hi:.3f}]", f(st["t_pga_mean"]),
                  f(st.get("planned_jerk_nominal_max")), str(st.get("fail_safe_episodes", 0)),
                  f(st["max_abs_jerk"]),
                  f(st["min_d_lane"], 3), f(st["plan_p99_ms_max"]))  # fmt: skip
    console = Console()
    console.print(t)
    for k in summary["ratios"]:
        if k == "creeper/oracle":  # the inverse of oracle/creeper
            continue
        r = paired_ratio(rows, *k.split("/"))
        if r is None:
            continue
        c = paired_ratio(rows, *k.split("/"), key="t_pga_context")
        ctx = f"; from the merge context {c['ratio_of_means']:.3f}" if c else ""
        ci = (f" (bootstrap 95 % [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}])"
              if r["ci95"] is not None else "")  # fmt: skip
        console.print(f"t_PGA {k}: ratio of means {r['ratio_of_means']:.3f}{ci} over "
                      f"{r['episodes']} paired episodes{ctx}")  # fmt: skip
    console.print(f"results: {source / 'results.jsonl'}, summary: {out / 'summary.json'}, "
                    f"tables: {out / 'table.md'}, paired comparison: "
                    f"{out / 'report.md'}")  # fmt: skip
