"""Closed loop with a faulty or dead MEC: p_rel drops, the CAV falls back to its own
perception (virtual objects at its own occlusion boundary), never commits to the merge on
external information its own view contradicted, and still merges without a collision."""

from __future__ import annotations

import pytest

from cavplan.config import PlannerConfig
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import parse_scenario

PLANNER = Planner(load_builtin("occluded_yield_junction"), PlannerConfig())
P_MIN = PlannerConfig().risk.p_rel_min


def _rows(spec: str, seeds) -> list[dict]:
    scn = parse_scenario(spec)
    return [episode_metrics(run_episode(scn, s, PLANNER, record_frames=False), PLANNER)
            for s in seeds]  # fmt: skip


@pytest.fixture(scope="module")
def healthy() -> list[dict]:
    return _rows("gap:duration=35", range(2))


@pytest.mark.parametrize("fault", ["outage", "ghost", "offset", "missing"])
def test_a_faulty_mec_makes_the_cav_fall_back_and_merge_on_its_own(fault, healthy):
    """The fault starts 14 s in, with the CAV about 9 m before the stop line (its view of the
    main road opening) and a main-road vehicle ahead of the gap: the fallback engages within
    1.5 s of a discrepancy (once the ego sees it for confirm_cycles), and of an outage once the
    last list is older than max_external_age = 2 s (until then it is used with the virtual
    vehicle advancing), within 2.2 s; the committing cycle used L_ego only (after an outage it
    may use the last usable list: younger than 2 s, or held past the comfort point of no
    return), nothing collides, and the merge comes no earlier than with the healthy MEC
    (waiting and looking costs time)."""
    # 40 s: with the comfort bound on jerk a stop that ends in a gap's last moment is not
    # turned into a rolling merge, so a late fallback may wait for the next gap
    rows = _rows(f"gap:duration=40,mec_fault={fault},fault_start=14", range(2))
    for r, h in zip(rows, healthy, strict=True):
        assert not r["collision"], r
        assert r["outcome"] == "merged", r
        limit = PlannerConfig().environment.max_external_age + 0.2 if fault == "outage" else 1.5
        assert r["fallback_reaction_s"] is not None and r["fallback_reaction_s"] <= limit, r
        assert r["p_rel_min"] < P_MIN
        # a list lost by age (outage) may be held for the merge past the comfort point of
        # no return (commit_hold); one the ego's view contradicted never is
        assert r["decision_external"] is False or fault == "outage", r
        assert r["t_pga"] >= h["t_pga"] - 0.2, (r["t_pga"], h["t_pga"])


def test_the_healthy_mec_is_trusted_throughout(healthy):
    for r in healthy:
        assert r["p_rel_min"] >= P_MIN, r
        assert r["decision_external"] is True, r
        assert r["fallback_reaction_s"] is None
