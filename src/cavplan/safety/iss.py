"""Invariably-safe-set under-approximations along the ego path (docs/design.md §3, paper
Sec. III-B).

Stop set: s + v δ + v²/(2|a_min|) ≤ s_stop — the fail-safe braking still stops before the yield
line. The point of no return (PNR) of a candidate is its last grid state in the stop set; the point
of guaranteed arrival (PGA) is its first state with s ≥ s_PGA (the rule change). [t_PNR, t_PGA] is
the safety-critical passageway on which the risk model is evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cavplan.safety.safe_distance import stopping_distance

STOP_TOLERANCE = (
    0.3  # [m] how far the front may stand past the painted yield line (stop set, stops)
)
STOP_MARGIN = 0.15  # [m] planned stops end this much short of the tolerance (tracking lag)
# [m] how far a corner of a CAV that overshot the line may stand in a priority lane and still
# hold there; beyond it, it is committed (0: the box must stay outside the lane). 5 cm lies
# within the edge line's marking, and is as deep as the simulator's drivers pass a corner
# without braking (sim.episode.PASS_INTRUSION)
HOLD_INTRUSION = 0.05


@dataclass(frozen=True)
class Passageway:
    """Per candidate (K,): grid indices of PNR and PGA and what kind of candidate it is.

    leaves_stop_set: the candidate leaves the stop set within the horizon;
    reaches_pga: it reaches s_PGA within the horizon;
    i_pnr: first grid index of the passageway (0 if already outside the stop set);
    i_pga: grid index of the PGA (last index of the passageway; G − 1 if never reached).
    """

    leaves_stop_set: np.ndarray
    reaches_pga: np.ndarray
    i_pnr: np.ndarray
    i_pga: np.ndarray

    def window(self, n_grid: int) -> np.ndarray:
        """(K, G) mask of the grid points inside [t_PNR, t_PGA] of candidates with a passageway."""
        idx = np.arange(n_grid)[None, :]
        inside = (idx >= self.i_pnr[:, None]) & (idx <= self.i_pga[:, None])
        return inside & self.leaves_stop_set[:, None]


def in_stop_set(
    s: np.ndarray, v: np.ndarray, s_stop: float, delta: float, a_brake: float
) -> np.ndarray:
    """True where the state (s, v) can still stop before s_stop with braking |a_brake|."""
    return s + stopping_distance(v, delta, a_brake) <= s_stop


def passageway(
    s: np.ndarray,
    v: np.ndarray,
    s_stop: float | None,
    s_pga: float | None,
    delta: float,
    a_brake: float,
) -> Passageway:
    """PNR and PGA of K candidates given on a grid (s, v: (K, G)).

    Without a yield line (s_stop None) nothing is ever outside the stop set: no passageway.
    """
    k, g = s.shape
    if s_stop is None or s_pga is None:
        none = np.zeros(k, dtype=bool)
        zeros = np.zeros(k, dtype=int)
        return Passageway(none, none.copy(), zeros, np.full(k, g - 1))
    inside = in_stop_set(s, v, s_stop, delta, a_brake)
    outside = ~inside
    # a candidate whose final state can still stop before the line (or stands before it) is its
    # own fail-safe continuation: its states stay in the ISS even where the braking test (with
    # reaction time) fails on the way
    leaves = outside.any(axis=1) & outside[:, -1]
    first_out = np.argmax(outside, axis=1)
    i_pnr = np.maximum(first_out - 1, 0)
    past = s >= s_pga - 1e-6  # a target exactly at s_PGA counts as reached
    reaches = past.any(axis=1)
    i_pga = np.where(reaches, np.argmax(past, axis=1), g - 1)
    return Passageway(leaves, reaches, i_pnr, i_pga)
