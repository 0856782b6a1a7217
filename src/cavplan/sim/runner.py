"""Run a suite of episodes and write the results: summary.json, figures, animation, report.

:func:`run_suite` is the engine of ``cavplan simulate``: one planner for all episodes (its
compiled kernels load once), episodes in the order given, seeds ``seed, seed+1, …``; only the
episode chosen for the animation records its bird's-eye frames.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cavplan.config import PlannerConfig
from cavplan.io.jsonable import jsonable
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import Episode, run_episode
from cavplan.sim.scenario import Scenario


@dataclass
class SuiteResult:
    """Episodes (in run order), their summary rows and the written files."""

    episodes: list[Episode]
    rows: list[dict]
    files: dict[str, Path]


_WORKER_PLANNER: Planner | None = None


def _worker_init(kind: type, args: tuple) -> None:
    global _WORKER_PLANNER
    _WORKER_PLANNER = kind(*args)


def _worker_run(job: tuple[Scenario, int, bool]) -> tuple[Episode, dict]:
    scn, seed, frames = job
    return _run_one(scn, seed, _WORKER_PLANNER, frames)


def _run_one(scn: Scenario, seed: int, planner: Planner, frames: bool, transport=None,
             cav=None) -> tuple[Episode, dict]:  # fmt: skip
    t0 = time.perf_counter()
    ep = run_episode(scn, seed, planner, record_frames=frames, transport=transport, cav=cav)
    return ep, episode_metrics(ep, planner, wall_s=time.perf_counter() - t0)


def run_episodes(
    scenarios: Sequence[Scenario],
    seeds: Sequence[int],
    planner: Planner | None = None,
    animate: tuple[str, int] | None = None,
    progress: Callable[[str], None] | None = None,
    workers: int = 1,
    transport_for: Callable[[Scenario], Callable] | None = None,
    cav_for: Callable[[Scenario], object] | None = None,
) -> tuple[list[Episode], list[dict]]:
    """Every scenario with every seed; frames only for the ``animate`` (name, seed) episode.

    ``transport_for(scn)``: the MEC link factory of an episode of ``scn`` (e.g.
    :meth:`cavplan.v2x.remote.RemoteMec.transport`); with it the episodes run one after the
    other in this process; ``cav_for(scn)``: the vehicle's software of an episode (e.g.
    :meth:`cavplan.v2x.remote.RemoteMec.cav`, the vehicle process), default in this process.

    ``workers`` > 1 runs the episodes in that many processes (each with its own planner of
    the given planner's class, junction and configuration);
    the results are the same as with one (every episode has its own seeded generators), only
    the measured times differ.
    """
    jobs = [(scn, seed, animate == (scn.name, seed)) for scn in scenarios for seed in seeds]
    planner = planner or Planner(load_builtin("occluded_yield_junction"), PlannerConfig())
    results: list[tuple[Episode, dict]] = []
    if workers > 1 and len(jobs) > 1 and transport_for is None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("spawn")  # no fork of numba/threads state
        with ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_worker_init,
            initargs=planner.spec(),
        ) as pool:  # fmt: skip
            for job, res in zip(jobs, pool.map(_worker_run, jobs), strict=True):
                results.append(res)
                if progress:
                    progress(f"{job[0].name} seed {job[1]}: {res[0].outcome}")
    else:
        for scn, seed, frames in jobs:
            transport = transport_for(scn) if transport_for is not None else None
            cav = cav_for(scn) if cav_for is not None else None
            results.append(_run_one(scn, seed, planner, frames, transport, cav))
            if progress:
                progress(f"{scn.name} seed {seed}: {results[-1][0].outcome}")
    return [r[0] for r in results], [r[1] for r in results]


def category_summary(rows: list[dict]) -> list[dict]:
    """Per scenario: episodes, outcomes, t_PGA mean and spread (max − min), worst metrics."""
    out = []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        rs = [r for r in rows if r["scenario"] == name]
        tp = np.array([r["t_pga"] for r in rs if r["t_pga"] is not None], dtype=float)
        gaps = [r["min_gap"] for r in rs if r["min_gap"] is not None]
        out.append(
            {
                "scenario": name,
                "category": rs[0]["category"],
                "episodes": len(rs),
                "merged": sum(r["outcome"] == "merged" for r in rs),
                "collisions": sum(r["collision"] for r in rs),
                "t_pga_mean": float(tp.mean()) if tp.size else None,
                "t_pga_spread": float(tp.max() - tp.min()) if tp.size else None,
                "min_d_lane": min(r["min_d_lane"] for r in rs),
                "max_abs_jerk": max(r["max_abs_jerk"] for r in rs),
                "min_gap": min(gaps) if gaps else None,
                "stop_time_mean": float(np.mean([r["stop_time"] for r in rs])),
                "plan_p99_ms": max(r["plan_p99_ms"] or 0.0 for r in rs),
            }
        )
    return out


def write_results(
    out_dir: Path, episodes: list[Episode], rows: list[dict], planner: Planner,
    animate: tuple[str, int] | None, progress: Callable[[str], None] | None = None,
) -> dict[str, Path]:  # fmt: skip
    """summary.json, the PNG figures, the animation (if its episode ran) and report.html."""
    from cavplan.viz import episode_plots, report
    from cavplan.viz.animation import animate_episode

    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    summary = {"episodes": rows, "scenarios": category_summary(rows)}
    files["summary"] = out_dir / "summary.json"
    files["summary"].write_text(json.dumps(jsonable(summary), indent=1) + "\n")
    for name, fn in (
        ("st", episode_plots.st_by_category),
        ("d_lane", episode_plots.d_lane_over_s),
        ("vaj", episode_plots.velocity_acceleration_jerk),
        ("t_pga", episode_plots.arrival_times),
    ):
        path = fn(episodes, planner, out_dir)
        if path is not None:
            files[name] = path
        if progress:
            progress(f"figure {name}")
    if animate is not None:
        ep = next((e for e in episodes if (e.scenario.name, e.seed) == animate), None)
        if ep is not None and ep.frames:
            files["animation"] = animate_episode(ep, planner, out_dir / "episode.gif")
            if progress:
                progress("animation")
    files["report"] = report.write_report(out_dir, rows, summary["scenarios"], files)
    return files
