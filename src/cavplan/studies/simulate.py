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
from cavplan.v2x.link import LinkError

LEXT_REJECTED_WARN = 0.05  # a run whose verifiers rejected more of the L_ext than this warns


@dataclass
class SuiteResult:
    """Episodes (in run order), their summary rows and the written files."""

    episodes: list[Episode]
    rows: list[dict]
    files: dict[str, Path]


class RunAborted(Exception):
    """A run with the MEC or the vehicle as own processes stopped early: one of them died.
    Carries what ran (``episodes``, ``rows``; the last may be ``aborted``) and the (scenario
    name, seed) of the episodes that did not run."""

    def __init__(self, reason: str, episodes: list[Episode], rows: list[dict],
                 not_run: list[tuple[str, int]]) -> None:  # fmt: skip
        super().__init__(reason)
        self.reason, self.episodes, self.rows, self.not_run = reason, episodes, rows, not_run

    def summary(self) -> dict:
        """The ``aborted`` entry of summary.json."""
        last = self.rows[-1] if self.rows and self.rows[-1]["outcome"] == "aborted" else None
        return {
            "reason": self.reason,
            "episode": None if last is None else {"scenario": last["scenario"],
                                                  "seed": last["seed"]},
            "not_run": [{"scenario": n, "seed": s} for n, s in self.not_run],
        }  # fmt: skip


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
    row = episode_metrics(ep, planner, wall_s=time.perf_counter() - t0)
    if ep.abort_reason is not None:
        row["abort_reason"] = ep.abort_reason
    return ep, row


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
    :meth:`cavplan.services.remote.RemoteMec.transport`); with it the episodes run one after the
    other in this process; ``cav_for(scn)``: the vehicle's software of an episode (e.g.
    :meth:`cavplan.services.remote.RemoteMec.cav`, the vehicle process), default in this process.

    ``workers`` > 1 runs the episodes in that many processes (each with its own planner of
    the given planner's class, junction and configuration);
    the results are the same as with one (every episode has its own seeded generators), only
    the measured times differ.

    With ``transport_for`` or ``cav_for`` the run stops with :class:`RunAborted` when an
    episode ends ``aborted`` or, after the first episode, one of them raises
    :class:`cavplan.v2x.link.LinkError` (a process has died; before it, the LinkError itself).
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

        def aborted(reason: str, rest: list) -> RunAborted:
            return RunAborted(reason, [r[0] for r in results], [r[1] for r in results],
                              [(j[0].name, j[1]) for j in rest])  # fmt: skip

        for i, (scn, seed, frames) in enumerate(jobs):
            try:
                transport = transport_for(scn) if transport_for is not None else None
                cav = cav_for(scn) if cav_for is not None else None
            except LinkError as exc:  # the MEC or the vehicle process has gone
                if not results:  # before the first episode: the run did not start
                    raise
                raise aborted(str(exc), jobs[i:]) from None
            results.append(_run_one(scn, seed, planner, frames, transport, cav))
            if progress:
                progress(f"{scn.name} seed {seed}: {results[-1][0].outcome}")
            if (reason := results[-1][0].abort_reason) is not None:
                raise aborted(reason, jobs[i + 1 :])
    return [r[0] for r in results], [r[1] for r in results]


def category_summary(rows: list[dict]) -> list[dict]:
    """Per scenario: episodes, outcomes, collisions (all, the CAV's, recorded drivers'),
    t_PGA mean and spread (max − min), worst metrics."""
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
                "collisions_cav": sum(r.get("collision_cav", r["collision"]) for r in rs),
                "collisions_recorded_driver": sum(
                    r.get("collision_recorded_driver", False) for r in rs
                ),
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


def link_health(rows: list[dict]) -> dict:
    """The ``lext_verification`` and ``mec_lost`` entries of summary.json, from the rows' link
    counters: the L_ext the vehicle's verifiers accepted and rejected (by kind) over the run,
    whether more than :data:`LEXT_REJECTED_WARN` were rejected (``warning``), and the episodes
    in which the MEC was lost (when, why)."""
    kinds: dict[str, int] = {}
    for r in rows:
        if r["outcome"] == "aborted":  # its vehicle's counters died with it
            continue
        for kind, n in (r.get("link") or {}).get("verifier", {}).items():
            kinds[kind] = kinds.get(kind, 0) + int(n)
    verification = None
    if kinds:
        accepted = kinds.pop("accepted", 0)
        rejected = sum(kinds.values())
        fraction = rejected / (accepted + rejected) if accepted + rejected else 0.0
        by_kind = {k: n for k, n in kinds.items() if n}
        zenoh = any((r.get("link") or {}).get("transport") == "zenoh" for r in rows)
        warning = fraction > LEXT_REJECTED_WARN
        cause = None
        if zenoh and warning and {"bad_signature", "unknown_signer"} & set(by_kind):
            cause = "the MEC's signing key does not match the vehicle's trust store"
        verification = {"accepted": accepted, "rejected": rejected,
                        "rejected_fraction": fraction, "rejected_by_kind": by_kind,
                        "warn_above": LEXT_REJECTED_WARN, "warning": warning,
                        "likely_cause": cause}  # fmt: skip
    lost = [{"scenario": r["scenario"], "seed": r["seed"], **r["link"]["mec_lost"]}
            for r in rows if (r.get("link") or {}).get("mec_lost")]  # fmt: skip
    return {"lext_verification": verification, "mec_lost": lost}


def health_warnings(health: dict) -> list[str]:
    """One line per problem of :func:`link_health` (for the console)."""
    out = []
    v = health.get("lext_verification")
    if v is not None and v["warning"]:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(v["rejected_by_kind"].items(),
                                                         key=lambda kn: -kn[1]))  # fmt: skip
        line = (f"{v['rejected']} of {v['accepted'] + v['rejected']} L_ext rejected by the "
                f"vehicle's verifier ({100 * v['rejected_fraction']:.1f} % > "
                f"{100 * v['warn_above']:g} %; {kinds})")  # fmt: skip
        out.append(line + (f"; likely cause: {v['likely_cause']}" if v["likely_cause"] else ""))
    for m in health.get("mec_lost", []):
        out.append(f"the MEC was lost at t = {m['t']:.2f} s in {m['scenario']} seed {m['seed']}: "
                   f"{m['reason']}")  # fmt: skip
    return out


TRAJECTORY_COLUMNS = ("t_s", "x_m", "y_m", "yaw_rad", "v_mps", "steer_rad", "a_mps2", "s_m",
                      "d_m")  # fmt: skip


def write_trajectories(out_dir: Path, episodes: list[Episode]) -> Path:
    """The CAV's executed trajectory of each episode as ``out_dir/SCENARIO-SEED.csv``, one row
    per physics step, columns :data:`TRAJECTORY_COLUMNS` (SI units, map frame; s and d on the
    route). Returns ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for ep in episodes:
        table = np.column_stack([ep.t, ep.state[:, :6], ep.s, ep.d])
        np.savetxt(out_dir / f"{ep.scenario.name}-{ep.seed}.csv", table, delimiter=",",
                   fmt="%.6g", header=",".join(TRAJECTORY_COLUMNS), comments="")  # fmt: skip
    return out_dir


def write_results(
    out_dir: Path, episodes: list[Episode], rows: list[dict], planner: Planner,
    animate: tuple[str, int] | None, progress: Callable[[str], None] | None = None,
    aborted: dict | None = None,
) -> dict[str, Path]:  # fmt: skip
    """summary.json, the CAV's trajectory per episode (:func:`write_trajectories`), the PNG
    figures, the animation (if its episode ran) and report.html.
    summary.json: the rows, the per-scenario summary, :func:`link_health` and ``aborted``
    (:meth:`RunAborted.summary`, None for a run that ran to its end)."""
    from cavplan.viz import episode_plots, report
    from cavplan.viz.animation import animate_episode

    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    from cavplan.studies.metadata import run_metadata

    seeds = sorted({r["seed"] for r in rows if "seed" in r})
    summary = {"run": run_metadata(seeds), "episodes": rows, "scenarios": category_summary(rows),
               **link_health(rows), "aborted": aborted}  # fmt: skip
    files["summary"] = out_dir / "summary.json"
    files["summary"].write_text(json.dumps(jsonable(summary), indent=1) + "\n")
    files["trajectories"] = write_trajectories(out_dir / "trajectories", episodes)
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
    files["report"] = report.write_report(out_dir, rows, summary["scenarios"], files,
                                          summary["run"])  # fmt: skip
    return files
