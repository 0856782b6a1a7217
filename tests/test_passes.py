"""The pass table of a planning cycle (planning/passes.py): which passes run, in which order,
for which classes — against hand-written schedules — and that the planner reports the pass
that chose, consistently with its flags, on random situations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.environment.objects import EgoState, PlanningInput
from cavplan.planning import passes
from cavplan.planning.passes import EMERGENCY, PASSES, Facts, schedule
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin

JUNCTION = load_builtin("occluded_yield_junction")
PLANNER = Planner(JUNCTION, PlannerConfig())


def _names(facts: Facts) -> list[tuple[str, int]]:
    return [(p.name, level) for p, level in schedule(facts)]


def test_schedule_by_hand():
    merge = Facts(levels=(2, 1, 0), merge_level=2, comfort_bound=True, committed=True)
    assert _names(merge) == [
        ("algorithm1", 2), ("algorithm1", 1), ("algorithm1", 0), ("second_chance", 1),
        ("jerk_relaxed", 2), ("jerk_relaxed", 1), ("risk_relaxed", 2),
    ]  # fmt: skip
    assert _names(replace(merge, committed=False))[-1] == ("jerk_relaxed", 1)
    assert _names(replace(merge, comfort_bound=False)) == [
        ("algorithm1", 2), ("algorithm1", 1), ("algorithm1", 0), ("risk_relaxed", 2),
    ]  # fmt: skip
    lane = Facts(levels=(2, 1), merge_level=None, comfort_bound=True, committed=False)
    assert _names(lane) == [("algorithm1", 2), ("algorithm1", 1), ("second_chance", 1),
                            ("jerk_relaxed", 2), ("jerk_relaxed", 1)]  # fmt: skip


def test_every_pass_is_documented_and_only_the_first_is_counted():
    doc = passes.__doc__
    assert [p.name for p in PASSES] == ["algorithm1", "second_chance", "jerk_relaxed",
                                        "risk_relaxed"]  # fmt: skip
    for p in PASSES:
        assert f"``{p.name}``" in doc
    assert [p.counted for p in PASSES] == [True, False, False, False]
    assert [p.bounded for p in PASSES] == [True, True, False, False]


def _input(rng: np.random.Generator) -> PlanningInput:
    route = JUNCTION.ego_route
    s = float(rng.uniform(0.0, route.length - 5.0))
    (x, y), yaw = route.point_at(np.array([s]))[0], float(route.heading_at(np.array([s]))[0])
    return PlanningInput(EgoState(float(x), float(y), yaw, float(rng.uniform(0, 14)),
                                  float(rng.uniform(-4, 2))), (), float(rng.uniform(0, 1)),
                         0.0, None)  # fmt: skip


@pytest.mark.parametrize("seed", range(3))
def test_the_pass_that_chose_agrees_with_the_flags(seed):
    """On random states along the route (braking hard, fast, at rest): the reported pass and
    the flags tell the same story, and a plan from a bounded pass keeps the comfort bound."""
    rng = np.random.default_rng(seed)
    j_max = PLANNER.config.limits.jerk_max
    seen = set()
    for _ in range(60):
        r = PLANNER.plan(_input(rng))
        seen.add(r.pass_name)
        assert r.first_pass == (r.pass_name == "algorithm1")
        assert r.risk_relaxed == (r.pass_name == "risk_relaxed")
        assert r.feasible == (r.pass_name != EMERGENCY)
        if r.pass_name in ("algorithm1", "second_chance") and r.importance >= 1:
            assert np.max(np.abs(r.j)) <= j_max + 1e-9
        if r.jerk_relaxed:
            assert r.pass_name in ("jerk_relaxed", "risk_relaxed")
    assert "algorithm1" in seen and len(seen) >= 2  # (the random states reach a fall-back)


def test_a_table_without_the_second_chance_changes_only_cycles_it_would_choose():
    """The passes are the planner's table: without ``second_chance``, every cycle whose plan
    came from another pass plans the same."""
    rng = np.random.default_rng(7)
    without = Planner(JUNCTION, PlannerConfig())
    without.passes = tuple(p for p in PASSES if p.name != "second_chance")
    for _ in range(60):
        inp = _input(rng)
        a, b = PLANNER.plan(inp), without.plan(inp)
        if a.pass_name != "second_chance":
            assert a.pass_name == b.pass_name and np.array_equal(a.s, b.s)
