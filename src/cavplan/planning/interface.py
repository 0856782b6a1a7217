"""The planner as the simulation and the vehicle process use it (:class:`PlannerLike`): a user
can plug in any object with these members (the paper's planner is
:class:`cavplan.planning.planner.Planner`)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from cavplan.config import PlannerConfig
from cavplan.context.situation import SituationContext
from cavplan.environment.objects import PlanningInput
from cavplan.planning.result import PlanResult
from cavplan.road.junction import Junction


@runtime_checkable
class PlannerLike(Protocol):
    """What a closed loop reads of its planner: the map and configuration it plans with, its
    time grid ``t`` [s] (plans are sampled on it), the reference position of a stop at the
    yield line ``s_stop_ref`` [m], the situation contexts along the route, one planning cycle
    (``plan``; it must always return a trajectory), whether the CAV is past the comfort point
    of no return (``comfort_committed``), and ``spec`` — (class, arguments) that rebuild it in
    another process."""

    junction: Junction
    config: PlannerConfig
    t: np.ndarray
    s_stop_ref: float
    contexts: tuple[SituationContext, ...]

    def plan(
        self, inp: PlanningInput, exhaustive: bool = False, keep_candidates: bool = False
    ) -> PlanResult: ...

    def comfort_committed(self, inp: PlanningInput) -> bool: ...

    def spec(self) -> tuple[type, tuple]: ...
