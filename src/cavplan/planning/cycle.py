"""What one planning cycle computes once, before its passes (:class:`Cycle`), and what the
passes record as they run (:class:`PassLog`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cavplan.behavior.options import OptionGroup
from cavplan.behavior.table import OptionInputs
from cavplan.context.situation import SituationContext
from cavplan.environment.relevance import RelevantObjects
from cavplan.planning.result import CandidateSet


@dataclass(frozen=True)
class Cycle:
    """Algorithm 1 lines 1-3 and the option sampling, with what the passes need of them (SI
    units; route positions [m]).

    ``x0``: (s, v, a) of the CAV on its route; ``context``: C; ``relevant``: L_rel ∪ O_virt;
    ``brake``: the emergency brake from x0, (s, v, a, j) over the time grid; ``overshoots``:
    even the brake ends past the yield line's tolerance; ``committed``: the brake ends with the
    box on a priority lane, before the PGA in the merge context (past the point of no return);
    ``can_stop``: in the merge context before the PGA and not committed (the comfort bound stays
    on candidates into the lane); ``inputs``: what the options were sampled from; ``groups``:
    L_B; ``check``: the constraint arguments of the compiled check."""

    x0: np.ndarray
    context: SituationContext
    relevant: RelevantObjects
    brake: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    overshoots: bool
    committed: bool
    can_stop: bool
    inputs: OptionInputs
    groups: list[OptionGroup]
    check: tuple


@dataclass
class PassLog:
    """What the passes of one cycle record: Algorithm 1's statistics (candidates evaluated,
    rejections by reason), the time spent [s], and with ``keep`` every candidate set."""

    keep: bool = False
    evaluated: int = 0
    rejections: dict[str, int] = field(default_factory=dict)
    sets: list[CandidateSet] = field(default_factory=list)
    t_traj: float = 0.0
    t_risk: float = 0.0
