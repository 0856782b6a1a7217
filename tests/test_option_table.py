"""The behaviour options per context (behavior/table.py) and the planner's policy
(planning/policy.py): what each context kind samples in representative cycles, by hand; a new
entry adds its groups; a policy object a user passes replaces the options."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cavplan.behavior import table
from cavplan.behavior.options import OptionGroup, stop_options
from cavplan.config import PlannerConfig
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.planning.planner import Planner
from cavplan.planning.policy import PaperPolicy
from cavplan.road.junction import load_builtin

JUNCTION = load_builtin("occluded_yield_junction")
PLANNER = Planner(JUNCTION, PlannerConfig())


def _input(s: float, v: float, objects=(), a: float = 0.0) -> PlanningInput:
    route = JUNCTION.ego_route
    (x, y), yaw = route.point_at(np.array([s]))[0], float(route.heading_at(np.array([s]))[0])
    return PlanningInput(EgoState(float(x), float(y), yaw, v, a), tuple(objects), 1.0, 0.0, 0.0)


def _kinds(cycle) -> list[str]:
    return list(dict.fromkeys(g.kind for g in cycle.groups))


def test_the_table_names_every_context_kind():
    assert set(table.OPTIONS) == set(table.SECOND_CHANCE) == {"merge", "curve", "lane_keeping"}
    assert {c.kind for c in PLANNER.contexts} <= set(table.OPTIONS)


def test_merge_context_before_the_line_without_a_lead():
    c = PLANNER.prepare(_input(PLANNER.s_stop_ref - 15.0, 5.0))
    assert c.context.kind == "merge" and c.inputs.before_line and not c.inputs.hold
    assert _kinds(c) == ["merge", "gentle_stop", "fail_safe"]


def test_merge_context_behind_a_lead_on_the_minor_road():
    s_ego = PLANNER.s_stop_ref - 15.0
    route = JUNCTION.ego_route
    s_lead = s_ego + 9.0
    (x, y) = route.point_at(np.array([s_lead]))[0]
    yaw = float(route.heading_at(np.array([s_lead]))[0])
    lead = ObjectState("lead", float(x), float(y), yaw, 2.0, "ego", 0.0)
    c = PLANNER.prepare(_input(s_ego, 4.0, [lead]))
    assert c.context.kind == "merge" and c.inputs.lead is not None
    assert _kinds(c)[:2] == ["follow_and_stop", "follow_to_pga"] and "merge" not in _kinds(c)


def test_lane_keeping_context_far_upstream():
    c = PLANNER.prepare(_input(5.0, 8.0, a=-1.5))
    assert c.context.kind == "lane_keeping"
    assert _kinds(c) == ["lane_keep", "recovery"]
    second = table.sample(table.SECOND_CHANCE, c.inputs)  # braking: release it first
    assert second and all(g.kind == "recovery" and g.importance == 1 for g in second)
    merge = next(x for x in PLANNER.contexts if x.kind == "merge")
    assert table.sample(table.SECOND_CHANCE, replace(c.inputs, context=merge)) == []


def test_a_new_entry_adds_its_groups_and_a_policy_replaces_the_options():
    """A table with one more entry samples its groups after the others; a user's policy object
    (here: only the stops, never a merge) is what the planner plans with."""
    c = PLANNER.prepare(_input(PLANNER.s_stop_ref - 15.0, 5.0))

    def slow_stops(i: table.OptionInputs) -> list[OptionGroup]:
        return [replace(g, kind="slow_stop")
                for g in stop_options(i.x0, i.geometry, i.config, "gentle_stop")]  # fmt: skip

    extra = table.Entry("slow_stop", lambda i, g: i.before_line, slow_stops)
    wider = {**table.OPTIONS, "merge": (*table.OPTIONS["merge"], extra)}
    kinds = [g.kind for g in table.sample(wider, c.inputs)]
    assert kinds[-1] == "slow_stop" and kinds[: len(c.groups)] == [g.kind for g in c.groups]

    class StopsOnly(PaperPolicy):
        def options(self, planner, inputs) -> list[OptionGroup]:
            return [g for g in super().options(planner, inputs) if g.kind != "merge"]

    stops = Planner(JUNCTION, PlannerConfig(), StopsOnly())
    for s in np.linspace(PLANNER.s_stop_ref - 30.0, PLANNER.s_stop_ref - 1.0, 12):
        r = stops.plan(_input(float(s), 4.0))
        assert r.behavior != "merge" and r.t_pga is None
