"""What a planner variant may change in a planning cycle (:class:`Policy`): the behaviour
options, and the speed limit its candidates are checked against. The paper's planner is
:class:`PaperPolicy`; the creeping baseline is :class:`cavplan.planning.creep.CreepPolicy`.
The passes of Algorithm 1, the checks and the risk model are the planner's and the same for
every policy."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from cavplan.behavior.options import OptionGroup
from cavplan.behavior.table import OPTIONS, OptionInputs, sample
from cavplan.context.situation import SituationContext

if TYPE_CHECKING:
    from cavplan.planning.planner import Planner


class Policy(Protocol):
    """A planner's behaviour: ``options`` the behaviour options L_B of a cycle;
    ``speed_limit`` v_max as (breaks [m], values [m/s]) where it caps the context's (None: the
    context's)."""

    def options(self, planner: Planner, inputs: OptionInputs) -> list[OptionGroup]: ...

    def speed_limit(
        self, planner: Planner, ctx: SituationContext, x0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None: ...


class PaperPolicy:
    """The paper's behaviour: the options of :data:`cavplan.behavior.table.OPTIONS`, the
    context's speed limit."""

    def options(self, planner: Planner, inputs: OptionInputs) -> list[OptionGroup]:
        return sample(OPTIONS, inputs)

    def speed_limit(
        self, planner: Planner, ctx: SituationContext, x0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        return None

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PaperPolicy)

    def __hash__(self) -> int:
        return hash(PaperPolicy)
