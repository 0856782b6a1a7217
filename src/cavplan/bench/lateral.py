"""`cavplan bench lateral`: solve time of the lateral NMPC against IPOPT on the same OCPs.

The problems are the OCPs the NMPC tracker posed in closed-loop episodes (S-curve, merging,
stopping; initial offsets), replayed exactly: the same initial state, reference, warm start and
augmented-Lagrangian multipliers. Each is solved by the default solver (``al-gn``) and, in the
same run, by IPOPT to a tight tolerance (1e-8, warm-started from the same guess) as the
reference optimum; optionally by CasADi's ``sqpmethod`` and ``fatrop`` too (the measurement
behind the choice of the default). Reported: p50 / p99 solve time [ms] and iterations per
solver, ``ipopt_ratio`` = IPOPT's median time / al-gn's median time, and the relative cost
difference (J_al-gn − J_IPOPT) / max(J_IPOPT, 10⁻³) (median, p95, max over the problems where
both succeeded; the floor keeps standstill OCPs, whose optimum is ~10⁻⁶, from dividing by
zero), plus the largest constraint violation of the al-gn solutions.
"""

from __future__ import annotations

import time

import numpy as np

from cavplan.control import nmpc

COST_FLOOR = 1e-3  # denominator floor: a standing vehicle's optimum is ~1e-6
LATERAL_SCENARIOS = (
    "no_traffic:duration=25",
    "gap:duration=25",
    "stop:duration=25",
    "no_traffic:duration=12,ego_d0=0.3,ego_dpsi0=0.0873",
)


def collect_problems(scenarios=LATERAL_SCENARIOS, seed: int = 0, every: int = 1) -> list[tuple]:
    """The OCPs (x0, ref, guess, multipliers, t) of closed-loop episodes with the NMPC; every
    ``every``-th is kept."""
    from cavplan.planning.planner import Planner
    from cavplan.road.junction import load_builtin
    from cavplan.sim.episode import make_tracker, run_episode
    from cavplan.sim.scenario import parse_scenario
    from cavplan.vehicle.model import VehicleModel

    planner = Planner(load_builtin("occluded_yield_junction"))
    out: list[tuple] = []
    for spec in scenarios:
        scn = parse_scenario(spec)
        model = VehicleModel(wheelbase=planner.config.vehicle.wheelbase, tau_delta=scn.steer_lag)
        tracker = make_tracker(scn, planner.junction.ego_route, model,
                               planner.config.limits.a_perp_max, record=True)  # fmt: skip
        run_episode(scn, seed, planner, record_frames=False, tracker=tracker)
        out.extend(tracker.problems[::every])
    return out


def _stats(ms: list[float]) -> tuple[float, float]:
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def run_lateral(problems: list[tuple], params: nmpc.NmpcParams, others: bool = False,
                progress=None) -> dict:  # fmt: skip
    """Solve ``problems`` with al-gn and IPOPT (and sqpmethod, fatrop if ``others``)."""
    solvers = {
        "al-gn": nmpc.LateralMpc(params),
        "ipopt": nmpc.LateralMpc(params, solver="ipopt", tol=1e-8, max_iter=500),
    }
    if others:
        solvers["sqpmethod"] = nmpc.LateralMpc(params, solver="sqpmethod", tol=1e-6, max_iter=50)
        solvers["fatrop"] = nmpc.LateralMpc(params, solver="fatrop", tol=1e-6, max_iter=200)
    x0, ref, guess, lam, _ = problems[0]
    for m in solvers.values():  # warm-up (first call overheads)
        m.solve(x0, ref, guess, multipliers=lam)
    res: dict[str, dict] = {k: {"ms": [], "iter": [], "cost": [], "ok": []} for k in solvers}
    viol = []
    for x0, ref, guess, lam, _ in problems:
        for name, m in solvers.items():
            kw = {"multipliers": lam} if name == "al-gn" else {}
            tic = time.perf_counter()
            sol = m.solve(x0, ref, guess, **kw)
            wall = 1e3 * (time.perf_counter() - tic)
            r = res[name]
            r["ms"].append(wall)
            r["iter"].append(sol.iterations)
            r["cost"].append(sol.cost)
            r["ok"].append(sol.ok)
            if name == "al-gn":
                bound = nmpc.a_perp_bounds(x0, params, ref)
                viol.append(nmpc.constraint_violation(sol.X, sol.U, params, bound))
        if progress:
            progress()
    out: dict = {"problems": len(problems), "horizon_steps": params.steps, "dt": params.dt}
    for name, r in res.items():
        p50, p99 = _stats(r["ms"])
        out[name] = {
            "p50_ms": p50, "p99_ms": p99, "max_ms": float(np.max(r["ms"])),
            "iterations_mean": float(np.mean(r["iter"])),
            "iterations_max": int(np.max(r["iter"])), "failed": int(np.sum(~np.array(r["ok"]))),
        }  # fmt: skip
    a, b = res["al-gn"], res["ipopt"]
    both = np.array(a["ok"]) & np.array(b["ok"])
    rel = (np.array(a["cost"])[both] - np.array(b["cost"])[both]) / np.maximum(
        np.abs(np.array(b["cost"])[both]), COST_FLOOR
    )
    out.update(
        p50_ms=out["al-gn"]["p50_ms"],
        p99_ms=out["al-gn"]["p99_ms"],
        iterations_mean=out["al-gn"]["iterations_mean"],
        ipopt_ratio=out["ipopt"]["p50_ms"] / out["al-gn"]["p50_ms"],
        cost_rel_diff=float(np.median(rel)) if rel.size else float("nan"),
        cost_rel_diff_p95=float(np.percentile(rel, 95)) if rel.size else float("nan"),
        cost_rel_diff_max=float(np.max(rel)) if rel.size else float("nan"),
        max_violation=float(np.max(viol)),
        compared=int(both.sum()),
    )
    return out
