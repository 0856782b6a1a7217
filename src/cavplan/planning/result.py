"""What one planning cycle returns: the decision, its trajectory and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cavplan.longitudinal.candidates import Trajectories


@dataclass(frozen=True)
class CandidateSet:
    """All candidates of one importance class as evaluated (for plots and diagnostics).

    status: "feasible", a rejection reason, or "pruned_by_cost"; p_risk NaN where not evaluated.
    pass_name: the pass of :data:`cavplan.planning.passes.PASSES` that judged them
    ("algorithm1", "second_chance", "jerk_relaxed", "risk_relaxed": later passes judge the same
    candidates again, differently); bounded: that pass kept the comfort bound on jerk.
    """

    kind: np.ndarray
    importance: np.ndarray
    trajectories: Trajectories
    status: np.ndarray
    cost: np.ndarray
    p_risk: np.ndarray
    pass_name: str = "algorithm1"
    bounded: bool = True


@dataclass(frozen=True)
class PlanResult:
    """The optimal longitudinal trajectory T*_∥ and the chosen behaviour option B*.

    behavior: kind of B* ("merge", "gentle_stop", …, or "fail_safe_emergency" when no option was
    valid); feasible: False only for that emergency fallback. past_pnr: even the emergency brake
    would end past the yield line (Planner.committed); risk_relaxed: past the PNR no merge was
    within p_risk,max, so the least risky one was taken. Arrays
    t, s, v, a, j on the grid
    [s, m, m/s, m/s², m/s³]; targets (N_t, 3) and target_times (N_t,) of B*; t_pga [s] or None.
    """

    behavior: str
    importance: int
    context: str
    targets: np.ndarray
    target_times: np.ndarray
    t_pga: float | None
    cost: float
    p_risk: float
    feasible: bool
    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    options_total: int
    options_evaluated: int
    rejections: dict[str, int]
    p_rel_used: float
    use_external: bool
    end_of_sight: float
    relevant_objects: tuple[str, ...]
    dropped_objects: dict[str, tuple[str, ...]]
    # objects with a corrupt field, placed as worst-case occupants; and those without a usable
    # position, whose source's region counted as unobserved (environment.relevance, rule 1)
    corrupt_objects: tuple[str, ...] = ()
    unplaced_objects: tuple[str, ...] = ()
    past_pnr: bool = False
    risk_relaxed: bool = False
    jerk_relaxed: bool = False  # no candidate within the comfort bound: the cheapest without it
    # chosen by Algorithm 1's first pass (every class within the comfort bound); False for a
    # choice of a later pass (second chance, jerk- or risk-relaxed) and the emergency brake
    first_pass: bool = True
    pass_name: str = "algorithm1"  # the pass that chose (passes.PASSES), or "emergency_brake"
    timings_ms: dict[str, float] = field(default_factory=dict)
    candidates: tuple[CandidateSet, ...] | None = None

    def to_dict(self) -> dict:
        """JSON-ready summary (the keys `cavplan plan --json` prints)."""
        return {
            "behavior": self.behavior,
            "importance": self.importance,
            "context": self.context,
            "feasible": self.feasible,
            "past_pnr": self.past_pnr,
            "risk_relaxed": self.risk_relaxed,
            "jerk_relaxed": self.jerk_relaxed,
            "pass": self.pass_name,
            "cost": self.cost,
            "p_risk": self.p_risk,
            "t_pga": self.t_pga,
            "targets": [
                {"s": float(x[0]), "v": float(x[1]), "a": float(x[2]), "t_f": float(tf)}
                for x, tf in zip(self.targets, self.target_times, strict=True)
            ],
            "options_total": self.options_total,
            "options_evaluated": self.options_evaluated,
            "rejections": dict(self.rejections),
            "p_rel_used": self.p_rel_used,
            "use_external": self.use_external,
            "end_of_sight_m": self.end_of_sight,
            "relevant_objects": list(self.relevant_objects),
            "dropped_objects": {k: list(v) for k, v in self.dropped_objects.items()},
            "corrupt_objects": list(self.corrupt_objects),
            "unplaced_objects": list(self.unplaced_objects),
            "timings_ms": dict(self.timings_ms),
            "trajectory": {
                "t": self.t.tolist(),
                "s": self.s.tolist(),
                "v": self.v.tolist(),
                "a": self.a.tolist(),
            },
        }
