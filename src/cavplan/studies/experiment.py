"""`cavplan experiment paper`: the seed paper's Section V, in closed-loop simulation.

The paper reports real drives; here the same experiments run in the simulator, each with the
paper's number beside the measured one:

- **Fig. 3, lane keeping**: 15 merges (3 seeds of each category without, before, gap, behind,
  stop): d_Lane over s; the paper saw minima of 0.2–0.4 m, the worst 0.1 m.
- **Fig. 4, timing per category**: 3 merges each without others, before, behind and after
  stopping: the spread (max − min) of the arrival time t_f at the PGA; the paper: ≈ 0.1 s
  without and before, 1.65 s behind, 1.15 s after stopping (with a standstill at the line).
- **Fig. 5, gap merges**: 9 merges into gaps whose front vehicle passes the merge point 1–5 s
  before the CAV's free-merge time (seed i for the i-th): class 1 (t_f within
  ``CLASS1_MARGIN`` of the free merge: reacts mainly to the vehicle at the gap's end) and
  class 2 (synchronises with the vehicle ahead of the gap); the paper: 4 and 5 runs, class 1
  spread ≈ 0.5 s.
- **Fig. 6, changing environment**: 6 merges where the main-road vehicle turns off so that a gap
  opens: t_f spread; the paper ≈ 2.75 s.
- **Fig. 7, full trajectories**: v, a and jerk of a stop, a gap and a behind merge: the paper's
  jerk stayed below 0.1 m/s³ with peaks ≤ 0.25 m/s³ (comfortable up to ≈ 1.5 m/s³).
"""

from __future__ import annotations

import numpy as np

from cavplan.sim.scenario import BUILTIN, EGO_FREE_MERGE_TIME, MainRoadVehicle, Scenario

CLASS1_MARGIN = 0.75  # [s] over the free merge's mean t_f: a class-1 gap merge
GAP_LEADS = tuple(np.round(np.linspace(1.0, 5.0, 9), 2))  # front vehicle ahead of T0 [s]

PAPER = {
    "d_lane_typical_m": (0.2, 0.4),
    "d_lane_worst_m": 0.1,
    "spread_no_traffic_s": 0.1,
    "spread_before_s": 0.1,
    "spread_behind_s": 1.65,
    "spread_stop_s": 1.15,
    "gap_class_sizes": (4, 5),
    "spread_gap_class1_s": 0.5,
    "spread_turn_off_s": 2.75,
    "jerk_typical_max": 0.1,
    "jerk_peak_max": 0.25,
}


def gap_scenario(lead: float) -> Scenario:
    """The gap category with the front vehicle ``lead`` [s] ahead of the CAV's free merge."""
    base = BUILTIN["gap"]
    front = MainRoadVehicle(t_merge=EGO_FREE_MERGE_TIME - lead)
    rear = MainRoadVehicle(t_merge=EGO_FREE_MERGE_TIME + 8.0)
    return base.model_copy(update={"name": f"gap_lead{lead:g}", "vehicles": (front, rear)})


def jobs() -> list[tuple[str, Scenario, int]]:
    """(figure, scenario, seed) of every episode of the experiment."""
    out = []
    for cat in ("no_traffic", "before", "gap", "behind", "stop"):
        for seed in range(3):
            out.append(("fig3_fig4", BUILTIN[cat], seed))
    for i, lead in enumerate(GAP_LEADS):
        out.append(("fig5", gap_scenario(float(lead)), i))
    for seed in range(6):
        out.append(("fig6", BUILTIN["turn_off"], seed))
    return out


def _spread(vals) -> float | None:
    vals = [v for v in vals if v is not None]
    return float(max(vals) - min(vals)) if len(vals) >= 2 else None


def compare(rows: list[dict]) -> dict:
    """The measured counterparts of :data:`PAPER` from the episodes' metric rows (with a
    ``figure`` key each)."""
    f34 = [r for r in rows if r["figure"] == "fig3_fig4"]
    by_cat: dict[str, list[dict]] = {}
    for r in f34:
        by_cat.setdefault(r["category"], []).append(r)
    d_lane = [r["min_d_lane"] for r in f34]
    free = [r["t_pga"] for r in by_cat.get("no_traffic", []) if r["t_pga"] is not None]
    t_free = float(np.mean(free)) if free else None
    gap = [r for r in rows if r["figure"] == "fig5"]
    for r in gap:
        r["gap_class"] = (
            1 if t_free is not None and r["t_pga"] is not None
            and r["t_pga"] <= t_free + CLASS1_MARGIN else 2
        )  # fmt: skip
    c1 = [r["t_pga"] for r in gap if r["gap_class"] == 1]
    turn = [r for r in rows if r["figure"] == "fig6"]
    examples = [by_cat[c][0] for c in ("stop", "gap", "behind") if by_cat.get(c)]
    jerks = [r["p95_abs_jerk"] for r in examples]
    peaks = [r["max_abs_jerk"] for r in examples]
    return {
        "d_lane_min_m": [float(x) for x in d_lane],
        "d_lane_typical_m": (float(np.percentile(d_lane, 10)), float(np.percentile(d_lane, 90))),
        "d_lane_worst_m": float(min(d_lane)),
        "spread_no_traffic_s": _spread(r["t_pga"] for r in by_cat.get("no_traffic", [])),
        "spread_before_s": _spread(r["t_pga"] for r in by_cat.get("before", [])),
        "spread_behind_s": _spread(r["t_pga"] for r in by_cat.get("behind", [])),
        "spread_stop_s": _spread(r["t_pga"] for r in by_cat.get("stop", [])),
        "stop_standstill_s": [r["stop_time"] for r in by_cat.get("stop", [])],
        "gap_class_sizes": (len(c1), len(gap) - len(c1)),
        "spread_gap_class1_s": _spread(c1),
        "spread_turn_off_s": _spread(r["t_pga"] for r in turn),
        "jerk_typical_max": float(max(jerks)) if jerks else None,
        "jerk_peak_max": float(max(peaks)) if peaks else None,
        "collisions": int(sum(r["collision"] for r in rows)),
        "merged": int(sum(r["outcome"] == "merged" for r in rows)),
        "episodes": len(rows),
        "t_free_s": t_free,
    }


LABELS = {
    "d_lane_typical_m": ("Fig. 3: min d_Lane, typical range [m]", "10th–90th percentile"),
    "d_lane_worst_m": ("Fig. 3: min d_Lane, worst [m]", ""),
    "spread_no_traffic_s": ("Fig. 4: t_f spread without others [s]", ""),
    "spread_before_s": ("Fig. 4: t_f spread before another [s]", ""),
    "spread_behind_s": ("Fig. 4: t_f spread behind another [s]", ""),
    "spread_stop_s": ("Fig. 4: t_f spread after stopping [s]", ""),
    "gap_class_sizes": ("Fig. 5: gap merges in class 1 / class 2", ""),
    "spread_gap_class1_s": ("Fig. 5: t_f spread of class 1 [s]", ""),
    "spread_turn_off_s": ("Fig. 6: t_f spread, changing environment [s]", ""),
    "jerk_typical_max": ("Fig. 7: |jerk| p95, worst of 3 examples [m/s³]", "paper: 'below'"),
    "jerk_peak_max": ("Fig. 7: |jerk| peak, worst of 3 examples [m/s³]", "paper: 'at most'"),
}


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, tuple | list):
        return " – ".join(_fmt(x) for x in v) if len(v) == 2 else str(v)
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def table_rows(measured: dict) -> list[tuple[str, str, str, str]]:
    """(quantity, paper, measured, note) for the report."""
    return [(label, _fmt(PAPER[k]), _fmt(measured.get(k)), note)
            for k, (label, note) in LABELS.items()]  # fmt: skip
