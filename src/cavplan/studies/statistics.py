"""A campaign's figures from its rows (:func:`aggregate`): per planner and per fault class the
collision rate with its Clopper–Pearson 95 % bound, the time to the PGA, jerk (executed and
planned), d_Lane and planning time, and per planner the mean ratio of its time to the PGA to
the oracle's and the creeper's on the same episodes; :func:`table_markdown` as a table."""

from __future__ import annotations

import numpy as np
from scipy.stats import binomtest

from cavplan.studies.campaign import jerk_over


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
