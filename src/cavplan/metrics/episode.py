"""Metrics of one closed-loop episode (paper Sec. V, plus safety and timing figures).

All from the recorded physics-rate trajectory of the CAV and the planner records:

* ``t_pga`` [s]: first time the CAV's centre is at or past s_PGA (None if never); ``t_merge``
  likewise for the merge point s_exit; ``t_pga_context`` [s]: from entering the merge context
  to the PGA (the junction itself, without the common approach);
* ``min_d_lane`` [m]: minimum of d_Lane (eqs. 14–15) of the CAV's box on its lane (the minor
  road, then the target lane) over the episode;
* ``max_abs_jerk`` [m/s³]: maximum of |da/dt| of the executed acceleration, by central
  differences at the physics step (the paper recovered jerk by numerical differentiation too),
  while the CAV moves (the instant of coming to rest is left out, see :func:`rolling`);
  ``p95_abs_jerk`` its 95th percentile; ``planned_jerk_max`` [m/s³]: max |j| of the chosen
  plans over the part executed before the next cycle, emergency brakes left out
  (``planned_jerk_max_all``: with them; their ramp is ``jerk_emergency`` by design;
  ``planned_jerk_max_nominal``: the plans with I ≥ 1 only, which the comfort bound
  ``LimitParams.jerk_max`` covers, unless no candidate within it was valid
  (``jerk_relaxed_cycles``); ``fallback_cycles``: cycles whose plan was not the choice of
  Algorithm 1's first pass (every class within the bound) but of a later pass or the
  emergency brake; ``fail_safe_cycles``: cycles that chose a fail-safe stop (I = 0)
  or the emergency brake);
  ``max_abs_a`` [m/s²]; ``max_lat_acc`` [m/s²] =
  max |δ v² / (l (1 + (v/v_char)²))| (eq. 13);
* ``collision_cav`` / ``collision_recorded_driver``: the collision's party by the rule of
  :mod:`cavplan.sim.attribution` (a recorded driver only under ``traffic="replay"``; every
  other collision is the CAV's); ``traffic``: who drove the main road;
* ``min_gap`` [m]: smallest box-to-box distance to another vehicle (sampled at the planner
  rate), ``min_ttc`` [s]: smallest time to collision on the target lane (None if never closing);
* ``stop_time`` [s]: time at rest (v < 0.05 m/s) with the centre within 1 m of the yield-line
  reference; ``emergency_cycles``: cycles that fell back to the emergency brake;
* ``nmpc_p50_ms`` / ``nmpc_p99_ms``: lateral NMPC solve time; ``nmpc_fallbacks``: solves
  replaced by the shifted previous solution or the fail-safe (None / 0 with the baseline).
* ``plan_p50_ms`` / ``plan_p99_ms``: planning time per cycle; ``p_risk_decision``: p_risk of the
  last cycle in which the CAV could still stop before the yield line, before it passed its
  point of no return (the cycle that committed it to the merge), and ``behavior_decision`` its
  behaviour; ``risk_relaxed_cycles``: cycles past that point in which no merge was within
  p_risk,max and the least risky one was driven; ``decision_external``: whether that cycle
  used L_ext; ``p_rel_min``: the lowest p_rel of the episode; ``fallback_reaction_s``: time
  from the start of a MEC or link fault to the first cycle planned on L_ego alone or with the
  last usable L_ext held (None without a fault).
* ``corrupt_objects``: objects with a corrupt field, summed over the cycles, that the planner
  placed as worst-case occupants; ``unplaced_objects``: those without a usable position, whose
  source's region then counted as unobserved (:mod:`cavplan.environment.relevance`, rule 1).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from cavplan.metrics.lane_keeping import d_lane
from cavplan.planning.planner import Planner
from cavplan.sim.attribution import RECORDED_DRIVER
from cavplan.sim.episode import Episode
from cavplan.vehicle.model import VehicleModel, lateral_acceleration

STANDSTILL = 0.05  # [m/s]
FAIL_SAFE = ("fail_safe", "fail_safe_emergency")  # the behaviours of importance 0


def _first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    i = np.flatnonzero(mask)
    return None if i.size == 0 else float(t[i[0]])


def _none_if_inf(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def lane_margin(ep: Episode, planner: Planner) -> np.ndarray:
    """d_Lane [m] at every recorded step (the ego lane's boundaries B_l, B_r)."""
    lane = planner.junction.ego_lane
    c = planner.config.vehicle
    st = ep.state
    return d_lane(st[:, 0], st[:, 1], st[:, 2], lane.left, lane.right, c.length, c.width)


def jerk(ep: Episode) -> np.ndarray:
    """Executed longitudinal jerk [m/s³] by central differences of the acceleration."""
    if ep.t.size < 2:
        return np.zeros_like(ep.t)
    return np.gradient(ep.state[:, 5], ep.t)


def rolling(ep: Episode) -> np.ndarray:
    """Samples (T,) whose difference stencil lies where the CAV moves (v ≥ STANDSTILL at the
    sample and both neighbours): at the moment of stopping the brakes' hold sets a to 0 within
    one physics step, a jump whose difference quotient scales with 1/dt and says nothing
    about the planned motion."""
    v = ep.state[:, 3] >= STANDSTILL
    out = v.copy()
    out[1:] &= v[:-1]
    out[:-1] &= v[1:]
    return out


def _reaction(ep: Episode) -> float | None:
    """Time [s] from the start of a MEC or link fault to the first cycle planned without the
    current L_ext: on L_ego alone, or with the last usable L_ext held (``commit_hold``)."""
    scn = ep.scenario
    if scn.mec_fault == "none" and scn.link_fault == "none":
        return None
    t = next((p.t for p in ep.plans
              if p.t >= scn.fault_start and (not p.use_external or p.held)), None)  # fmt: skip
    return None if t is None else float(t - scn.fault_start)


def _time_in_merge_context(ep: Episode, planner: Planner) -> float | None:
    """Time [s] from entering the merge context to the PGA (None if the PGA is never reached)."""
    merge = next(c for c in planner.contexts if c.kind == "merge")
    t_pga = _first_time(ep.t, ep.s >= planner.junction.s_pga)
    t_in = _first_time(ep.t, ep.s >= merge.s_start)
    return None if t_pga is None or t_in is None else float(t_pga - t_in)


def episode_metrics(
    ep: Episode, planner: Planner, model: VehicleModel | None = None, wall_s: float | None = None
) -> dict:
    """The summary row of one episode (module docstring); JSON-ready."""
    j = planner.junction
    model = model or VehicleModel(wheelbase=planner.config.vehicle.wheelbase)
    st, t = ep.state, ep.t
    v, a = st[:, 3], st[:, 5]
    moving = rolling(ep)
    jk = np.abs(jerk(ep))[moving] if moving.any() else np.zeros(1)
    lat = np.abs(lateral_acceleration(v, st[:, 4], model))
    dl = lane_margin(ep, planner)
    times = np.array([p.total_ms for p in ep.plans])
    at_line = (v < STANDSTILL) & (np.abs(ep.s - planner.s_stop_ref) < 1.0)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    first_past = next((i for i, p in enumerate(ep.plans) if p.past_pnr), None)
    decision = ep.plans[first_past - 1] if first_past else None
    behaviours = Counter(p.behavior for p in ep.plans)
    sim_s = float(t[-1]) if t.size else 0.0
    ctrl_ms = np.array([c.solve_ms for c in ep.control])
    return {
        "scenario": ep.scenario.name,
        "category": ep.scenario.category,
        "seed": ep.seed,
        "outcome": ep.outcome,
        "collision": ep.collision,
        "collision_with": ep.collision_with,
        # whose (sim.attribution): the CAV's, or a recorded driver's who could not react
        "collision_cav": ep.collision and ep.collision_fault != RECORDED_DRIVER,
        "collision_recorded_driver": ep.collision and ep.collision_fault == RECORDED_DRIVER,
        "traffic": ep.scenario.traffic,
        "t_pga": _first_time(t, ep.s >= j.s_pga),
        "t_merge": _first_time(t, ep.s >= j.s_exit),
        "t_pga_context": _time_in_merge_context(ep, planner),
        "min_d_lane": float(np.min(dl)),
        "max_abs_jerk": float(np.max(jk)),
        "planned_jerk_max": max(
            (p.jerk_next for p in ep.plans if p.behavior != "fail_safe_emergency"), default=0.0
        ),
        "planned_jerk_max_all": max((p.jerk_next for p in ep.plans), default=0.0),
        "planned_jerk_max_nominal": max(
            (p.jerk_next for p in ep.plans if p.behavior not in FAIL_SAFE), default=0.0
        ),
        "fail_safe_cycles": int(sum(behaviours.get(b, 0) for b in FAIL_SAFE)),
        "p95_abs_jerk": float(np.percentile(jk, 95)),
        "max_abs_a": float(np.max(np.abs(a))),
        "max_lat_acc": float(np.max(lat)),
        "min_gap": _none_if_inf(ep.min_gap),
        "min_ttc": _none_if_inf(ep.min_ttc),
        "stop_time": float(np.count_nonzero(at_line) * dt),
        "emergency_cycles": int(behaviours.get("fail_safe_emergency", 0)),
        "risk_relaxed_cycles": int(sum(p.risk_relaxed for p in ep.plans)),
        # objects with a corrupt field, summed over the cycles: placed as worst-case occupants,
        # and without a usable position (their source's region counted as unobserved)
        "corrupt_objects": int(sum(getattr(p, "n_corrupt", 0) for p in ep.plans)),
        "unplaced_objects": int(sum(getattr(p, "n_unplaced", 0) for p in ep.plans)),
        "jerk_relaxed_cycles": int(sum(p.jerk_relaxed for p in ep.plans)),
        "fallback_cycles": int(sum(not p.first_pass for p in ep.plans)),
        "plan_p50_ms": float(np.percentile(times, 50)) if times.size else None,
        "plan_p99_ms": float(np.percentile(times, 99)) if times.size else None,
        "controller": ep.scenario.controller,
        "nmpc_p50_ms": float(np.percentile(ctrl_ms, 50)) if ctrl_ms.size else None,
        "nmpc_p99_ms": float(np.percentile(ctrl_ms, 99)) if ctrl_ms.size else None,
        "nmpc_fallbacks": int(sum(c.source != "solver" for c in ep.control)),
        "p_risk_decision": None if decision is None else float(decision.p_risk),
        "behavior_decision": None if decision is None else decision.behavior,
        "decision_external": None if decision is None else bool(decision.use_external),
        "p_rel_min": min((p.p_rel for p in ep.plans), default=None),
        "fallback_reaction_s": _reaction(ep),
        "behaviors": dict(behaviours),
        "simulated_s": sim_s,
        "wall_s": wall_s,
        "real_time_factor": None if not wall_s else sim_s / wall_s,
        "link": dict(ep.link_stats),
    }
