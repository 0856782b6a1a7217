"""Monte Carlo campaigns: many randomized closed-loop episodes on Dask, resumable, aggregated.

Episode i of a campaign with seed S is drawn from ``SeedSequence([S, i])`` (the same i gives
the same episode on any machine and in any order): the main-road traffic (0–4 vehicles on the
target lane, merge times spread over ±12 s of the CAV's free merge, a share turning off before
the junction, 0–2 on the opposite lane), the CAV's initial speed, the link's latency and loss,
and a MEC fault (none in 60 %, else outage, offset, ghost or missing, starting 8–16 s in). Each
episode runs once per planner:

- ``full``: the paper's planner with L_ext and the online p_rel;
- ``t2t_ci``: the same with track-to-track fusion by covariance intersection;
- ``ego_only``: the same planner without external information (no MEC).

Results go to ``results.jsonl``, one line per (episode, planner), appended as they finish; a
rerun with the same output directory skips what is there. :func:`aggregate` gives per planner
and per fault class the collision rate with its Clopper–Pearson 95 % bound, the time to the PGA,
jerk, d_Lane and planning time.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
from scipy.stats import beta

from cavplan.sim.scenario import BUILTIN, EGO_FREE_MERGE_TIME, MainRoadVehicle, Scenario

PLANNERS = ("full", "t2t_ci", "ego_only")
FAULTS = ("none", "outage", "offset", "ghost", "missing")


def sample_scenario(seed: int, index: int) -> Scenario:
    """Episode ``index`` of the campaign with ``seed`` (module docstring)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    vehicles = []
    for _ in range(int(rng.integers(0, 5))):
        turn = rng.random() < 0.25
        vehicles.append(MainRoadVehicle(
            t_merge=float(EGO_FREE_MERGE_TIME + rng.uniform(-12.0, 12.0)),
            turn_off_x=float(rng.uniform(-45.0, -20.0)) if turn else None,
        ))  # fmt: skip
    for _ in range(int(rng.integers(0, 3))):
        vehicles.append(
            MainRoadVehicle(
                lane="opposite", t_merge=float(EGO_FREE_MERGE_TIME + rng.uniform(-8, 8))
            )
        )
    fault = "none" if rng.random() < 0.6 else str(rng.choice(FAULTS[1:]))
    lat_min = float(rng.uniform(0.005, 0.03))
    base = BUILTIN["no_traffic"]
    return base.model_copy(update={
        "name": f"mc{index}", "category": "custom", "vehicles": tuple(vehicles),
        "ego_v0": float(rng.uniform(6.0, 9.5)), "duration": 45.0,
        "link": base.link.model_copy(update={"latency_min": lat_min,
                                             "latency_max": lat_min + float(rng.uniform(0, 0.03)),
                                             "loss": float(rng.choice([0.0, 0.0, 0.1, 0.5]))}),
        "mec_fault": fault, "fault_start": float(rng.uniform(8.0, 16.0)),
    })  # fmt: skip


_PLANNERS: dict = {}


def _planner(name: str):
    """One planner per worker process and variant (built on first use)."""
    if name not in _PLANNERS:
        from cavplan.config import EnvironmentParams, PlannerConfig
        from cavplan.planning.planner import Planner
        from cavplan.road.junction import load_builtin

        cfg = PlannerConfig()
        if name == "t2t_ci":
            cfg = PlannerConfig(environment=EnvironmentParams(fusion="t2t_ci"))
        _PLANNERS[name] = Planner(load_builtin("occluded_yield_junction"), cfg)
    return _PLANNERS[name]


def run_job(job: tuple[int, int, str]) -> dict:
    """Run (seed, index, planner) and return its result row (JSON-ready)."""
    import time

    from cavplan.metrics.episode import episode_metrics
    from cavplan.sim.episode import run_episode

    seed, index, planner_name = job
    scn = sample_scenario(seed, index)
    fault = scn.mec_fault  # the episode's fault class (no effect without the MEC)
    if planner_name == "ego_only":
        scn = scn.model_copy(update={"external": False, "mec_fault": "none"})
    planner = _planner(planner_name)
    t0 = time.perf_counter()
    ep = run_episode(scn, index, planner, record_frames=False)
    m = episode_metrics(ep, planner, wall_s=time.perf_counter() - t0)
    keep = (
        "outcome",
        "collision",
        "t_pga",
        "min_d_lane",
        "max_abs_jerk",
        "p95_abs_jerk",
        "plan_p99_ms",
        "p_rel_min",
        "fallback_reaction_s",
        "decision_external",
        "wall_s",
    )
    row = {k: m[k] for k in keep}
    row.update(index=index, seed=seed, planner=planner_name, fault=fault,
               vehicles=len(scn.vehicles), loss=scn.link.loss)  # fmt: skip
    return row


def _key(row: dict) -> tuple[int, str]:
    return int(row["index"]), str(row["planner"])


def load_results(path: Path) -> list[dict]:
    """The rows of ``results.jsonl`` (a torn last line from an interrupted run is skipped)."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def run_campaign(
    out_dir: Path, episodes: int, seed: int = 0, planners: Iterable[str] = PLANNERS,
    client=None, progress: Callable[[dict], None] | None = None,
) -> tuple[list[dict], int]:  # fmt: skip
    """Run what is missing of the campaign in ``out_dir`` on the Dask ``client`` (or here, one
    after the other, if None); returns (all rows, number run now)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "results.jsonl"
    rows = load_results(path)
    done = {_key(r) for r in rows if r.get("seed") == seed}
    todo = [(seed, i, p) for i in range(episodes) for p in planners if (i, p) not in done]
    with path.open("a") as f:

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
            from distributed import as_completed

            futures = client.map(run_job, todo, pure=False)
            for fut in as_completed(futures):
                record(fut.result())
    return [r for r in rows if r.get("seed") == seed and r["index"] < episodes], len(todo)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided Clopper–Pearson interval of a binomial rate k/n at ``level``."""
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def _stats(rows: list[dict]) -> dict:
    n = len(rows)
    k = sum(bool(r["collision"]) for r in rows)
    t = np.array([r["t_pga"] for r in rows if r["t_pga"] is not None], dtype=float)
    lo, hi = clopper_pearson(k, n) if n else (0.0, 1.0)

    def col(name, fn):
        vals = [r[name] for r in rows if r.get(name) is not None]
        return float(fn(vals)) if vals else None

    return {
        "episodes": n, "collisions": k, "collision_rate": k / n if n else None,
        "collision_rate_ci95": (lo, hi), "merged": sum(r["outcome"] == "merged" for r in rows),
        "t_pga_mean": float(t.mean()) if t.size else None,
        "t_pga_p50": float(np.percentile(t, 50)) if t.size else None,
        "t_pga_p95": float(np.percentile(t, 95)) if t.size else None,
        "max_abs_jerk": col("max_abs_jerk", np.max),
        "p95_abs_jerk_mean": col("p95_abs_jerk", np.mean),
        "min_d_lane": col("min_d_lane", np.min), "plan_p99_ms_max": col("plan_p99_ms", np.max),
    }  # fmt: skip


def aggregate(rows: list[dict]) -> dict:
    """Per planner, and per planner and fault class: :func:`_stats` of the rows."""
    out: dict = {"planners": {}, "faults": {}}
    for p in dict.fromkeys(r["planner"] for r in rows):
        mine = [r for r in rows if r["planner"] == p]
        out["planners"][p] = _stats(mine)
        for f in dict.fromkeys(r["fault"] for r in mine):
            out["faults"][f"{p}/{f}"] = _stats([r for r in mine if r["fault"] == f])
    return out
