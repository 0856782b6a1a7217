"""`cavplan bench`: planning-cycle time on the merge situation with five objects.

For each requested option count the sampling density is set so that the merge context offers
about that many behaviour options; the planner then runs `cycles` planning cycles on the same
snapshot. The floor is measured in the same run: evaluating s, v, a of the very same candidates
(the classes the planner explored) on the same grid — the analytic OCP and nothing else
(`candidates.evaluate_sva`: the solve and the compiled evaluation, no cost, no checks).
`floor_ratio` = median over cycles of cycle time / floor time (each pair run back to back;
`floor_ratio_of_p50` = p50(cycle) / p50(floor) is reported too). Memory: peak RSS of the
process and the RSS growth between cycle 1,000 and the end of a long run (`memory_cycles`).
"""

from __future__ import annotations

import copy
import os
import time

import numpy as np

from cavplan.config import PlannerConfig
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.longitudinal.candidates import evaluate_sva
from cavplan.planning.planner import Planner
from cavplan.road.junction import Junction, load_builtin
from cavplan.studies.metadata import machine

# five external objects on the target lane [target-lane s, speed]: a dense stream from the left
BENCH_OBJECTS = ((188.0, 8.0), (160.0, 8.3), (140.0, 7.5), (115.0, 8.0), (90.0, 8.2))
BENCH_EGO_S = 135.0
BENCH_EGO_V = 4.2


def bench_input(junction: Junction) -> PlanningInput:
    """The merge snapshot of the benchmark: ego in the S-curve, five cars from the left."""
    xy = junction.ego_route.point_at(np.array([BENCH_EGO_S]))[0]
    yaw = float(junction.ego_route.heading_at(np.array([BENCH_EGO_S]))[0])
    centre = junction.target_lane.centre
    objs = []
    for i, (s, v) in enumerate(BENCH_OBJECTS):
        p = centre.point_at(np.array([s]))[0]
        h = float(centre.heading_at(np.array([s]))[0])
        objs.append(ObjectState(f"car{i}", float(p[0]), float(p[1]), h, v, "external", 0.0))
    ego = EgoState(float(xy[0]), float(xy[1]), yaw, BENCH_EGO_V, 0.0, 0.0)
    return PlanningInput(ego, tuple(objs), p_rel=0.98, t_now=0.0, external_timestamp=0.0)


def _option_count(planner: Planner, inp: PlanningInput, cfg: PlannerConfig) -> int:
    """Options L_B offers on the snapshot under cfg's sampling (contexts do not depend on it)."""
    probe = copy.copy(planner)
    probe.config = cfg
    return sum(g.batch.size for g in probe.prepare(inp).groups)


def sampling_for(
    options: int, junction: Junction, inp: PlanningInput, base: PlannerConfig
) -> PlannerConfig:
    """Merge sampling (v_PNR × v_PGA × arrival times) whose options total is nearest `options`.

    The count is measured on the snapshot itself (sampled options that break the minimum segment
    duration are dropped, and gap-aligned times depend on the objects), by bisection on the
    number of arrival times for a few velocity grids.
    """
    best: tuple[int, PlannerConfig] | None = None
    planner = Planner(junction, base)
    side = max(2, round((options / 12) ** 0.5))
    for n1 in range(max(1, side - 2), side + 3):
        for n3 in (n1 - 1, n1, n1 + 1):
            if n3 < 1:
                continue

            def cfg_for(n_t: int, n1=n1, n3=n3) -> PlannerConfig:
                samp = base.sampling.model_copy(
                    update={"merge_v_pnr": n1, "merge_v_pga": n3, "merge_times": n_t}
                )
                return base.model_copy(update={"sampling": samp})

            lo, hi = 1, 120
            while lo < hi:  # smallest n_t with count ≥ options
                mid = (lo + hi) // 2
                if _option_count(planner, inp, cfg_for(mid)) >= options:
                    hi = mid
                else:
                    lo = mid + 1
            for n_t in (lo - 1, lo):
                if n_t < 1:
                    continue
                cfg = cfg_for(n_t)
                err = abs(_option_count(planner, inp, cfg) - options)
                if best is None or err < best[0]:
                    best = (err, cfg)
    assert best is not None
    return best[1]


def _rss_mb() -> float:
    import psutil

    return psutil.Process(os.getpid()).memory_info().rss / 2**20


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _percentiles(x: list[float]) -> tuple[float, float]:
    a = np.asarray(x) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def run_case(junction: Junction, options: int, cycles: int, progress=None) -> dict:
    """Benchmark one option count; returns the JSON record."""
    inp = bench_input(junction)
    cfg = sampling_for(options, junction, inp, PlannerConfig())
    planner = Planner(junction, cfg)
    result = planner.plan(inp)  # warm-up (numba kernel load)
    prepared = planner.prepare(inp)
    x0, groups = prepared.x0, prepared.groups
    explored = [g for g in groups if g.importance >= result.importance]
    cycle, floor = [], []
    for _ in range(cycles):
        t0 = time.perf_counter()
        res = planner.plan(inp)
        t1 = time.perf_counter()
        for g in explored:
            evaluate_sva(x0, g.batch, planner.t)
        t2 = time.perf_counter()
        cycle.append(t1 - t0)
        floor.append(t2 - t1)
        if progress is not None:
            progress()
    p50, p99 = _percentiles(cycle)
    f50, f99 = _percentiles(floor)
    merge_options = sum(g.batch.size for g in groups if g.kind == "merge")
    return {
        "options": res.options_total,
        "merge_options": merge_options,
        "options_evaluated": res.options_evaluated,
        "behavior": res.behavior,
        "p_risk": res.p_risk,
        "cycles": cycles,
        "p50_ms": p50,
        "p99_ms": p99,
        "mean_ms": float(np.mean(cycle) * 1e3),
        "candidates_per_s": res.options_evaluated / (p50 / 1e3),
        "floor_p50_ms": f50,
        "floor_p99_ms": f99,
        # the cycle and its floor run back to back: the median of the per-pair ratios is
        # robust to the machine's speed drifting during the run (a shared VM here)
        "floor_ratio": float(np.median(np.asarray(cycle) / np.asarray(floor))),
        "floor_ratio_of_p50": p50 / f50,
    }


def run_memory(junction: Junction, options: int, cycles: int, progress=None) -> dict:
    """RSS after 1,000 warm-up cycles and after `cycles` cycles in total."""
    inp = bench_input(junction)
    planner = Planner(junction, sampling_for(options, junction, inp, PlannerConfig()))
    warm = min(1000, cycles)
    rss = []
    for i in range(cycles):
        planner.plan(inp)
        if i + 1 == warm:
            rss.append(_rss_mb())
        if progress is not None:
            progress()
    rss.append(_rss_mb())
    return {
        "memory_cycles": cycles,
        "rss_after_warmup_mb": rss[0],
        "rss_end_mb": rss[-1],
        "rss_growth_mb": rss[-1] - rss[0],
        "peak_rss_mb": _peak_rss_mb(),
    }


SIM_SCENARIO = "gap:duration=30,past_pga=130"  # runs the full 30 s (the route is long enough)


def run_simulation(episodes: int, progress=None) -> dict:
    """Real-time factor of the closed loop: simulated s per wall s (and per CPU s of this
    process; everything runs in one thread) for ``episodes`` seeds of a 30 s gap episode with
    the default 10 ms physics step and 10 Hz planner. The planner is built (and its kernels
    loaded) before timing; each episode's share of planning time is reported too."""
    from cavplan.sim.episode import run_episode
    from cavplan.sim.scenario import parse_scenario

    planner = Planner(load_builtin("occluded_yield_junction"))
    scn = parse_scenario(SIM_SCENARIO)
    run_episode(parse_scenario("gap:duration=2"), 0, planner, record_frames=False)  # warm-up
    rows = []
    for seed in range(episodes):
        w0, c0 = time.perf_counter(), time.process_time()
        ep = run_episode(scn, seed, planner, record_frames=False)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        plan_s = sum(p.total_ms for p in ep.plans) / 1e3
        rows.append(
            {
                "seed": seed,
                "outcome": ep.outcome,
                "simulated_s": float(ep.t[-1]),
                "wall_s": wall,
                "cpu_s": cpu,
                "real_time_factor": float(ep.t[-1]) / wall,
                "planning_share": plan_s / wall,
            }
        )
        if progress:
            progress()
    rtf = [r["real_time_factor"] for r in rows]
    return {
        "scenario": SIM_SCENARIO,
        "episodes": rows,
        "real_time_factor_median": float(np.median(rtf)),
        "real_time_factor_min": float(np.min(rtf)),
    }


def run(
    options: tuple[int, ...] = (100, 1000),
    cycles: int = 300,
    memory_cycles: int = 0,
    map_name: str = "occluded_yield_junction",
    progress=None,
    sim_episodes: int = 0,
) -> dict:
    junction = load_builtin(map_name)
    out = {
        "machine": machine(),
        "cases": [run_case(junction, n, cycles, progress) for n in options],
    }
    if memory_cycles:
        out["memory"] = run_memory(junction, max(options), memory_cycles, progress)
    if sim_episodes:
        out["simulation"] = run_simulation(sim_episodes, progress)
    return out
