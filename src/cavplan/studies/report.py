"""Paired statistics of a campaign's rows (:mod:`cavplan.studies.campaign`) for its report.

The planners of a campaign drive the same episodes, so they compare episode by episode:

* :func:`complete` keeps the episodes every planner has a row for (a campaign stopped part way
  has some episodes with fewer planners, which would bias a comparison);
* :func:`paired_ratio`: a planner's mean t_PGA over a reference's on the episodes both reached
  the PGA in, with a percentile bootstrap 95 % interval over the episodes, and the per-episode
  excess time [s] (mean, standard deviation, standard error, median, share above 5 s);
* :func:`fault_table`: the same per fault class, with the episodes where the planned jerk
  exceeded the comfort bound, had risk-relaxed cycles, or p_rel fell below 0.95;
* :func:`fallback_table`: per planner the episodes whose first pass of Algorithm 1 failed
  somewhere, and of them those above the comfort bound;
* :func:`explained_lines`: the episodes above the bound that `cavplan explain` replayed, and
  how many of them were committed after the fault in every such cycle;
* :func:`report_markdown`: all of it as Markdown.

Pure functions of the rows (JSON-ready dicts as in ``results.jsonl``); not part of the code
fingerprint, as they do not change how an episode runs.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import bootstrap

from cavplan.studies.campaign import JERK_BOUND, first_pass_failed, jerk_over

N_BOOT = 2000  # bootstrap resamples
BOOT_CHUNK = 2_000_000  # resampled episodes held in memory at a time
SLOW_S = 5.0  # [s] an episode counts as "much slower" than the reference beyond this


def complete(rows: list[dict], planners: list[str] | None = None) -> list[dict]:
    """The rows of the episodes that have a row for every planner in ``planners`` (default:
    every planner present)."""
    names = planners or list(dict.fromkeys(r["planner"] for r in rows))
    have: dict[int, set] = {}
    for r in rows:
        have.setdefault(int(r["index"]), set()).add(r["planner"])
    keep = {i for i, p in have.items() if set(names) <= p}
    return [r for r in rows if int(r["index"]) in keep and r["planner"] in names]


def _pairs(rows: list[dict], planner: str, ref: str, key: str) -> np.ndarray:
    """(n, 2) array of (planner, reference) values of ``key`` on the episodes where both are
    present (ordered by episode index)."""
    a = {r["index"]: r.get(key) for r in rows if r["planner"] == planner}
    b = {r["index"]: r.get(key) for r in rows if r["planner"] == ref}
    idx = sorted(i for i in a if a[i] is not None and b.get(i) is not None)
    return np.array([(a[i], b[i]) for i in idx], dtype=float).reshape(-1, 2)


def paired_ratio(
    rows: list[dict], planner: str, ref: str, key: str = "t_pga", n_boot: int = N_BOOT,
    seed: int = 0,
) -> dict | None:  # fmt: skip
    """Ratio of the mean ``key`` of ``planner`` to that of ``ref`` over the episodes both have
    it for, its percentile bootstrap 95 % interval (the episodes' pairs resampled with
    replacement, ``n_boot`` times, generator seeded with ``seed``), and the excess
    ``planner − ref`` per episode [s]; None without a common episode. With a single episode
    the interval and the spread of the excess are None (nothing to resample)."""
    p = _pairs(rows, planner, ref, key)
    n = p.shape[0]
    if n == 0:
        return None
    ex = p[:, 0] - p[:, 1]
    ci = sd = se = None
    if n > 1:
        boot = bootstrap(
            (p[:, 0], p[:, 1]), _ratio_of_means, paired=True, vectorized=True,
            n_resamples=n_boot, batch=max(1, BOOT_CHUNK // n),  # bounded memory at any n
            method="percentile", confidence_level=0.95, rng=np.random.default_rng(seed),
        )  # fmt: skip
        lo, hi = boot.confidence_interval
        ci, sd = (float(lo), float(hi)), float(ex.std(ddof=1))
        se = sd / np.sqrt(n)
    return {
        "episodes": n, "ratio_of_means": float(p[:, 0].mean() / p[:, 1].mean()), "ci95": ci,
        "mean": float(p[:, 0].mean()), "ref_mean": float(p[:, 1].mean()),
        "excess_mean": float(ex.mean()), "excess_sd": sd, "excess_se": se,
        "excess_median": float(np.median(ex)), "share_slower": float(np.mean(ex > SLOW_S)),
    }  # fmt: skip


def _ratio_of_means(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    """Ratio of the means of the paired samples a and b along ``axis``."""
    return a.mean(axis=axis) / b.mean(axis=axis)


def fault_table(rows: list[dict], planner: str, ref: str) -> list[dict]:
    """Per fault class (most episodes first): episodes of ``planner``, :func:`paired_ratio`
    against ``ref``, collisions, and the episodes with planned |jerk| above the comfort bound,
    with risk-relaxed cycles and with p_rel below 0.95."""
    mine = [r for r in rows if r["planner"] == planner]
    classes = sorted(dict.fromkeys(r["fault"] for r in mine),
                     key=lambda f: (-sum(r["fault"] == f for r in mine), f))  # fmt: skip
    out = []
    for f in classes:
        sub = [r for r in mine if r["fault"] == f]
        idx = {r["index"] for r in sub}
        ratio = paired_ratio([r for r in rows if r["index"] in idx], planner, ref, n_boot=500)
        out.append({
            "fault": f, "episodes": len(sub), "ratio": ratio,
            "collisions": sum(bool(r["collision"]) for r in sub),
            "jerk_over": jerk_over(sub, "planned_jerk_max_nominal"),
            "jerk_over_all": jerk_over(sub, "planned_jerk_max_all"),
            "risk_relaxed": sum(bool(r.get("risk_relaxed_cycles")) for r in sub),
            "p_rel_low": sum((r.get("p_rel_min") if r.get("p_rel_min") is not None else 1.0)
                             < 0.95 for r in sub),
        })  # fmt: skip
    return out


def _f(v, d: int = 3) -> str:
    return "—" if v is None else f"{v:.{d}f}"


def _ci(r: dict | None, d: int) -> str:
    if r is None or r["ci95"] is None:
        return "—"
    return f"[{r['ci95'][0]:.{d}f}, {r['ci95'][1]:.{d}f}]"


INCIDENTS_LISTED = 40  # rows of the incident table in report.md (the rest are counted)


def incidents(rows: list[dict]) -> list[dict]:
    """The rows that collided or did not merge (outcome other than "merged"), by planner in
    order of appearance, then episode."""
    order = {p: i for i, p in enumerate(dict.fromkeys(r["planner"] for r in rows))}
    bad = [r for r in rows if r["collision"] or r["outcome"] != "merged"]
    return sorted(bad, key=lambda r: (order[r["planner"]], int(r["index"])))


def _incident_lines(rows: list[dict]) -> list[str]:
    bad = incidents(rows)
    out = ["", "## Collisions and episodes without a merge", ""]
    if not bad:
        return out + ["None: every planner merged in every episode, without a collision."]
    counts = {}
    for r in bad:
        key = (r["planner"], "collision" if r["collision"] else r["outcome"])
        counts[key] = counts.get(key, 0) + 1
    out.append("; ".join(f"{p}: {n} {what}" for (p, what), n in counts.items()) + ".")
    out += ["", "| planner | episode | fault | outcome | collision with | risk-relaxed cycles "
            "| fail-safe cycles | emergency cycles |",
            "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in bad[:INCIDENTS_LISTED]:
        out.append(f"| {r['planner']} | {r['index']} | {r.get('fault')} | {r['outcome']} "
                   f"| {r.get('collision_with') or '—'} | {r.get('risk_relaxed_cycles')} "
                   f"| {r.get('fail_safe_cycles')} | {r.get('emergency_cycles')} |")  # fmt: skip
    if len(bad) > INCIDENTS_LISTED:
        out += ["", f"… and {len(bad) - INCIDENTS_LISTED} more (`results.jsonl`)."]
    return out


def report_markdown(
    rows: list[dict], planner: str | None = None, explained: dict | None = None
) -> str:
    """The paired comparison of ``planner`` (default: ``full`` if present, else the first
    planner that is neither the oracle nor the creeper) with the oracle and the creeper
    (where present), from the episode's start and from entering the merge context, and per
    fault class against the oracle, over the complete episodes of ``rows``; last the
    collisions and episodes without a merge (:func:`incidents`). ``explained``: the content
    of a `cavplan explain` explain.json, summed up under the fall-back passes
    (:func:`explained_lines`)."""
    rows = complete(rows)
    names = list(dict.fromkeys(r["planner"] for r in rows))
    n_ep = len({r["index"] for r in rows})
    out = [f"# Paired comparison: {n_ep} complete episodes ({', '.join(names)})", ""]
    if planner is None:
        others = [p for p in names if p not in ("oracle", "creeper")]
        planner = "full" if "full" in names else (others[0] if others else "oracle")
    if planner not in names:
        return "\n".join(out + [f"No rows of {planner!r}.", ""])
    wall = [r["wall_s"] for r in rows if r.get("wall_s") is not None]
    if wall:
        out += [f"Job time (`wall_s`): mean {np.mean(wall):.2f} s, total {np.sum(wall):.0f} s "
                f"over {len(wall)} jobs.", ""]  # fmt: skip
    out += [f"Excess: the planner's t_PGA minus the reference's in the same episode; bootstrap: "
            f"{N_BOOT} resamples of the episodes (500 per fault class).", "",
            "| pair | t_PGA from | episodes | ratio of means | bootstrap 95 % | mean [s] "
            "| ref. mean [s] | excess mean ± SE [s] | excess SD | excess median "
            f"| share of excess > {SLOW_S:g} s |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    pairs = [(planner, ref) for ref in ("oracle", "creeper") if ref in names and ref != planner]
    if planner != "oracle" and "oracle" in names and "creeper" in names:
        pairs.append(("oracle", "creeper"))
    for a, b in pairs:
        for key, label in (("t_pga", "start"), ("t_pga_context", "merge context")):
            r = paired_ratio(rows, a, b, key)
            if r is None:
                continue
            out.append(f"| {a}/{b} | {label} | {r['episodes']} | {r['ratio_of_means']:.4f} "
                       f"| {_ci(r, 4)} | {r['mean']:.2f} | {r['ref_mean']:.2f} "
                       f"| {r['excess_mean']:.2f} ± {_f(r['excess_se'], 2)} "
                       f"| {_f(r['excess_sd'], 2)} | {r['excess_median']:.2f} "
                       f"| {100 * r['share_slower']:.1f} % |")  # fmt: skip
    if "oracle" in names and planner != "oracle":
        out += ["", f"## {planner} per fault class, against the oracle", "",
                "t_PGA, ratio and interval over the episodes both reached the PGA in (paired).",
                "", "| class | episodes | collisions | paired | t_PGA [s] | oracle [s] | ratio "
                f"| bootstrap 95 % | eps. planned \\|j\\| > {JERK_BOUND:g}: I ≥ 1 / all "
                "| risk-relaxed eps. | p_rel min < 0.95 |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for t in fault_table(rows, planner, "oracle"):
            r = t["ratio"]
            out.append(f"| {t['fault']} | {t['episodes']} | {t['collisions']} "
                       f"| {r['episodes'] if r else 0} "
                       f"| {_f(r and r['mean'], 2)} | {_f(r and r['ref_mean'], 2)} "
                       f"| {_f(r and r['ratio_of_means'])} | {_ci(r, 3)} "
                       f"| {t['jerk_over']} / {t['jerk_over_all']} "
                       f"| {t['risk_relaxed']} | {t['p_rel_low']} |")  # fmt: skip
    out += _fallback_lines(rows)
    if explained is not None:
        out += explained_lines(rows, explained)
    out += _incident_lines(rows)
    return "\n".join(out) + "\n"


def fallback_table(rows: list[dict]) -> list[dict]:
    """Per planner: episodes, those in which Algorithm 1's first pass failed in some cycle
    (:func:`cavplan.studies.campaign.first_pass_failed`; rows without the counts are left out), and
    of those the ones above the comfort bound (planned, I ≥ 1)."""
    out = []
    for p in dict.fromkeys(r["planner"] for r in rows):
        sub = [r for r in rows if r["planner"] == p]
        failed, known = [], 0
        for r in sub:
            try:
                if first_pass_failed(r):
                    failed.append(r)
            except ValueError:  # a row without the counts
                continue
            known += 1
        out.append({"planner": p, "episodes": len(sub), "known": known,
                    "first_pass_failed": len(failed), "jerk_over": jerk_over(failed),
                    "jerk_over_all_rows": jerk_over(sub)})  # fmt: skip
    return out


def _fallback_lines(rows: list[dict]) -> list[str]:
    out = ["", "## Fall-back passes", "",
           "Episodes in which the first pass of Algorithm 1 (every class within the comfort "
           "bound) had no valid candidate in some cycle, so that a later pass or the emergency "
           "brake planned it; only those can leave the bound.", "",
           "| planner | episodes | with fall-back cycles | of them above the bound "
           "| above the bound in all |", "|---|---|---|---|---|"]  # fmt: skip
    for t in fallback_table(rows):
        unknown = t["episodes"] - t["known"]
        note = f" ({unknown} rows without the counts)" if unknown else ""
        out.append(f"| {t['planner']} | {t['episodes']} | {t['first_pass_failed']}{note} "
                   f"| {t['jerk_over']} | {t['jerk_over_all_rows']} |")  # fmt: skip
    return out


def explained_lines(rows: list[dict], explained: dict) -> list[str]:
    """The replayed episodes above the comfort bound (``explained``: a `cavplan explain`
    explain.json) against the rows' own: how many of the rows' episodes above the bound were
    replayed, and in how many of those every cycle above it came after the fault with the CAV
    committed, or no candidate passing S_C kept the bound (:func:`cavplan.studies.explain.
    job_verdict`)."""
    from cavplan.studies.explain import job_verdict, verdict_counts

    planner = explained.get("planner", "full")
    bound = explained.get("jerk_max", JERK_BOUND)
    seeds = {r.get("seed") for r in rows}
    if explained.get("seed", 0) not in seeds:
        return ["", f"explain.json is of seed {explained.get('seed')}, the rows of seed "
                f"{', '.join(map(str, sorted(seeds)))}: left out."]  # fmt: skip
    over = [r for r in complete(rows) if r["planner"] == planner and jerk_over([r])]
    idx = sorted({int(r["index"]) for r in over})
    verdicts = {v["index"]: v for v in (job_verdict(j, bound) for j in explained["jobs"])}
    seen = [verdicts[i] for i in idx if i in verdicts]
    missing = [i for i in idx if i not in verdicts]
    codes = sorted({str(r.get("code")) for r in over} - {str(explained.get("code"))})
    out = ["", f"Replayed with `cavplan explain` (explain.json, code {explained.get('code')}): "
           f"{len(seen)} of the {len(idx)} {planner} episodes above the bound; "
           f"{verdict_counts(seen)}."]  # fmt: skip
    if missing:
        shown = ", ".join(map(str, missing[:20])) + (" …" if len(missing) > 20 else "")
        out.append(f"Not replayed: {shown} (run `cavplan explain --from DIR`).")
    if codes:
        out.append(f"The rows are of code {', '.join(codes)}: the replay ran on other code.")
    return out
