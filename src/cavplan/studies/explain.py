"""Why a plan left the comfort bound on jerk: one campaign job replayed and its cycles judged.

:func:`explain_job` runs episode ``index`` of the campaign with ``seed`` again, as the planner
variant drives it (:func:`cavplan.studies.campaign.run_job` does the same; the same code gives
the same episode), and records every planning input. Each cycle whose chosen plan has I ≥ 1 and a
planned |jerk| above ``LimitParams.jerk_max`` on its driven part (what the campaign's
``planned_jerk_max_nominal`` counts) is planned again with ``exhaustive=True`` (every candidate
through the risk model) and summarised (:class:`CycleExplanation`): the ego's state, p_rel and
the source used, whether the CAV was committed (even its emergency brake would end past the
hold limit, in the priority lane),
the time since the ego's view first contradicted L_ext, and, of the candidates with I ≥ 1 that
keep the comfort bound over the whole horizon, how many there were, why Algorithm 1's pass
rejected them, and the least p_risk of those that failed only the risk constraint — the risk
the CAV would have had to accept to stay within the bound. :func:`markdown` tabulates them,
:func:`job_verdict` and :func:`verdict_markdown` sum up each job (committed after the fault,
the bound out of reach, or the risk a plan within it needed); :func:`plot_cycle`
draws the first such cycle's s–t diagram.

Nothing here changes how an episode runs (the module is outside the campaign's code
fingerprint).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cavplan.metrics.episode import FAIL_SAFE
from cavplan.planning import constraints as cc

CONTRADICTION = ("ghosts", "missed", "offset", "implausible")  # Evidence counts that contradict


@dataclass
class CycleExplanation:
    """One cycle whose plan (I ≥ 1) left the comfort bound on jerk (module docstring).

    Units: t, t_since_contradiction [s]; s, dist_to_line [m] (reference point, route s; the
    distance is to the reference with the front bumper at the yield line, negative past it);
    v [m/s]; a [m/s²]; jerk [m/s³]."""

    t: float
    s: float
    dist_to_line: float
    v: float
    a: float
    behavior: str
    importance: int
    jerk_next: float
    p_risk: float
    p_rel: float
    use_external: bool
    held: bool
    past_pnr: bool
    jerk_relaxed: bool
    risk_relaxed: bool
    t_since_contradiction: float | None
    candidates: int  # candidates with I >= 1 (Algorithm 1's pass)
    least_jerk: float | None  # least max |j| [m/s³] over the horizon of those that pass S_C
    comfortable: int  # candidates with I >= 1 within the bound over the whole horizon
    comfortable_status: dict = field(default_factory=dict)  # their Algorithm-1 statuses
    comfortable_min_p_risk: float | None = None  # least p_risk of those rejected only by risk
    p_risk_max: float = 0.0
    replay_matches: bool = True  # the exhaustive replay chose the same behaviour and plan


@dataclass
class JobExplanation:
    """A replayed campaign job: its row's figures and the cycles above the bound."""

    seed: int
    index: int
    planner: str
    fault: str
    fault_start: float | None
    outcome: str
    planned_jerk_max_nominal: float
    cycles: list[CycleExplanation]
    unmatched: int = 0  # cycles above the bound whose planning call was not found (a bug)

    def to_dict(self) -> dict:
        return asdict(self)


def _contradicted(evidence) -> bool:
    return evidence is not None and any(getattr(evidence, k, 0) for k in CONTRADICTION)


def explain_job(seed: int, index: int, planner_name: str = "full", keep: int = 1):
    """Replay (seed, index, planner_name) and explain its cycles above the comfort bound
    (module docstring). Returns (JobExplanation, the exhaustive PlanResult of the first ``keep``
    such cycles, with candidates, for :func:`plot_cycle`)."""
    from cavplan.metrics.episode import episode_metrics
    from cavplan.sim.episode import run_episode
    from cavplan.studies.campaign import (
        fault_class,
        make_planner,
        planner_scenario,
        sample_scenario,
    )

    scn = sample_scenario(seed, index)
    fault = fault_class(scn)
    scn = planner_scenario(scn, planner_name)
    planner = make_planner(planner_name)
    calls: list[tuple] = []  # (input, result) of every planning call, in order
    ep = run_episode(scn, index, planner, record_frames=False,
                     recorder=lambda inp, res: calls.append((inp, res)))  # fmt: skip
    m = episode_metrics(ep, planner)
    cfg = planner.config
    jmax = cfg.limits.jerk_max
    bound = np.inf if jmax is None else jmax
    by_t: dict[float, list] = {}
    for inp, res in calls:
        by_t.setdefault(round(inp.t_now, 9), []).append((inp, res))
    t_contra = None
    cycles, kept, unmatched = [], [], 0
    for info in ep.plans:
        if t_contra is None and _contradicted(info.evidence):
            t_contra = info.t  # the first contradiction
        if info.behavior in FAIL_SAFE or not info.jerk_next > bound + 1e-6:
            continue
        # the call whose plan was driven: the cycle's first, or its held re-plan (the second)
        at = by_t.get(round(info.t, 9), [])
        i_call = 1 if info.held else 0
        if len(at) <= i_call or not np.allclose(at[i_call][1].s, info.plan_s):
            unmatched += 1
            continue
        inp, res = at[i_call]
        full = planner.plan(inp, exhaustive=True, keep_candidates=True)
        comfy_status: Counter = Counter()
        risk_only, jerks, n = [], [], 0
        for c in full.candidates or ():
            if not c.bounded or int(np.max(c.importance, initial=0)) < 1:
                continue
            jk = np.max(np.abs(c.trajectories.j), axis=1)
            ok = ~cc.jerk_violation(c.trajectories.j, bound)  # the planner's own tolerance
            n += c.status.size
            jerks.extend(jk[np.isin(c.status, ("feasible", "risk", "jerk"))].tolist())
            comfy_status.update(str(r) for r in c.status[ok])
            sel = ok & (c.status == "risk")
            risk_only.extend(c.p_risk[sel].tolist())
        e = inp.ego
        cycles.append(
            CycleExplanation(
                t=info.t, s=info.s, dist_to_line=planner.s_stop_ref - info.s, v=e.v, a=e.a,
                behavior=info.behavior, importance=res.importance, jerk_next=info.jerk_next,
                p_risk=res.p_risk, p_rel=info.p_rel, use_external=res.use_external,
                held=info.held, past_pnr=res.past_pnr, jerk_relaxed=res.jerk_relaxed,
                risk_relaxed=res.risk_relaxed,
                t_since_contradiction=None if t_contra is None else info.t - t_contra,
                candidates=n, least_jerk=min(jerks) if jerks else None,
                comfortable=int(sum(comfy_status.values())),
                comfortable_status=dict(comfy_status),
                comfortable_min_p_risk=min(risk_only) if risk_only else None,
                p_risk_max=cfg.risk.p_risk_max,
                replay_matches=bool(full.behavior == res.behavior
                                    and np.allclose(full.s, res.s, atol=1e-6)),
            )
        )  # fmt: skip
        if len(kept) < keep:
            kept.append(full)
    job = JobExplanation(
        seed, index, planner_name, fault,
        fault_began(fault, scn.fault_start), ep.outcome,
        float(m["planned_jerk_max_nominal"]), cycles, unmatched,
    )  # fmt: skip
    return job, kept, planner


def _f(v, d: int = 2) -> str:
    return "–" if v is None else f"{v:.{d}f}"


def fault_began(fault: str, start: float) -> float | None:
    """When the fault class ``fault`` of a campaign episode began [s]: at ``start`` (the
    scenario's fault_start) for the faults of the MEC and the link, at 0 for sensor noise ×5
    (it acts from the start), never (None) without a fault."""
    if fault == "none":
        return None
    return 0.0 if fault == "noise5" else float(start)


def job_verdict(job: dict, jerk_max: float) -> dict:
    """What a replayed job (:meth:`JobExplanation.to_dict`, or its entry in explain.json)
    shows about its cycles above the comfort bound ``jerk_max`` [m/s³]:

    * ``committed_after_fault``: every such cycle came at or after the fault's start, with the
      CAV committed (even its emergency brake would end past the hold limit);
    * ``out_of_reach``: at the first such cycle no candidate with I ≥ 1 that passes S_C kept
      the bound over the horizon (its least jerk ``least_jerk`` is above ``jerk_max``);
    * ``risk_needed``: else the least p_risk of the candidates within the bound that failed
      only the risk constraint (None if there were none), against ``p_risk_max``.
    """
    cycles = job["cycles"]
    start = job.get("fault_start")
    first = cycles[0] if cycles else {}
    least = first.get("least_jerk")
    return {
        "index": job["index"],
        "fault": job["fault"],
        "cycles": len(cycles),
        "committed_after_fault": bool(cycles)
        and start is not None
        and all(c["past_pnr"] and c["t"] >= start for c in cycles),
        "out_of_reach": bool(cycles) and (least is None or least > jerk_max + 1e-9),
        "least_jerk": least,
        "risk_needed": first.get("comfortable_min_p_risk"),
        "p_risk_max": first.get("p_risk_max"),
    }


def verdict_counts(verdicts: list[dict]) -> str:
    """How many verdicts (:func:`job_verdict`) were committed after the fault, and how many had
    the bound out of reach, as the clause both this tool and the campaign report print."""
    committed = sum(v["committed_after_fault"] for v in verdicts)
    reach = sum(v["out_of_reach"] for v in verdicts)
    return (f"in {committed} of them every cycle above the bound came after the fault began, "
            f"with the CAV committed; in {reach} no candidate that passes S_C kept the bound "
            "at the first such cycle")  # fmt: skip


def verdict_markdown(verdicts: list[dict], jerk_max: float) -> str:
    """A line of counts and a row per job of :func:`job_verdict`."""
    lines = [
        f"{len(verdicts)} episodes above the bound ({jerk_max:g} m/s³, I ≥ 1); "
        f"{verdict_counts(verdicts)}.",
        "",
        "| episode | fault | cycles above | committed after the fault | first cycle: least jerk "
        "S_C-valid [m/s³] | least p_risk within the bound | p_risk,max |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in verdicts:
        lines.append(
            f"| {v['index']} | {v['fault']} | {v['cycles']} | "
            f"{'yes' if v['committed_after_fault'] else 'no'} | {_f(v['least_jerk'])} | "
            f"{_f(v['risk_needed'], 3)} | {_f(v['p_risk_max'])} |"
        )
    return "\n".join(lines) + "\n"


def markdown(jobs: list[JobExplanation]) -> str:
    """A table of the cycles above the comfort bound, one row per cycle, and per job."""
    lines = [
        "| episode | fault | t [s] | to line [m] | v [m/s] | behaviour | jerk [m/s³] | p_rel | "
        "source | committed | since contradiction [s] | cand. I≥1 | least jerk S_C-valid | "
        "comfortable cand. | of them: statuses | least p_risk of those | p_risk,max |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for job in jobs:
        for c in job.cycles:
            src = ("held L_ext" if c.held else "L_ext") if c.use_external else "L_ego"
            st = ", ".join(f"{k} {n}" for k, n in sorted(c.comfortable_status.items()))
            lines.append(
                f"| {job.index} | {job.fault} | {c.t:.2f} | {c.dist_to_line:.2f} | {c.v:.2f} | "
                f"{c.behavior} | {c.jerk_next:.2f} | {c.p_rel:.3f} | {src} | "
                f"{'yes' if c.past_pnr else 'no'} | {_f(c.t_since_contradiction)} | "
                f"{c.candidates} | {_f(c.least_jerk)} | {c.comfortable} | {st or '–'} | "
                f"{_f(c.comfortable_min_p_risk, 3)} | {c.p_risk_max:.2f} |"
            )
        if job.unmatched:
            lines.append(f"| {job.index} | {job.fault} | {job.unmatched} cycles above the "
                         "bound not matched to their planning call "
                         "| | | | | | | | | | | | | | |")  # fmt: skip
        if not job.cycles:
            lines.append(f"| {job.index} | {job.fault} | no cycle above the bound "
                         "| | | | | | | | | | | | | | |")  # fmt: skip
    return "\n".join(lines) + "\n"


def plot_cycle(result, junction, path: Path) -> Path:
    """The s–t diagram of an explained cycle (:func:`cavplan.viz.st_plot.plot_st`)."""
    from cavplan.viz.st_plot import plot_st

    return plot_st(result, junction, path)
