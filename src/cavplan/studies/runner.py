"""A campaign's jobs on Dask (:func:`run_campaign`): resumable, a bounded window of jobs in
flight, a stalled cluster restarted; rows appended to ``results.jsonl`` as jobs finish. A job
is :func:`cavplan.studies.campaign.run_job`."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from itertools import islice
from pathlib import Path

from cavplan.studies.campaign import PLANNERS, campaign_rows, code_fingerprint, run_job
from cavplan.studies.results import appending, load_results
from cavplan.studies.results import job_key as _key


def local_cluster(workers: int):
    """A LocalCluster of ``workers`` one-thread processes on loopback.

    The workers' statistical profiler (a 10 ms sampling thread) costs the jobs time and grows
    with a long campaign: off. The scheduler always starts an HTTP server (health and metrics
    routes; distributed 2026.11 has no switch for it): it listens on a free port of 127.0.0.1,
    not on 8787 (no "Port 8787 is already in use" warning beside another cluster), and the
    bokeh dashboard on it is off."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address="127.0.0.1:0",
                            scheduler_kwargs={"dashboard": False})  # fmt: skip


def run_campaign(
    out_dir: Path, episodes: int, seed: int = 0, planners: Iterable[str] = PLANNERS,
    client=None, progress: Callable[[dict], None] | None = None,
    only: set[tuple[int, str]] | None = None,
) -> tuple[list[dict], int]:  # fmt: skip
    """Run what is missing of the campaign in ``out_dir`` on the Dask ``client`` (or here, one
    after the other, if None); returns (all rows, number run now). ``only``: run only these
    (index, planner) jobs (a redo, :func:`redo_keys`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "results.jsonl"
    code = code_fingerprint()
    with appending(path) as f:
        rows = campaign_rows(load_results(path), seed, code)
        done = {_key(r) for r in rows}
        todo = [(seed, i, p, code) for i in range(episodes) for p in planners
                if (i, p) not in done and (only is None or (i, p) in only)]  # fmt: skip

        def record(row: dict) -> None:
            f.write(json.dumps(row) + "\n")
            f.flush()
            rows.append(row)
            if progress:
                progress(row)

        if client is None:
            for job in todo:
                record(run_job(job))
        elif todo:
            _run_windowed(client, todo, record)
    return [r for r in rows if r["index"] < episodes], len(todo)


STALL_S = 600.0  # [s] no job finished for this long (a job takes seconds): restart the workers
MAX_RESTARTS = 3  # stalls a campaign survives before it gives up (RuntimeError)


def _run_windowed(
    client, todo: list, record: Callable[[dict], None], fn: Callable | None = None,
    stall_s: float = STALL_S,
) -> None:  # fmt: skip
    """Run ``todo`` on the Dask ``client`` with at most two jobs per worker in flight; each
    future is released once its row is recorded (no scheduler state grows with the campaign).

    If no job finishes for ``stall_s`` [s] (a hung worker), the workers are restarted and the
    jobs in flight submitted again, with one line on stderr; after MAX_RESTARTS such stalls
    the campaign stops with a RuntimeError (what is recorded stays; a rerun resumes).
    ``fn``: the job function (default :func:`run_job`)."""
    import asyncio
    import sys

    from distributed import wait

    fn = run_job if fn is None else fn
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    jobs = iter(todo)
    in_flight = {client.submit(fn, j, pure=False): j for j in islice(jobs, 2 * n_workers + 1)}
    restarts = 0
    while in_flight:
        try:
            done = wait(list(in_flight), timeout=stall_s, return_when="FIRST_COMPLETED").done
        except (TimeoutError, asyncio.TimeoutError):  # (distinct before Python 3.11)
            restarts += 1
            stuck = list(in_flight.values())
            client.cancel(list(in_flight))
            in_flight.clear()
            if restarts > MAX_RESTARTS:
                times = "once" if restarts == 1 else f"{restarts} times"
                raise RuntimeError(f"campaign stalled {times} (no job finished in "
                                   f"{stall_s:.0f} s); rerun to resume") from None  # fmt: skip
            print(f"campaign: no job finished in {stall_s:.0f} s; restarting the workers "
                  f"({restarts}/{MAX_RESTARTS})", file=sys.stderr, flush=True)  # fmt: skip
            try:
                client.restart()
            except (TimeoutError, asyncio.TimeoutError):
                raise RuntimeError("campaign stalled and its workers did not restart; rerun "
                                   "to resume") from None  # fmt: skip
            in_flight = {client.submit(fn, j, pure=False): j for j in stuck}
            continue
        for fut in done:
            in_flight.pop(fut)
            row = fut.result()
            fut.release()
            record(row)
            job = next(jobs, None)
            if job is not None:
                in_flight[client.submit(fn, job, pure=False)] = job
        del done
