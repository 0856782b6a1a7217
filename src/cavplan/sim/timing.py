"""The built-in scenarios timed to a user's junction.

The built-in categories place the main road's vehicles relative to the time the CAV passes the
merge point on the empty road, ``EGO_FREE_MERGE_TIME`` (17.7 s on the built-in junction, the CAV
starting 60 m into its route at 8.33 m/s; :mod:`cavplan.sim.scenario`). On another junction the
CAV takes longer or shorter (a tighter turn, a longer way from the yield line to the merge
point), so "a car just after the CAV" would pass before it. Timed to the junction, every
main-road vehicle's ``t_merge`` moves by the difference of the two free-merge times, measured
the same way: the ``no_traffic`` episode of seed 0 with the default planner (the first time
the CAV's reference point reaches the merge point), and the episode's duration by as much
where that is later. Recorded traffic and the vehicle ahead on the minor road (placed
relative to the CAV) are left as they are. Times [s].
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cavplan.sim.scenario import BUILTIN, EGO_FREE_MERGE_TIME, Scenario


def free_merge_time(planner) -> float | None:
    """When the CAV's centre first reaches the merge point [s] in the ``no_traffic`` episode of
    seed 0 on ``planner``'s junction (None: it does not, within the episode)."""
    from cavplan.sim.episode import run_episode

    ep = run_episode(BUILTIN["no_traffic"], 0, planner, record_frames=False)
    s = np.asarray(ep.s, dtype=float)
    past = np.flatnonzero(s >= planner.junction.s_exit)
    return float(np.asarray(ep.t)[past[0]]) if past.size else None


def shifted(scns: Sequence[Scenario], shift: float) -> list[Scenario]:
    """``scns`` with every main-road vehicle's ``t_merge`` later by ``shift`` [s] (and the
    duration longer by it, if positive, up to the 600 s a scenario may last)."""
    out = []
    for s in scns:
        vehicles = tuple(v.model_copy(update={"t_merge": v.t_merge + shift}) for v in s.vehicles)
        duration = min(s.duration + max(shift, 0.0), 600.0)
        out.append(s.model_copy(update={"vehicles": vehicles, "duration": duration}))
    return out


def timed_to_junction(scns: Sequence[Scenario], planner) -> tuple[list[Scenario], float]:
    """(``scns`` timed to ``planner``'s junction, the shift [s]) — module docstring; unshifted
    where the CAV does not reach the merge point on the empty road."""
    t_free = free_merge_time(planner)
    if t_free is None:
        return list(scns), 0.0
    shift = t_free - EGO_FREE_MERGE_TIME
    return shifted(scns, shift), shift
