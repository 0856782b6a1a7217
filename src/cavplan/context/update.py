"""Online update of pre-computed behaviour options (paper Sec. III-B).

Targets the CAV has already passed are dropped, and the final times are shifted so that the
current position s(0) lies on the option: the option's nominal trajectory (from the state assumed
at the context start) passes s(0) at τ₀, and every t_f,i becomes t_f,i − τ₀.
"""

from __future__ import annotations

import numpy as np

from cavplan.context.situation import BehaviorTemplate
from cavplan.longitudinal.candidates import TargetBatch, evaluate_batch


def shift_template(
    template: BehaviorTemplate, s0: float, w_t: float, min_segment_time: float, dt: float = 0.05
) -> list[TargetBatch]:
    """Shifted, pruned target sequences of a template for the current position s0 [m].

    Returns batches grouped by the number of remaining targets (empty list if none remain).
    """
    t_end = float(np.max(template.times))
    grid = np.arange(0.0, t_end + dt, dt)
    nominal = evaluate_batch(
        template.start_state, TargetBatch(template.states, template.times), grid, w_t
    )
    s_nom = np.maximum.accumulate(nominal.s, axis=1)  # monotone for interpolation
    tau0 = np.array([np.interp(s0, s_nom[k], grid) for k in range(s_nom.shape[0])])
    times = template.times - tau0[:, None]
    keep = (template.states[..., 0] > s0) & (times >= min_segment_time)
    # targets are ordered: keep a suffix of each sequence
    n_keep = keep.sum(axis=1)
    out = []
    for n in np.unique(n_keep[n_keep > 0]):
        rows = np.flatnonzero(n_keep == n)
        states = template.states[rows, -n:, :]
        t = times[rows, -n:]
        out.append(TargetBatch(states, t))
    return out
