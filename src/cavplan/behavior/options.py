"""Behaviour options L_B: target sequences sampled online for the active context (Sec. III-C).

B = (P, ⟨(x_f,i, t_f,i)⟩, I). All options share the reference path P of the route. Options of
one kind and one number of targets form a `OptionGroup` (one vectorised batch). Sampling:

- merge (I = 2, N_t = 3): PNR → curve exit → PGA. The PNR's velocity is sampled, its position
  is the last one from which the fail-safe still stops before the yield line; the curve is driven
  at that speed (S_RA: constant speed in curves); the PGA velocity is sampled up to v_sl. Arrival
  times at the PGA are sampled uniformly and, per relevant road user, just before and after it
  passes the merge point (its predicted gap). Passed targets are dropped.
- gentle stop (I = 1): [s_stop, 0, 0] at sampled times; fail-safe (I = 0): the same, harder, plus
  the gentle ones again (exempt from the comfort bound on jerk, which applies to I ≥ 1 only).
- follow (behind a lead vehicle on the ego lane, N_t = 2): ([s_pred(t_f1) − gap, v_pred(t_f1), 0],
  t_f1) then the yield line (follow-and-stop, I = 1) or the PGA (follow-to-PGA, I = 2).
- lane keeping: one option to the current v_max; curves: the shifted pre-computed templates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cavplan.config import PlannerConfig
from cavplan.context.situation import IMPORTANCE, SituationContext
from cavplan.context.update import shift_template
from cavplan.longitudinal.candidates import TargetBatch
from cavplan.risk.model import ObjectPredictions
from cavplan.safety.iss import STOP_MARGIN, STOP_TOLERANCE
from cavplan.safety.safe_distance import safe_distance, stopping_distance


@dataclass(frozen=True)
class OptionGroup:
    """Options of one kind with the same N_t, evaluated as one batch."""

    kind: str
    importance: int
    batch: TargetBatch


@dataclass(frozen=True)
class Geometry:
    """Positions of the reference point on the route [m] that the options aim at."""

    s_stop: float | None  # reference point with the front bumper at the yield line
    s_exit: float | None
    s_pga: float | None
    v_curve: float  # constant speed through the curve of the junction [m/s]
    v_sl: float


def _group(kind: str, states: np.ndarray, times: np.ndarray, min_dt: float) -> list[OptionGroup]:
    """One group, keeping only rows whose segment durations are ≥ min_dt and finite."""
    if states.shape[0] == 0:
        return []
    dt = np.diff(np.concatenate([np.zeros((times.shape[0], 1)), times], axis=1), axis=1)
    ok = np.all(np.isfinite(states), axis=(1, 2)) & np.all(np.isfinite(times), axis=1)
    ok &= np.all(dt >= min_dt, axis=1)
    if not ok.any():
        return []
    return [OptionGroup(kind, IMPORTANCE[kind], TargetBatch(states[ok], times[ok]))]


def _nominal_time(ds: np.ndarray, v_a: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    """Δs / mean speed — the constant-acceleration time from v_a to v_b over ds."""
    return 2.0 * np.maximum(ds, 0.0) / np.maximum(v_a + v_b, 0.2)


def consistent_time(ds: np.ndarray, v_a: np.ndarray, a_a: float, v_b: np.ndarray) -> np.ndarray:
    """Duration [s] over which the minimum-jerk move from (v_a, a_a) to (v_b, 0) covers ds [m]
    with a linear jerk — the end position it would choose if it were free, so the fixed one
    costs no extra jerk: ds = T (v_a + v_b)/2 + a_a T²/12. Its jerk runs from
    6Δv/T² − 4a_a/T to −6Δv/T² + 2a_a/T. Where no positive root exists (a strong deceleration
    that stops short), and for a_a = 0, the constant-acceleration time `_nominal_time`."""
    ds = np.maximum(np.asarray(ds, dtype=float), 0.0)
    m = 0.5 * (np.asarray(v_a, dtype=float) + np.asarray(v_b, dtype=float))
    nominal = _nominal_time(ds, v_a, v_b)
    if abs(a_a) < 1e-6:
        return nominal
    disc = m * m + a_a * ds / 3.0
    root = (np.sqrt(np.maximum(disc, 0.0)) - m) / (a_a / 6.0)
    return np.where((disc >= 0.0) & (root > 0.0) & np.isfinite(root), root, nominal)


def _crossing_times(objects: ObjectPredictions, t: np.ndarray, s_cross: float) -> np.ndarray:
    """First time each object's mean reaches s_cross [m]; NaN if not within the grid."""
    if objects.count == 0:
        return np.zeros(0)
    past = objects.mu >= s_cross
    hit = past.any(axis=1) & ~past[:, 0]
    return np.where(hit, t[np.argmax(past, axis=1)], np.nan)


MIN_JERK_PEAK = 6.0  # max |j| T²/|Δv| of the OCP's change of speed (a = 0 at both ends)


def jerk_time(dv: np.ndarray, j_max: float | None, margin: float = 0.95) -> np.ndarray:
    """Shortest T [s] of the OCP's change of speed by dv [m/s] (a = 0 at both ends, the distance
    the mean speed gives: a = 6 dv τ(1 − τ)/T, τ = t/T, so j = 6 dv (1 − 2τ)/T²) whose peak
    jerk 6·|dv|/T², at both ends, stays within margin·j_max (0 without a bound)."""
    if j_max is None:
        return np.zeros_like(np.asarray(dv, dtype=float))
    return np.sqrt(MIN_JERK_PEAK * np.abs(dv) / (margin * j_max))


def _time_factors(n: int, f_max: np.ndarray) -> np.ndarray:
    """(rows, n) multiples of the nominal first-segment time: up to three close to it (1, 0.95,
    1.08, in that order of need), the others spread quadratically above 1.2 up to f_max (the
    horizon) per row."""
    near = np.array([1.0, 0.95, 1.08])[: max(n, 1)]
    m = max(n - near.size, 0)
    u = (np.arange(1, m + 1) / max(m, 1)) ** 2  # the last one reaches f_max
    spread = 1.2 + np.maximum(f_max - 1.2, 0.0)[:, None] * u[None, :]
    return np.concatenate([np.broadcast_to(near, (f_max.size, near.size)), spread], axis=1)


def merge_options(
    x0: np.ndarray,
    geo: Geometry,
    objects: ObjectPredictions,
    t: np.ndarray,
    cfg: PlannerConfig,
) -> list[OptionGroup]:
    """I = 2 dynamic merges: ⟨PNR, curve exit, PGA⟩ with passed targets dropped."""
    sp, sf, lim = cfg.sampling, cfg.safety, cfg.limits
    s0, v0, a0 = float(x0[0]), max(float(x0[1]), 0.0), float(x0[2])
    v1 = (
        np.linspace(0.35 * geo.v_curve, geo.v_curve, sp.merge_v_pnr)
        if sp.merge_v_pnr > 1
        else (np.array([geo.v_curve]))
    )
    # and the current speed, so that a merge under way can keep its speed through the curve
    v_now = np.clip(v0, 0.35 * geo.v_curve, geo.v_curve)
    if np.min(np.abs(v1 - v_now)) > 0.05:
        v1 = np.append(v1, v_now)
    frac = np.linspace(0.0, 1.0, sp.merge_v_pga) if sp.merge_v_pga > 1 else np.ones(1)
    v1g, fg = np.meshgrid(v1, frac, indexing="ij")
    v1g, v3g = v1g.ravel(), (v1g + fg * (geo.v_sl - v1g)).ravel()
    s1 = geo.s_stop - stopping_distance(v1g, sf.ego_reaction_time, -lim.a_min)
    dt2 = (geo.s_exit - s1) / v1g
    # curve exit → PGA: constant acceleration's time, or longer where the OCP's change of
    # speed would exceed the comfort bound; the target then lies past the PGA, at the same
    # mean speed (the PGA is passed on the way)
    dt3 = np.maximum(
        _nominal_time(geo.s_pga - geo.s_exit, v1g, v3g), jerk_time(v3g - v1g, lim.jerk_max)
    )
    s3 = np.maximum(geo.s_exit + 0.5 * (v1g + v3g) * dt3, geo.s_pga)
    # arrival times at the PGA: uniform plus around each road user's passing of the merge point
    t_cross = _crossing_times(objects, t, geo.s_exit)
    offsets = np.asarray(sp.merge_gap_offsets)
    gap_t = (t_cross[:, None] + offsets[None, :]).ravel()
    # stage of the merge: 0 — PNR ahead, 1 — PNR passed, 2 — past the curve exit (a target
    # reached sooner than pnr_min_lead_time counts as passed: aiming at it forces a jerk)
    lead_dist = v0 * sp.pnr_min_lead_time + 1e-3
    # near the exit at low speed it cannot be aimed at either (it would have to be reached at v1)
    if s0 >= geo.s_exit - max(lead_dist, 2.0):
        stage = np.full(v1g.size, 2)
    else:
        stage = np.where(s1 <= s0 + lead_dist, 1, 0)
    groups: list[OptionGroup] = []
    for st in np.unique(stage):
        rows = np.flatnonzero(stage == st)
        a_v1, a_v3, a_s1 = v1g[rows], v3g[rows], s1[rows]
        # the first segment from the current state (v0, a0): its jerk-consistent duration
        if st == 2:  # only the PGA remains: reach v3 and drive through it
            t_first = np.maximum(consistent_time(geo.s_pga - s0, v0, a0, a_v3), 1.0)
            rest = np.zeros(rows.size)
        elif st == 1:
            t_first = consistent_time(geo.s_exit - s0, v0, a0, a_v1)
            rest = dt3[rows]
        else:
            t_first = consistent_time(a_s1 - s0, v0, a0, a_v1)
            rest = dt2[rows] + dt3[rows]
        # arrival times at the PGA: first-segment durations around the nominal time and up to
        # the horizon, plus around each road user's passing of the merge point (its predicted gap)
        t_lo = np.maximum(t_first, sp.min_segment_time)
        f_max = np.maximum((sp.T_pred - rest) / t_lo, 1.0)
        t_arr = rest[:, None] + t_lo[:, None] * _time_factors(sp.merge_times, f_max)
        t_arr = np.concatenate([t_arr, np.broadcast_to(gap_t, (rows.size, gap_t.size))], axis=1)
        rep = np.repeat(np.arange(rows.size), t_arr.shape[1])
        t3 = t_arr.ravel()
        zeros = np.zeros(t3.size)
        pga = np.stack([s3[rows][rep], a_v3[rep], zeros], -1)
        if st == 2:
            s_f = np.maximum(s0 + 0.5 * (v0 + a_v3[rep]) * t3 + a0 * t3 * t3 / 12.0, geo.s_pga)
            pga[:, 0] = s_f
            states, times = pga[:, None, :], t3[:, None]
        else:
            t2 = t3 - dt3[rows][rep]
            ext = np.stack([np.full(t3.size, geo.s_exit), a_v1[rep], zeros], -1)
            if st == 1:
                states, times = np.stack([ext, pga], 1), np.stack([t2, t3], 1)
            else:
                t1 = t2 - dt2[rows][rep]
                pnr = np.stack([a_s1[rep], a_v1[rep], zeros], -1)
                states, times = np.stack([pnr, ext, pga], 1), np.stack([t1, t2, t3], 1)
        groups += _group("merge", states, times, sp.min_segment_time)
    return groups


def stop_options(
    x0: np.ndarray, geo: Geometry, cfg: PlannerConfig, kind: str, s_limit: float | None = None
) -> list[OptionGroup]:
    """Gentle stop (I = 1, a = 0 at the end) or fail-safe stop (I = 0) at the yield line.

    ``s_limit`` [m]: the farthest stop position (default: the line plus ``STOP_TOLERANCE``);
    the planner passes its hold limit before the priority lane for a CAV that overshot the
    line, which then stops where a gentle brake or its own motion gets it to. The stop at a
    fixed target and two free stops aim ``STOP_MARGIN`` short of the limit (not behind the
    line), so that the tracker's lag does not carry the CAV past it."""
    sp = cfg.sampling
    s0, v0 = float(x0[0]), max(float(x0[1]), 0.0)
    limit = geo.s_stop + STOP_TOLERANCE if s_limit is None else s_limit
    if s0 > limit:
        return []
    aim = max(limit - STOP_MARGIN, geo.s_stop)
    # at the line already: stop where a gentle 1 m/s² brake gets to (never backwards), not
    # beyond the aim if still before it
    s_f = max(geo.s_stop, s0 + v0 * v0 / 2.0) if s0 >= geo.s_stop - 0.5 else geo.s_stop
    if s0 < aim:
        s_f = min(s_f, aim)
    ds = s_f - s0
    # the jerk-consistent stop from (v0, a0), or (nearly at rest) a gentle 0.5 m/s² creep-and-stop
    t_stop = float(consistent_time(np.array(ds), np.array(max(v0, 1e-3)), float(x0[2]), 0.0))
    t_nom = max(min(t_stop, 2.0 * np.sqrt(ds / 0.5)), 1.0)
    gentle = np.linspace(1.0, 2.5, sp.stop_times) if sp.stop_times > 1 else np.array([2.5])
    if kind == "gentle_stop":
        factors = gentle
    else:  # harder, and the gentle ones too: those beyond the comfort bound land here (I = 0)
        hard = np.linspace(0.6, 1.0, sp.failsafe_times) if sp.failsafe_times > 1 else np.ones(1)
        factors = np.concatenate([hard, gentle[~np.isin(gentle, hard)]])  # 1.0 once
    times = (t_nom * factors)[:, None]
    n = times.shape[0]
    states = np.tile(np.array([s_f, 0.0, 0.0]), (n, 1))[:, None, :]
    groups = _group(kind, states, times, sp.min_segment_time)
    return groups + _free_stops(kind, s0, v0, float(x0[2]), geo, cfg, aim, limit)


FREE_STOP_WINDOW = 2.0  # [m] before the yield line where the free stops are added
# [m]: gentle free stops end at most this short of the aim; the fixed-target stop covers the
# rest (a motion that ends well short of the aim cannot overshoot it into v < 0)
FREE_STOP_SHORT = 0.3


def _free_stops(
    kind: str, s0: float, v0: float, a0: float, geo: Geometry, cfg: PlannerConfig, aim: float,
    limit: float,
) -> list[OptionGroup]:  # fmt: skip
    """Within ``FREE_STOP_WINDOW`` [m] of the line and still moving (or starting to): stops
    where the motion itself ends.

    The jerk-optimal profile to rest at a free position over T is
    v(t) = (T−t)² (v0 + (2v0/T + a0) t)/T², ≥ 0 for all T if a0 ≥ 0 and for T ≤ 3 v0/|a0| if
    a0 < 0, covering ds = v0 T/2 + a0 T²/12: no overshoot into v < 0. T is sampled from one
    grid step up to that bound (or 2 s), plus the two T whose stop ends just short of ``aim``
    [m] (``limit`` once past it); stops beyond ``limit`` (the line + tolerance, or the hold
    limit) are dropped, gentle ones more than ``FREE_STOP_SHORT`` short of the aim too (the
    cheapest option from a creep-off would otherwise be to stop again where the CAV stands,
    short of the line, for good), and so are those whose acceleration leaves [a_min, a_max]
    between the grid points (short T from speed). (Nearly at rest with a strong deceleration
    the bound is below one grid step; T = one step then overshoots by O(v0²).)
    """
    sp = cfg.sampling
    if s0 < geo.s_stop - FREE_STOP_WINDOW or not (v0 > 0.0 or a0 > 0.0):
        return []
    t_min = sp.dt
    braking = a0 < -1e-9
    t_max = min(3.0 * v0 / -a0, sp.T_pred) if braking else max(2.0, min(3.0 * v0, sp.T_pred))
    t_stop = np.linspace(t_min, max(t_max, t_min), max(sp.stop_times, 2))
    room = (aim if s0 < aim else limit) - s0  # a0 T²/12 + v0 T/2 = room
    if room > 0.0 and v0 > 0.0:
        if abs(a0) <= 1e-9:
            t_line = 2.0 * room / v0
        else:
            disc = 0.25 * v0 * v0 + a0 * room / 3.0
            t_line = (np.sqrt(disc) - 0.5 * v0) / (a0 / 6.0) if disc >= 0.0 else np.inf
        if 0.0 < t_line <= t_max:
            t_stop = np.concatenate([t_stop, t_line * np.array([0.9, 0.97])])
    t_stop = np.maximum(t_stop, t_min)
    ds = np.maximum(v0 * t_stop / 2.0 + (a0 if braking or a0 > 0 else 0.0) * t_stop**2 / 12.0, 0)
    s_f = s0 + ds
    keep = s_f <= limit
    if kind == "gentle_stop":  # a gentle stop short of the aim would hold the CAV there for good
        keep &= s_f >= min(aim, limit) - FREE_STOP_SHORT
    if not keep.any():
        return []
    t_stop, s_f = t_stop[keep], s_f[keep]
    # the grid check samples every dt only: keep the stops whose acceleration stays within
    # [a_min, a_max] everywhere, from a(t) = ((T−t)² c − 2 (T−t)(v0 + c t))/T², c = 2v0/T + a0
    u = np.linspace(0.0, 1.0, 41)[None, :] * t_stop[:, None]
    T = t_stop[:, None]
    c = 2.0 * v0 / T + a0
    acc = ((T - u) ** 2 * c - 2.0 * (T - u) * (v0 + c * u)) / T**2
    lim = cfg.limits
    ok = np.all((acc >= lim.a_min) & (acc <= max(lim.a_max, a0)), axis=1)
    if not ok.any():
        return []
    t_stop, s_f = t_stop[ok], s_f[ok]
    states = np.stack([s_f, np.zeros_like(s_f), np.zeros_like(s_f)], -1)[:, None, :]
    return _group(kind, states, t_stop[:, None], t_min)


def follow_gap(v_ego: np.ndarray, v_lead: np.ndarray, lead_length: float, cfg: PlannerConfig):
    """s⁺ behind a leader: Δ_safe (ego follows) plus half the lengths plus the standstill
    gap [m]."""
    sf, lim = cfg.safety, cfg.limits
    d = safe_distance(v_ego, v_lead, sf.ego_reaction_time, -lim.a_min, sf.other_brake_lead)
    return d + 0.5 * (cfg.vehicle.length + lead_length) + sf.standstill_gap


def follow_options(
    x0: np.ndarray,
    geo: Geometry,
    leader_mu: np.ndarray,
    leader_v: np.ndarray,
    leader_length: float,
    t: np.ndarray,
    cfg: PlannerConfig,
    to_stop: bool,
    to_pga: bool,
) -> list[OptionGroup]:
    """Follow the lead vehicle: target 1 behind it at t_f1 (at the safe gap s⁺, at the current
    gap, or half way), then the yield line or the PGA (N_t = 2), or nothing (N_t = 1)."""
    sp = cfg.sampling
    t_f1 = (
        np.linspace(1.0, 0.6 * sp.T_pred, sp.follow_times)
        if sp.follow_times > 1
        else (np.array([0.5 * sp.T_pred]))
    )
    # follow distances: from the safe gap s⁺ up to the current gap (close in, or keep it)
    gap_now = float(leader_mu[0]) - float(x0[0])
    frac = np.array([0.0, 0.5, 1.0])
    t_f1 = np.repeat(t_f1, frac.size)
    s_l = np.interp(t_f1, t, leader_mu)
    v_l = np.maximum(np.interp(t_f1, t, leader_v), 0.0)
    gap_safe = follow_gap(v_l, v_l, leader_length, cfg)
    gap = gap_safe + np.tile(frac, t_f1.size // frac.size) * np.maximum(gap_now - gap_safe, 0.0)
    s_1 = s_l - gap
    first = np.stack([s_1, v_l, np.zeros_like(s_1)], -1)
    groups: list[OptionGroup] = []
    if not to_stop and not to_pga:
        return _group("follow", first[:, None, :], t_f1[:, None], sp.min_segment_time)
    k2 = np.linspace(1.0, 2.5, sp.follow_t2) if sp.follow_t2 > 1 else np.array([1.5])
    rep1 = np.repeat(np.arange(t_f1.size), k2.size)
    fac = np.tile(k2, t_f1.size)
    f1 = first[rep1]
    if to_stop and geo.s_stop is not None:
        ok = f1[:, 0] < geo.s_stop
        t2 = t_f1[rep1] + fac * _nominal_time(geo.s_stop - f1[:, 0], f1[:, 1], 0.0)
        second = np.stack(
            [np.full(rep1.size, geo.s_stop), np.zeros(rep1.size), np.zeros(rep1.size)], -1
        )
        states = np.stack([f1, second], 1)[ok]
        groups += _group(
            "follow_and_stop", states, np.stack([t_f1[rep1], t2], 1)[ok], sp.min_segment_time
        )
    if to_pga and geo.s_pga is not None:
        v2 = np.full(rep1.size, geo.v_curve)
        t2 = t_f1[rep1] + fac * _nominal_time(geo.s_pga - f1[:, 0], f1[:, 1], v2)
        second = np.stack([np.full(rep1.size, geo.s_pga), v2, np.zeros(rep1.size)], -1)
        states = np.stack([f1, second], 1)
        groups += _group(
            "follow_to_pga", states, np.stack([t_f1[rep1], t2], 1), sp.min_segment_time
        )
    return groups


def lane_keep_duration(v0: float, v_target: float, cfg: PlannerConfig) -> float:
    """Duration [s] of the lane-keeping option: lane_keep_time, or longer where a minimum-jerk
    change of speed (peak |a| = 1.875·|Δv|/T) would need more than 80 % of the limit."""
    dv = v_target - v0
    a_lim = cfg.limits.a_max if dv > 0 else -cfg.limits.a_min
    return max(cfg.sampling.lane_keep_time, 1.875 * abs(dv) / (0.8 * a_lim))


def _speed_targets(x0: np.ndarray, v_target: float, durations: np.ndarray) -> np.ndarray:
    s0, v0 = float(x0[0]), max(float(x0[1]), 0.0)
    s_f = s0 + 0.5 * (v0 + v_target) * durations
    return np.stack([s_f, np.full_like(s_f, v_target), np.zeros_like(s_f)], -1)[:, None, :]


def lane_keep_option(x0: np.ndarray, v_target: float, cfg: PlannerConfig) -> list[OptionGroup]:
    """The single option of plain lane keeping: reach v_target with a = 0 (I = 2)."""
    T = lane_keep_duration(float(x0[1]), v_target, cfg)
    T = np.array([T])
    return _group(
        "lane_keep", _speed_targets(x0, v_target, T), T[:, None], cfg.sampling.min_segment_time
    )


def release_options(x0: np.ndarray, v_target: float, cfg: PlannerConfig) -> list[OptionGroup]:
    """I = 1 second chance when no option of any class is valid within the comfort bound on
    jerk (e.g. braking behind a leader when the context switches to plain lane keeping):
    first release the initial acceleration a0 linearly (Δv = a0·T1/2 over T1, the minimum-jerk
    move to a = 0 whose jerk is the constant −a0/T1, T1 = |a0|/j_max × 1.25, 1.75, 2.5), then
    reach v_target like lane keeping (its duration × 1, 1.5); N_t = 2. Rows whose release
    would end below rest are dropped. None if |a0| ≤ 0.1 m/s² or without a comfort bound."""
    j_max = cfg.limits.jerk_max
    s0, v0, a0 = float(x0[0]), max(float(x0[1]), 0.0), float(x0[2])
    if j_max is None or abs(a0) <= 0.1:
        return []
    T1 = np.repeat(abs(a0) / j_max * np.array([1.25, 1.75, 2.5]), 2)
    v1 = v0 + 0.5 * a0 * T1
    s1 = s0 + 0.5 * (v0 + v1) * T1 + a0 * T1**2 / 12.0
    T2 = np.array([lane_keep_duration(v, v_target, cfg) for v in v1]) * np.tile([1.0, 1.5], 3)
    s2 = s1 + 0.5 * (v1 + v_target) * T2
    ok = v1 >= 0.0
    states = np.stack(
        [
            np.stack([s1, v1, np.zeros_like(s1)], -1),
            np.stack([s2, np.full_like(s2, v_target), np.zeros_like(s2)], -1),
        ],
        1,
    )
    times = np.stack([T1, T1 + T2], 1)  # fmt: skip
    return _group("recovery", states[ok], times[ok], cfg.sampling.min_segment_time)


def recovery_options(
    x0: np.ndarray,
    v_target: float,
    cfg: PlannerConfig,
    entry: tuple[float, float] | None = None,
) -> list[OptionGroup]:
    """I = 1 back-up when the context's options all fail (e.g. at rest, or an initial a or v the
    nominal options cannot absorb): reach v_target over durations from 0.5 s to T_pred; if a
    lower limit v_entry starts at s_entry ahead (entry = (s_entry, v_entry)), also reach that
    point at that speed, timed from the current state."""
    sp = cfg.sampling
    T = np.geomspace(0.5, sp.T_pred, sp.recovery_times)
    groups = _group("recovery", _speed_targets(x0, v_target, T), T[:, None], sp.min_segment_time)
    s0, v0, a0 = float(x0[0]), max(float(x0[1]), 0.0), float(x0[2])
    if abs(a0) > 0.1:
        # absorb the initial acceleration: bring a to 0 with about half of a0·T gained or lost
        T_a = np.geomspace(0.4, 2.0, 4)
        v_f = np.clip(v0 + 0.5 * a0 * T_a, 0.0, None)
        s_f = s0 + 0.5 * (v0 + v_f) * T_a
        states = np.stack([s_f, v_f, np.zeros_like(s_f)], -1)[:, None, :]
        groups += _group("recovery", states, T_a[:, None], sp.min_segment_time)
    if entry is not None and entry[0] > s0 + 0.5:
        s_e, v_e = entry
        t_nom = _nominal_time(np.array(s_e - s0), v0, v_e).item()
        times = t_nom * np.linspace(0.8, 1.6, sp.recovery_times)
        states = np.tile(np.array([s_e, v_e, 0.0]), (times.size, 1))[:, None, :]
        groups += _group("recovery", states, times[:, None], sp.min_segment_time)
    return groups


def curve_options(ctx: SituationContext, x0: np.ndarray, cfg: PlannerConfig) -> list[OptionGroup]:
    """The context's pre-computed curve templates, shifted to the current position."""
    groups: list[OptionGroup] = []
    for tmpl in ctx.templates:
        for batch in shift_template(
            tmpl, float(x0[0]), cfg.cost.w_t, cfg.sampling.min_segment_time
        ):
            groups += _group(tmpl.kind, batch.states, batch.times, cfg.sampling.min_segment_time)
    return groups
