"""Monte Carlo campaigns: many randomized closed-loop episodes on Dask, resumable, aggregated.

Episode i of a campaign with seed S is drawn from ``SeedSequence([S, i])`` (the same i gives
the same episode on any machine and in any order): the main-road traffic (0–4 vehicles on the
target lane, merge times spread over ±12 s of the CAV's free merge, a share turning off before
the junction, 0–2 on the opposite lane), the CAV's initial speed, the link's latency and loss,
and one fault class (none in 40 %, else one of :data:`FAULTS` alike, starting 8–16 s in; sensor
noise ×5 from the start). The L_ext link is secured (encoded, signed, verified) in every
episode. Each episode runs once per planner (:data:`PLANNERS`), all behind the planner
interface:

- ``full``: the paper's planner with L_ext and the online p_rel;
- ``t2t_ci``: the same with track-to-track fusion by covariance intersection;
- ``ego_only``: the same planner without external information (no MEC);
- ``creeper``: the Autoware-like creeping baseline without external information
  (:mod:`cavplan.planning.creep`);
- ``set_based``: the paper's planner with L_ext, merging only with the set-based guarantee
  (``RiskParams.mode = "set_based"``);
- ``oracle``: the paper's planner knowing every vehicle exactly (no occlusion, no virtual
  vehicle, p_rel = 1; as it knows their speeds, it predicts them with 0.05 m/s² of process
  noise instead of 0.2): the efficiency limit.

The fault class of an episode is recorded for every planner (so rows pair up across
planners); faults of the MEC and the link do not touch the planners without L_ext.

Results go to ``results.jsonl``, one line per (episode, planner), appended as they finish; a
rerun with the same output directory skips what is there (rows of the same seed,
:data:`SAMPLER` version and :func:`code_fingerprint` only: another sampler draws other episodes,
other code drives them differently; such rows stay in the file but are neither resumed nor
aggregated). :func:`aggregate` gives per
planner and per fault class the collision rate with its Clopper–Pearson 95 % bound, the time
to the PGA, jerk (executed and planned), d_Lane and planning time, and per planner the mean
ratio of its time to the PGA to the oracle's and the creeper's on the same episodes.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

from cavplan.config import LimitParams
from cavplan.sim.scenario import BUILTIN, EGO_FREE_MERGE_TIME, MainRoadVehicle, Scenario
from cavplan.studies.results import (  # noqa: F401  (the campaign's results file, re-exported)
    KEY_FIELDS,
    REPORT_FIELDS,
    CampaignBusy,
    ResultsError,
    appending,
    load_results,
    row_error,
    unique_rows,
)
from cavplan.studies.results import job_key as _key
from cavplan.v2x.faults import LINK_FAULTS, MEC_FAULTS

JERK_BOUND = LimitParams().jerk_max  # [m/s³] the comfort bound the campaign's planners use
SAMPLER = 2  # version of sample_scenario: rows of another version are not resumed or mixed
PLANNERS = ("full", "t2t_ci", "ego_only", "creeper", "set_based", "oracle")
FAULTS = ("none", *MEC_FAULTS[1:], *LINK_FAULTS[1:], "noise5")
NO_FAULT_SHARE = 0.4
_WITHOUT_MEC = ("ego_only", "creeper", "oracle")


# the sources that drive an episode of a campaign: the layers up to the metrics, the package
# data (maps, snapshots) and this module (sampling, jobs). Not: the command line, plots, the
# processes over Zenoh (a campaign runs in-process), studies' statistics and reports,
# benchmarks
FINGERPRINTED = (
    "config.py", "data", "io", "vehicle", "road", "safety", "longitudinal", "risk", "context",
    "behavior", "environment", "planning", "control", "maps", "v2x", "sim", "metrics",
    "studies/campaign.py",
)  # fmt: skip


def code_fingerprint(root: Path | None = None) -> str:
    """The first 12 hex digits of a SHA-256 over the sources of :data:`FINGERPRINTED` under
    ``root`` (default the installed :mod:`cavplan`), so rows of different code are not
    mixed."""
    return _fingerprint(Path(__file__).resolve().parents[1] if root is None else root)


@functools.cache
def _fingerprint(root: Path) -> str:
    h = hashlib.sha256()
    files = [f for part in FINGERPRINTED for f in [root / part, *(root / part).rglob("*")]]
    for f in sorted(set(files)):
        rel = f.relative_to(root).as_posix()
        if not f.is_file() or "__pycache__" in rel:
            continue
        h.update(rel.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def fault_update(fault: str, start: float) -> dict:
    """Scenario fields of a fault class (:data:`FAULTS`) starting at ``start`` [s]."""
    if fault in MEC_FAULTS:
        return {"mec_fault": fault, "fault_start": start}
    if fault in LINK_FAULTS:
        return {"link_fault": fault, "fault_start": start}
    if fault == "noise5":
        return {"noise_factor": 5.0}
    raise ValueError(f"unknown fault class {fault!r}; known: {', '.join(FAULTS)}")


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
    fault = "none" if rng.random() < NO_FAULT_SHARE else str(rng.choice(FAULTS[1:]))
    start = float(rng.uniform(8.0, 16.0))
    lat_min = float(rng.uniform(0.005, 0.03))
    base = BUILTIN["no_traffic"]
    return base.model_copy(update={
        "name": f"mc{index}", "category": "custom", "vehicles": tuple(vehicles),
        "ego_v0": float(rng.uniform(6.0, 9.5)), "duration": 45.0, "link_security": True,
        "link": base.link.model_copy(update={"latency_min": lat_min,
                                             "latency_max": lat_min + float(rng.uniform(0, 0.03)),
                                             "loss": float(rng.choice([0.0, 0.0, 0.1, 0.5]))}),
        **fault_update(fault, start),
    })  # fmt: skip


def fault_class(scn: Scenario) -> str:
    """The fault class (:data:`FAULTS`) of a campaign scenario."""
    if scn.mec_fault != "none":
        return scn.mec_fault
    if scn.link_fault != "none":
        return scn.link_fault
    return "noise5" if scn.noise_factor == 5.0 else "none"


_PLANNERS: dict = {}


def make_planner(name: str, junction=None):
    """The planner of a campaign variant (:data:`PLANNERS`) on ``junction`` (default: the
    built-in one)."""
    from cavplan.config import EnvironmentParams, PlannerConfig, RiskParams
    from cavplan.planning.creep import creep_planner
    from cavplan.planning.planner import Planner
    from cavplan.road.junction import load_builtin

    j = junction if junction is not None else load_builtin("occluded_yield_junction")
    if name == "creeper":
        return creep_planner(j)
    cfg = {
        "t2t_ci": PlannerConfig(environment=EnvironmentParams(fusion="t2t_ci")),
        "set_based": PlannerConfig(risk=RiskParams(mode="set_based")),
        "oracle": PlannerConfig(risk=RiskParams(virtual_vehicle=False, sigma_accel=0.05)),
    }.get(name, PlannerConfig())
    return Planner(j, cfg)


def planner_scenario(scn: Scenario, name: str) -> Scenario:
    """The episode as the planner variant ``name`` drives it (no MEC for the ego-only ones,
    the oracle's perception)."""
    if name not in _WITHOUT_MEC:
        return scn
    update = {"external": False, "mec_fault": "none", "link_fault": "none"}
    if name == "oracle":
        update["perception"] = "oracle"
    return scn.model_copy(update=update)


def _planner(name: str):
    """One planner per worker process and variant (built on first use)."""
    if name not in _PLANNERS:
        _PLANNERS[name] = make_planner(name)
    return _PLANNERS[name]


KEEP = (
    "outcome", "collision", "collision_with", "t_pga", "t_pga_context", "min_d_lane",
    "max_abs_jerk", "p95_abs_jerk", "planned_jerk_max", "planned_jerk_max_all",
    "planned_jerk_max_nominal", "fail_safe_cycles", "jerk_relaxed_cycles", "emergency_cycles",
    "risk_relaxed_cycles", "fallback_cycles",
    "plan_p99_ms", "p_rel_min", "fallback_reaction_s", "decision_external", "wall_s",
)  # fmt: skip


def run_job(job: tuple[int, int, str] | tuple[int, int, str, str]) -> dict:
    """Run (seed, index, planner[, code fingerprint of the submitting side]) and return its
    result row (JSON-ready). A worker whose code differs from the fingerprint given refuses
    (RuntimeError): a cluster must run the code the results are keyed on."""
    import time

    from cavplan.metrics.episode import episode_metrics
    from cavplan.sim.episode import run_episode

    seed, index, planner_name = job[:3]
    code = code_fingerprint()
    if len(job) > 3 and job[3] != code:
        raise RuntimeError(f"worker code {code} differs from the campaign's {job[3]}")
    scn = sample_scenario(seed, index)
    fault = fault_class(scn)
    scn = planner_scenario(scn, planner_name)
    planner = _planner(planner_name)
    t0 = time.perf_counter()
    ep = run_episode(scn, index, planner, record_frames=False)
    m = episode_metrics(ep, planner, wall_s=time.perf_counter() - t0)
    row = {k: m[k] for k in KEEP}
    row.update(index=index, seed=seed, sampler=SAMPLER, code=code, planner=planner_name,
               fault=fault, vehicles=len(scn.vehicles), loss=scn.link.loss)  # fmt: skip
    return row


def campaign_rows(rows: Iterable[dict], seed: int, code: str) -> list[dict]:
    """The rows of the campaign with ``seed``, this sampler version and code fingerprint, one
    per job (:func:`unique_rows`)."""
    return unique_rows(r for r in rows if r.get("seed") == seed and r.get("sampler") == SAMPLER
                       and r.get("code") == code)  # fmt: skip


# row counts of the cycles in which Algorithm 1's first pass (every class with the comfort
# bound) found no valid candidate, and the planner went on to a later pass (planning.planner):
# ``fallback_cycles`` counts them all; rows of code before it (8e224fd and older, without the
# second chance) show them as the cycles that were jerk-relaxed, risk-relaxed or emergency
FALLBACK_COUNTS = ("jerk_relaxed_cycles", "risk_relaxed_cycles", "emergency_cycles")


def first_pass_failed(row: dict) -> bool:
    """True if in some cycle of the row's episode Algorithm 1's first pass had no valid
    candidate (``fallback_cycles``, or of older rows :data:`FALLBACK_COUNTS`). Of a row where
    it is False every driven plan was the first pass's choice: a change of the planner
    confined to what follows that pass drives its episode exactly as before (the rows a redo,
    :func:`redo_keys`, may leave alone). A row with neither raises ValueError."""
    if row.get("fallback_cycles") is not None:
        return row["fallback_cycles"] > 0
    if any(row.get(k) is None for k in FALLBACK_COUNTS):
        raise ValueError(f"row of episode {row.get('index')} {row.get('planner')} has no "
                         "fall-back counts: cannot tell whether its first pass failed")  # fmt: skip
    return any(row[k] > 0 for k in FALLBACK_COUNTS)


def redo_keys(base_rows: Iterable[dict]) -> set[tuple[int, str]]:
    """(index, planner) of the base rows whose first pass failed somewhere."""
    return {_key(r) for r in base_rows if first_pass_failed(r)}


# row fields that differ between two runs of the same job (the machine's timing, the code)
ROW_TIMING = ("wall_s", "plan_p99_ms", "code")


def row_differences(a: dict, b: dict) -> list[str]:
    """The fields (but :data:`ROW_TIMING`) in which two rows of the same job differ, of those
    both have (a row of newer code may carry more)."""
    return sorted(k for k in set(a) & set(b) if k not in ROW_TIMING and a[k] != b[k])


@dataclass(frozen=True)
class Comparison:
    """Two campaigns' rows job by job (:func:`compare_rows`): how many jobs both have, those
    that differ as (index, planner, fields), and the jobs only one of them has."""

    compared: int
    differ: list[tuple[int, str, list[str]]]
    only_base: list[tuple[int, str]]
    only_other: list[tuple[int, str]]

    @property
    def identical(self) -> bool:
        return not (self.differ or self.only_base or self.only_other)


def compare_rows(base_rows: Iterable[dict], rows: Iterable[dict]) -> Comparison:
    """Each job's row of ``rows`` against the base's, all fields but :data:`ROW_TIMING`
    (whatever code each came from); a field only one row has is a difference too."""
    base = {_key(r): r for r in unique_rows(base_rows)}
    other = {_key(r): r for r in unique_rows(rows)}
    both = sorted(set(base) & set(other))
    differ = []
    for k in both:
        a, b = base[k], other[k]
        fields = sorted(f for f in set(a) | set(b) if f not in ROW_TIMING
                        and (f not in a or f not in b or a[f] != b[f]))  # fmt: skip
        if fields:
            differ.append((*k, fields))
    return Comparison(len(both), differ, sorted(set(base) - set(other)),
                      sorted(set(other) - set(base)))  # fmt: skip


def verify_sample(base_rows: Iterable[dict], k: int, seed: int = 0) -> set[tuple[int, str]]:
    """``k`` (index, planner) drawn at random (``seed``) from the base rows whose first pass
    never failed: the jobs a redo leaves alone, to be run again as a check."""
    keys = sorted(_key(r) for r in base_rows if not first_pass_failed(r))
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(keys), size=min(k, len(keys)), replace=False) if keys else []
    return {keys[int(i)] for i in pick}


def patched(base_rows: Iterable[dict], redo_rows: Iterable[dict]) -> list[dict]:
    """The base rows with each (index, planner) that ``redo_rows`` has replaced by its row."""
    new = {_key(r): r for r in redo_rows}
    return [new.get(_key(r), r) for r in base_rows]


def jerk_over(rows: Iterable[dict], key: str = "planned_jerk_max_nominal") -> int:
    """Rows whose ``key`` (a planned |jerk| [m/s³]) exceeds the comfort bound JERK_BOUND."""
    return sum((r.get(key) or 0.0) > JERK_BOUND + 1e-6 for r in rows)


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


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided Clopper–Pearson interval of a binomial rate k/n at ``level`` (scipy.stats'
    exact binomial interval)."""
    ci = binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    return float(ci.low), float(ci.high)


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
        "t_pga_context_mean": col("t_pga_context", np.mean),
        "planned_jerk_max": col("planned_jerk_max", np.max),
        "planned_jerk_max_all": col("planned_jerk_max_all", np.max),
        "planned_jerk_nominal_max": col("planned_jerk_max_nominal", np.max),
        "planned_jerk_nominal_p50": col("planned_jerk_max_nominal", np.median),
        "nominal_jerk_over_episodes": jerk_over(rows),
        "fail_safe_episodes": sum(bool(r.get("fail_safe_cycles")) for r in rows),
        "jerk_relaxed_episodes": sum(bool(r.get("jerk_relaxed_cycles")) for r in rows),
        "emergency_episodes": sum(bool(r.get("emergency_cycles")) for r in rows),
        "risk_relaxed_episodes": sum(bool(r.get("risk_relaxed_cycles")) for r in rows),
        "min_d_lane": col("min_d_lane", np.min), "plan_p99_ms_max": col("plan_p99_ms", np.max),
        "collisions_with": sorted({str(r.get("collision_with")) for r in rows if r["collision"]}),
    }  # fmt: skip


def t_pga_ratio(rows: list[dict], planner: str, reference: str, key: str = "t_pga") -> dict | None:
    """Mean t_PGA of ``planner`` over that of ``reference`` on the episodes both reached the
    PGA in (ratio of the means, and the mean of the per-episode ratios); ``key``
    "t_pga_context" counts from entering the merge context instead of the episode's start."""
    ref = {r["index"]: r.get(key) for r in rows if r["planner"] == reference}
    pairs = [(r[key], ref[r["index"]]) for r in rows if r["planner"] == planner
             and r.get(key) is not None and ref.get(r["index"]) is not None]  # fmt: skip
    if not pairs:
        return None
    a, b = np.array(pairs, dtype=float).T
    return {"episodes": len(pairs), "ratio_of_means": float(a.mean() / b.mean()),
            "mean_ratio": float(np.mean(a / b))}  # fmt: skip


def aggregate(rows: list[dict]) -> dict:
    """Per planner, and per planner and fault class: :func:`_stats` of the rows; per planner
    its t_PGA ratio to the oracle's and the creeper's (:func:`t_pga_ratio`), where present,
    from the episode's start ("ratios") and from entering the merge context
    ("ratios_context")."""
    out: dict = {"planners": {}, "faults": {}, "ratios": {}, "ratios_context": {}}
    names = list(dict.fromkeys(r["planner"] for r in rows))
    for p in names:
        mine = [r for r in rows if r["planner"] == p]
        out["planners"][p] = _stats(mine)
        for f in dict.fromkeys(r["fault"] for r in mine):
            out["faults"][f"{p}/{f}"] = _stats([r for r in mine if r["fault"] == f])
        for ref in ("oracle", "creeper"):
            if ref in names and ref != p:
                out["ratios"][f"{p}/{ref}"] = t_pga_ratio(rows, p, ref)
                out["ratios_context"][f"{p}/{ref}"] = t_pga_ratio(rows, p, ref, "t_pga_context")
    return out


def _fmt(v, d: int = 2) -> str:
    return "—" if v is None else f"{v:.{d}f}"


def table_markdown(summary: dict) -> str:
    """The comparison tables of a campaign summary (per planner, t_PGA ratios, per fault
    class) as Markdown."""
    head = ("| planner | episodes | merged | collisions | rate 95 % CI | t_PGA mean | p50 | p95 "
            "| t_PGA in context | planned \\|j\\| I≥1 max / p50 | eps. > bound | fail-safe eps. "
            "| executed \\|j\\| max | emergency eps. | risk-relaxed eps. | d_Lane min "
            "| plan p99 max [ms] |")  # fmt: skip
    cols = head.replace("\\|", "").count("|") - 1
    out = [f"# cavplan campaign: {summary.get('episodes')} episodes, seed {summary.get('seed')}",
           "", "## Per planner", "", head, "|" + "---|" * cols]  # fmt: skip

    def line(key: str, st: dict) -> str:
        lo, hi = st["collision_rate_ci95"]
        return (f"| {key} | {st['episodes']} | {st['merged']} | {st['collisions']} "
                f"| [{lo:.4f}, {hi:.4f}] | {_fmt(st['t_pga_mean'])} | {_fmt(st['t_pga_p50'])} "
                f"| {_fmt(st['t_pga_p95'])} | {_fmt(st.get('t_pga_context_mean'))} "
                f"| {_fmt(st.get('planned_jerk_nominal_max'))} / "
                f"{_fmt(st.get('planned_jerk_nominal_p50'))} "
                f"| {st.get('nominal_jerk_over_episodes', 0)} | {st.get('fail_safe_episodes', 0)} "
                f"| {_fmt(st['max_abs_jerk'])} | {st.get('emergency_episodes', 0)} "
                f"| {st.get('risk_relaxed_episodes', '—')} "
                f"| {_fmt(st['min_d_lane'], 3)} | {_fmt(st['plan_p99_ms_max'])} |")  # fmt: skip

    out += [line(k, st) for k, st in summary["planners"].items()]
    ratios, in_ctx = summary.get("ratios", {}), summary.get("ratios_context", {})
    if ratios:
        out += ["", "## Time to the PGA against the oracle and the creeper", "",
                "From the episode's start, and (last two columns) from entering the merge "
                "context.", "",
                "| planner / reference | paired episodes | ratio of means | mean ratio "
                "| in context: ratio of means | mean ratio |",
                "|---|---|---|---|---|---|"]  # fmt: skip
        for k, r in ratios.items():
            if r is not None:
                c = in_ctx.get(k)
                tail = (f"| {c['ratio_of_means']:.3f} | {c['mean_ratio']:.3f} |" if c
                        else "| — | — |")  # fmt: skip
                out.append(f"| {k} | {r['episodes']} | {r['ratio_of_means']:.3f} "
                           f"| {r['mean_ratio']:.3f} {tail}")  # fmt: skip
    out += ["", "## Per planner and fault class", "", head, "|" + "---|" * cols]
    out += [line(k, st) for k, st in sorted(summary["faults"].items())]
    return "\n".join(out) + "\n"
