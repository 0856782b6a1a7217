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
aggregated).

This module draws the episodes and runs one job (:func:`run_job`); :mod:`cavplan.studies.runner`
runs a campaign's jobs on Dask, :mod:`cavplan.studies.statistics` aggregates its rows,
:mod:`cavplan.studies.report` writes the paired comparison.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
# data the episodes read (maps, snapshots; not the viewer's layout) and this module (sampling,
# jobs). Not: the command line, plots, the processes over Zenoh (a campaign runs in-process),
# the runner (it runs the jobs as they are), statistics and reports (they read rows), benchmarks
FINGERPRINTED = (
    "config.py", "data/maps", "data/snapshots", "io", "vehicle", "road", "safety",
    "longitudinal", "risk", "context", "behavior", "environment", "planning", "control", "maps",
    "v2x", "sim", "metrics",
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
    (whatever code each came from); a field only one row has is a difference too. A job is
    (seed, index, planner); the results name jobs by (index, planner)."""

    def jobs(rs: Iterable[dict]) -> dict:
        return {(r.get("seed"), *_key(r)): r for r in unique_rows(rs)}

    base, other = jobs(base_rows), jobs(rows)
    both = sorted(set(base) & set(other), key=str)
    differ = []
    for k in both:
        a, b = base[k], other[k]
        fields = sorted(f for f in set(a) | set(b) if f not in ROW_TIMING
                        and (f not in a or f not in b or a[f] != b[f]))  # fmt: skip
        if fields:
            differ.append((*k[1:], fields))
    return Comparison(len(both), differ, sorted((k[1:] for k in set(base) - set(other)), key=str),
                      sorted((k[1:] for k in set(other) - set(base)), key=str))  # fmt: skip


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
