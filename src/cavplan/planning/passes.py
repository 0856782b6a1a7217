"""Algorithm 1 and its fall-backs as a table of named passes (:data:`PASSES`).

A planning cycle runs the passes top to bottom, each for the importance classes it names
(highest first), and stops at the first class with a valid candidate; only if none has one is
the fail-safe emergency brake returned, so the planner never returns nothing. Every pass after
the first runs only in a cycle in which every earlier one failed. Comfort gives way before risk
does.

``algorithm1`` — the paper's Algorithm 1: every class of the cycle's options, checked against
S_C and, for I ≥ 1, the comfort bound on jerk (``LimitParams.jerk_max``; beyond the paper), and
the risk model within p_risk,max; the cheapest feasible candidate of the first class that has
one.

``second_chance`` — when no class had a valid candidate and a comfort bound is set: outside the
merge context, options that first release the initial acceleration, then go on
(:data:`cavplan.behavior.table.SECOND_CHANCE`), within the bound. Typically the first cycles
after the route left a curve at a lower speed limit.

``jerk_relaxed`` — then the classes with I ≥ 1 again without the comfort bound. But in the
merge context before the PGA, while even the emergency brake still stops the box short of the
priority lane (not committed), the bound stays on candidates that leave the stop set: a CAV that
can still stop does not leave the bound to go into the lane (typically the first cycles after
its own view contradicted L_ext, braking hard, where a merge on L_ego alone would turn the
braking into full acceleration at up to 10 m/s³); it stops, and merges from the line when its
view allows.

``risk_relaxed`` — past the point of no return (committed: even the emergency brake ends with
the box on the priority lane) when still nothing is valid: of the merge class's candidates that
pass S_C, the least risky one is taken (of those within ``RiskParams.risk_tie`` of the least
p_risk, one within the comfort bound first, then the first to clear the conflict zone, then the
cheapest),
unless it drives into an observed vehicle's mean prediction while the brake or another merge
does not (the contact check). Clearing the lane is then the safe reaction, braking is not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

Source = Literal["class", "second_chance"]
JerkRule = Literal["bound", "relaxed", "off"]
RiskRule = Literal["bound", "least_risky"]


@dataclass(frozen=True)
class Facts:
    """What decides which passes a cycle runs, and for which classes."""

    levels: tuple[int, ...]  # the importance classes of the cycle's options, highest first
    merge_level: int | None  # the class of the merge options (None: no merge option)
    comfort_bound: bool  # LimitParams.jerk_max is set
    committed: bool  # past the point of no return


@dataclass(frozen=True)
class Pass:
    """One pass of the planning cycle.

    ``source``: the options judged — the cycle's options of one class ("class") or the second
    chance's; ``classes(facts)``: the classes it runs for, in order (none: skipped); ``jerk``:
    the comfort bound on I ≥ 1 ("bound"), or off but kept on candidates into the priority lane
    while the CAV can still stop ("relaxed"), or off ("off": no pass of the planner's, a variant
    for comparisons); ``risk``: p_risk ≤ p_risk,max ("bound") or the
    least risky candidate that passes S_C, after the contact check ("least_risky");
    ``counted``: its rejections are reported (the planner's statistics describe Algorithm 1);
    ``bounded``: every candidate it can choose keeps the comfort bound."""

    name: str
    source: Source
    classes: Callable[[Facts], tuple[int, ...]]
    jerk: JerkRule
    risk: RiskRule
    counted: bool = False

    @property
    def bounded(self) -> bool:
        return self.jerk == "bound"


PASSES: tuple[Pass, ...] = (
    Pass("algorithm1", "class", lambda f: f.levels, "bound", "bound", counted=True),
    Pass("second_chance", "second_chance", lambda f: (1,) if f.comfort_bound else (), "bound",
         "bound"),
    Pass("jerk_relaxed", "class",
         lambda f: tuple(lv for lv in f.levels if lv >= 1) if f.comfort_bound else (),
         "relaxed", "bound"),
    Pass("risk_relaxed", "class",
         lambda f: (f.merge_level,) if f.committed and f.merge_level is not None else (),
         "relaxed", "least_risky"),
)  # fmt: skip
EMERGENCY = "emergency_brake"  # the name of the choice when every pass failed


def schedule(facts: Facts, passes: tuple[Pass, ...] = PASSES) -> list[tuple[Pass, int]]:
    """(pass, class) in the order a cycle tries them."""
    return [(p, level) for p in passes for level in p.classes(facts)]
