"""Campaign throughput: the same jobs of `cavplan campaign` on a LocalCluster of 1 worker
process and of more, and the speed-up (issue 6: 2 workers over 1, target ≥ 1.8×).

Each worker count runs episodes 0 … N−1 of the campaign (seed, planners) into a directory of
its own, from nothing, on its own cluster (:func:`cavplan.studies.runner.local_cluster`). Before
the clock starts every worker runs one untimed job (episode N: imports, caches, compilation),
so the timed part is the steady state a long campaign runs in. Timed: the wall time from the
first submission to the last row (:func:`cavplan.studies.runner.run_campaign`); the
speed-up is the ratio of the job rates; ``utilisation`` is the sum of the jobs' own wall times
over (workers × wall time): below 1 by the scheduling overhead and the idle tail of the last jobs.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path

TARGET_SPEEDUP = 1.8  # 2 workers over 1 (issue 6)
PLANNERS = ("full", "oracle", "creeper")  # those of the reference campaign (campaigns/10k)


def run(
    episodes: int, workers: Iterable[int] = (1, 2), planners: Iterable[str] = PLANNERS,
    seed: int = 0, progress: Callable[[], None] | None = None,
) -> dict:  # fmt: skip
    """Run the campaign's episodes 0 … ``episodes``−1 × ``planners`` once per worker count in
    ``workers``; ``progress`` is called after each job. Returns the cases (workers, jobs,
    wall_s, jobs_per_min, utilisation), ``speedup`` of each count over the first and the
    machine."""
    from distributed import Client

    from cavplan.studies import campaign as cm
    from cavplan.studies import runner as crun
    from cavplan.studies.metadata import machine
    from cavplan.studies.runner import local_cluster

    planners, code = tuple(planners), cm.code_fingerprint()
    cases = []
    for w in workers:
        with (
            tempfile.TemporaryDirectory(prefix="cavplan-bench-") as d,
            local_cluster(w) as cluster,
            Client(cluster) as client,
        ):
            warm = [
                client.submit(
                    cm.run_job, (seed, episodes, planners[0], code), pure=False, workers=[a]
                )
                for a in client.scheduler_info()["workers"]
            ]
            client.gather(warm)  # one untimed job on every worker
            t0 = time.perf_counter()
            rows, ran = crun.run_campaign(Path(d), episodes, seed, planners, client,
                                        progress=(lambda _row: progress()) if progress
                                        else None)  # fmt: skip
            wall = time.perf_counter() - t0
        busy = sum(r["wall_s"] for r in rows)
        cases.append({"workers": w, "jobs": ran, "wall_s": wall,
                      "jobs_per_min": 60.0 * ran / wall, "job_wall_s_sum": busy,
                      "utilisation": busy / (w * wall)})  # fmt: skip
    base = cases[0]
    for c in cases:
        c["speedup"] = c["jobs_per_min"] / base["jobs_per_min"]
    return {"episodes": episodes, "planners": list(planners), "seed": seed, "code": code,
            "cases": cases, "speedup": cases[-1]["speedup"] if len(cases) > 1 else None,
            "target_speedup": TARGET_SPEEDUP, "machine": machine()}  # fmt: skip
