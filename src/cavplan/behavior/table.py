"""The behaviour options of each situation context, as one table (:data:`OPTIONS`).

A context kind ("merge", "curve", "lane_keeping") lists its entries in order; an entry is
sampled if its rule applies to the cycle (:class:`OptionInputs`), and the groups it gives are
appended in that order (within an importance class the first of equally cheap candidates is
the one taken, so the order is part of the behaviour). Adding a behaviour option is one entry
here plus its test; its sampler lives in :mod:`cavplan.behavior.options`.

merge: follow a lead vehicle ahead of the curve exit (to the yield line while before it, and on
to the PGA) — or, without one, the merges timed to the road users' passing (not to a worst-case
occupant's front); before the yield line the gentle and the fail-safe stops at it; a CAV that
overshot the line, or will (even its emergency brake ends past it), but can still stop short of
the priority lane, also the stops to the hold limit before the lane.

curve and lane keeping: follow a lead vehicle; the curve's templates (in a curve); one option to
the speed valid now (in lane keeping, or in a curve that gave no other option); the back-up
options to the speed valid now or the next lower limit within reach (I = 1).

:data:`SECOND_CHANCE` lists the options a planning pass tries, within the comfort bound, only
once no class had a valid candidate: outside the merge context, release the initial
acceleration first, then go on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cavplan.behavior.options import (
    Geometry,
    OptionGroup,
    curve_options,
    follow_options,
    lane_keep_option,
    merge_options,
    recovery_options,
    release_options,
    stop_options,
)
from cavplan.config import PlannerConfig
from cavplan.context.situation import SituationContext
from cavplan.risk.model import ObjectPredictions


@dataclass(frozen=True)
class Lead:
    """The nearest leader on the ego lane: mean position μ (G,) [m] and speed v (G,) [m/s]
    over the time grid, length [m]."""

    mu: np.ndarray
    v: np.ndarray
    length: float


@dataclass(frozen=True)
class OptionInputs:
    """What the options of one cycle are sampled from (SI units, route positions [m])."""

    x0: np.ndarray  # (s, v, a) of the CAV
    context: SituationContext
    geometry: Geometry
    t: np.ndarray  # the time grid [s]
    config: PlannerConfig
    lead: Lead | None
    timed: ObjectPredictions  # the road users a merge's arrival is timed to (merge context)
    s_exit: float  # the curve exit: a leader beyond it is not followed to the line
    before_line: bool  # at or before the yield line's tolerance
    hold: bool  # overshot the line (or will) and can still stop short of the priority lane
    s_hold: float  # the hold limit before the priority lane
    v_now: float  # the speed limit valid at x0
    recovery: tuple[float, tuple[float, float] | None]  # (v, entry) of the back-ups (not merge)


@dataclass(frozen=True)
class Entry:
    """One row of the table: ``applies(inputs, groups so far)`` and ``sample(inputs)``."""

    name: str
    applies: Callable[[OptionInputs, list[OptionGroup]], bool]
    sample: Callable[[OptionInputs], list[OptionGroup]]


def _lead_ahead(i: OptionInputs) -> bool:
    return i.lead is not None and i.lead.mu[0] < i.s_exit


def _follow(to_stop: Callable[[OptionInputs], bool], to_pga: bool):
    def sample(i: OptionInputs) -> list[OptionGroup]:
        ld = i.lead
        return follow_options(i.x0, i.geometry, ld.mu, ld.v, ld.length, i.t, i.config,
                              to_stop=to_stop(i), to_pga=to_pga)  # fmt: skip

    return sample


def _stops(kind: str, hold: bool):
    def sample(i: OptionInputs) -> list[OptionGroup]:
        limit = {"s_limit": i.s_hold} if hold else {}
        return stop_options(i.x0, i.geometry, i.config, kind, **limit)

    return sample


_FOLLOW = Entry(
    "follow", lambda i, g: i.lead is not None, _follow(lambda i: False, to_pga=False)
)  # fmt: skip
_RECOVERY = Entry(
    "recovery", lambda i, g: True,
    lambda i: recovery_options(i.x0, i.recovery[0], i.config, i.recovery[1]),
)  # fmt: skip

OPTIONS: dict[str, tuple[Entry, ...]] = {
    "merge": (
        Entry("follow", lambda i, g: _lead_ahead(i), _follow(lambda i: i.before_line, True)),
        Entry("merge", lambda i, g: not _lead_ahead(i),
              lambda i: merge_options(i.x0, i.geometry, i.timed, i.t, i.config)),
        Entry("gentle_stop", lambda i, g: i.before_line, _stops("gentle_stop", hold=False)),
        Entry("fail_safe", lambda i, g: i.before_line, _stops("fail_safe", hold=False)),
        Entry("gentle_hold", lambda i, g: i.hold, _stops("gentle_stop", hold=True)),
        Entry("fail_safe_hold", lambda i, g: i.hold, _stops("fail_safe", hold=True)),
    ),
    "curve": (
        _FOLLOW,
        Entry("curve", lambda i, g: True, lambda i: curve_options(i.context, i.x0, i.config)),
        Entry("lane_keep", lambda i, g: not g, lambda i: lane_keep_option(i.x0, i.v_now, i.config)),
        _RECOVERY,
    ),
    "lane_keeping": (
        _FOLLOW,
        Entry("lane_keep", lambda i, g: True, lambda i: lane_keep_option(i.x0, i.v_now, i.config)),
        _RECOVERY,
    ),
}  # fmt: skip

SECOND_CHANCE: dict[str, tuple[Entry, ...]] = {
    "merge": (),
    "curve": (
        Entry("release", lambda i, g: True,
              lambda i: release_options(i.x0, i.recovery[0], i.config)),
    ),
}  # fmt: skip
SECOND_CHANCE["lane_keeping"] = SECOND_CHANCE["curve"]


def sample(table: dict[str, tuple[Entry, ...]], inputs: OptionInputs) -> list[OptionGroup]:
    """The groups of the entries of ``inputs.context.kind`` in ``table`` that apply, in order."""
    groups: list[OptionGroup] = []
    for entry in table[inputs.context.kind]:
        if entry.applies(inputs, groups):
            groups += entry.sample(inputs)
    return groups
