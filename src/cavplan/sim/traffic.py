"""Main-road traffic of the closed-loop simulation: IDM car following on one lane.

Every vehicle drives along the centre line of ONE lane; ``s`` [m] is the arc length of the
vehicle's geometric centre along that centre line (:class:`~cavplan.road.path.ReferencePath`),
``v`` [m/s] its speed. The longitudinal model is the Intelligent Driver Model (Treiber,
Hennecke & Helbing 2000)::

    a = a_max [1 − (v/v0)^δ − (s*/g)²],   s* = s0 + max(0, v T + v Δv / (2 √(a_max b))),

with the bumper-to-bumper gap g [m] to the leader (g = ∞ on a free road), the approach rate
Δv = v − v_leader [m/s] and the desired speed v0 = v_sl · f of each driver, f ~ N(1, sd²)
clipped to [f_min, f_max]. The IDM itself has no braking bound; a is clipped to
[−a_phys, a_max] (a_phys = 9 m/s², about the friction limit of a passenger car on dry asphalt),
and g ≤ 0 (overlap) commands −a_phys.

A vehicle with a finite ``exit_s`` [m] turns off the lane there (the main-road vehicle turning
right so that a gap opens): over the last ``turn_distance`` [m] before exit_s its acceleration
is additionally limited to the constant deceleration that reaches ``turn_speed`` v_t at exit_s,
a_turn = −(v² − v_t²) / (2 (exit_s − s)) (or the free-road IDM towards v_t once v ≤ v_t), and it
is removed once s ≥ exit_s. Vehicles with s ≥ lane length are removed too.

Time integration is the ballistic scheme (acceleration constant over a step, v ≥ 0)::

    v' = max(v + a dt, 0),   s' = s + v dt + a dt²/2   (or s − v²/(2a) if the vehicle stops).

:class:`LaneTraffic` is an immutable snapshot (frozen dataclass of read-only arrays); every
:func:`step` returns a new one, so there is no hidden state. Randomness only enters through the
numpy Generator passed to :func:`spawn`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from cavplan.road.junction import Lane

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_MIN_TURN_DISTANCE = 0.5  # [m] floor of exit_s − s in the turn deceleration (avoids 1/0)


class IDMParams(BaseModel):
    """Parameters of the IDM drivers of the main road (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    a_max: float = Field(1.5, gt=0, description="maximum acceleration a_max [m/s²]")
    b_comf: float = Field(2.0, gt=0, description="comfortable deceleration b [m/s²]")
    T: float = Field(1.2, ge=0, description="desired time headway T [s]")
    s0: float = Field(2.0, ge=0, description="minimum standstill gap s0 [m]")
    delta: float = Field(4.0, gt=0, description="acceleration exponent δ [-]")
    length: float = Field(4.5, gt=0, description="vehicle length [m]")
    sd: float = Field(0.05, ge=0, description="std of the desired-speed factor f [-]")
    factor_min: float = Field(0.9, gt=0, description="lower clip of f [-]")
    factor_max: float = Field(1.1, gt=0, description="upper clip of f [-]")
    a_phys: float = Field(9.0, gt=0, description="physical braking limit [m/s²]")
    turn_speed: float = Field(3.0, gt=0, description="speed v_t at exit_s of a turner [m/s]")
    turn_distance: float = Field(25.0, gt=0, description="slow-down zone before exit_s [m]")

    @model_validator(mode="after")
    def _check_factor(self) -> IDMParams:
        if self.factor_min > self.factor_max:
            raise ValueError("factor_min must not exceed factor_max")
        return self


def idm_acceleration(
    v: ArrayLike, v0: ArrayLike, gap: ArrayLike, dv: ArrayLike, p: IDMParams
) -> FloatArray:
    """IDM acceleration [m/s²], broadcast over all inputs.

    a = a_max [1 − (v/v0)^δ − (s*/gap)²], s* = s0 + max(0, v T + v dv / (2 √(a_max b))), with
    v [m/s] ≥ 0, desired speed v0 [m/s] > 0, bumper-to-bumper ``gap`` [m] (inf = free road)
    and dv = v − v_leader [m/s]. The result is clipped to [−a_phys, a_max]; gap ≤ 0 gives −a_phys.
    """
    v, v0, gap, dv = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (v, v0, gap, dv)))
    s_star = p.s0 + np.maximum(0.0, v * p.T + v * dv / (2.0 * np.sqrt(p.a_max * p.b_comf)))
    ok = gap > 0.0
    ratio = np.divide(s_star, gap, out=np.zeros_like(s_star), where=ok)  # s*/∞ = 0
    a = p.a_max * (1.0 - (v / v0) ** p.delta - ratio**2)
    a = np.where(ok, a, -p.a_phys)
    return np.clip(a, -p.a_phys, p.a_max)


@dataclass(frozen=True, eq=False)
class LaneTraffic:
    """Vehicles on one lane, sorted by ascending s; all arrays (N,) and read-only.

    ids: vehicle identifiers; s: centre arc length [m]; v: speed [m/s]; v0: desired speed
    [m/s]; length: vehicle length [m]; exit_s: arc length [m] where the vehicle turns off
    (NaN = never); lane_length [m]: vehicles with s ≥ lane_length are removed.
    """

    ids: IntArray
    s: FloatArray
    v: FloatArray
    v0: FloatArray
    length: FloatArray
    exit_s: FloatArray
    lane_length: float
    params: IDMParams

    def __post_init__(self) -> None:
        ids = np.asarray(self.ids, dtype=np.int64).reshape(-1).copy()
        n = ids.shape[0]
        for name in ("s", "v", "v0", "length", "exit_s"):
            arr = np.asarray(getattr(self, name), dtype=float).reshape(-1).copy()
            if arr.shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        ids.setflags(write=False)
        object.__setattr__(self, "ids", ids)
        if np.any(self.v < 0.0) or np.any(self.v0 <= 0.0) or np.any(self.length <= 0.0):
            raise ValueError("need v ≥ 0, v0 > 0 and length > 0")

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.ids.shape[0])

    def select(self, mask: ArrayLike) -> LaneTraffic:
        """New snapshot with the vehicles where ``mask`` is True (or at the given indices)."""
        m = np.asarray(mask)
        return LaneTraffic(
            self.ids[m], self.s[m], self.v[m], self.v0[m], self.length[m], self.exit_s[m],
            self.lane_length, self.params,
        )  # fmt: skip


def _sorted(t: LaneTraffic) -> LaneTraffic:
    return t.select(np.argsort(t.s, kind="stable"))


def spawn(
    lane: Lane,
    s: ArrayLike,
    v: ArrayLike,
    v_sl: float,
    rng: np.random.Generator | None = None,
    params: IDMParams | None = None,
    exit_s: ArrayLike | None = None,
    desired_speed: ArrayLike | None = None,
    ids: ArrayLike | None = None,
) -> LaneTraffic:
    """Vehicles at centre arc lengths ``s`` [m] on ``lane`` with speeds ``v`` [m/s].

    Desired speeds v0 = v_sl f [m/s], f = clip(N(1, sd²), factor_min, factor_max) drawn from
    ``rng`` (f = 1 for all if rng is None), unless ``desired_speed`` [m/s] is given. ``exit_s``
    [m] per vehicle (NaN = stays on the lane), ``ids`` default to 0..N−1. Result sorted by s.
    """
    p = params if params is not None else IDMParams()
    s_arr = np.atleast_1d(np.asarray(s, dtype=float)).reshape(-1)
    n = s_arr.shape[0]
    v_arr = np.broadcast_to(np.asarray(v, dtype=float), (n,))
    if desired_speed is not None:
        v0 = np.broadcast_to(np.asarray(desired_speed, dtype=float), (n,))
    elif rng is not None:
        v0 = v_sl * np.clip(rng.normal(1.0, p.sd, n), p.factor_min, p.factor_max)
    else:
        v0 = np.full(n, float(v_sl))
    ex = np.full(n, np.nan) if exit_s is None else np.broadcast_to(np.asarray(exit_s, float), (n,))
    id_arr = np.arange(n) if ids is None else np.asarray(ids)
    t = LaneTraffic(id_arr, s_arr, v_arr, v0, np.full(n, p.length), ex, lane.centre.length, p)
    return _sorted(t)


def join(a: LaneTraffic, b: LaneTraffic) -> LaneTraffic:
    """Union of two snapshots of the same lane (parameters and lane length of ``a``)."""
    cat = [np.concatenate([getattr(a, k), getattr(b, k)]) for k in ("ids", "s", "v", "v0")]
    rest = [np.concatenate([getattr(a, k), getattr(b, k)]) for k in ("length", "exit_s")]
    return _sorted(LaneTraffic(*cat, *rest, a.lane_length, a.params))


def _leader_gaps(
    t: LaneTraffic, obs_s: FloatArray, obs_v: FloatArray, obs_len: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Bumper-to-bumper gap [m] and leader speed [m/s] of each vehicle (gap inf: no leader).

    The leader is the next vehicle ahead in s or the nearest obstacle whose rear is not behind
    the vehicle's front, whichever is nearer in s (the vehicle on a tie); gap = s_leader − s −
    (length_leader + length)/2. An obstacle the vehicle is already alongside (its rear behind
    the vehicle's front) is not followed: it stands beside the vehicle's path, not across it
    (contact between the two is the collision check's business).
    """
    n = t.n
    lead_s = np.append(t.s[1:], np.inf)
    lead_v = np.append(t.v[1:], t.v[-1:])
    lead_len = np.append(t.length[1:], 0.0)
    if obs_s.size:
        ahead = (obs_s - 0.5 * obs_len)[None, :] >= (t.s + 0.5 * t.length)[:, None]  # (n, m)
        cand = np.where(ahead, obs_s[None, :], np.inf)
        k = np.argmin(cand, axis=1)
        nearer = cand[np.arange(n), k] < lead_s
        lead_s = np.where(nearer, obs_s[k], lead_s)
        lead_v = np.where(nearer, obs_v[k], lead_v)
        lead_len = np.where(nearer, obs_len[k], lead_len)
    has = np.isfinite(lead_s)
    gap = np.where(has, lead_s - t.s - 0.5 * (lead_len + t.length), np.inf)
    v_lead = np.where(has, lead_v, t.v)
    return gap, v_lead


def accelerations(
    t: LaneTraffic,
    obstacle_s: ArrayLike | None = None,
    obstacle_v: ArrayLike | None = None,
    obstacle_length: ArrayLike | None = None,
) -> FloatArray:
    """Acceleration [m/s²] of every vehicle: IDM behind its leader, limited by the turn rule.

    Optional obstacles (e.g. the ego vehicle after merging) at centre arc lengths
    ``obstacle_s`` [m] with speeds ``obstacle_v`` [m/s] (default 0) and lengths
    ``obstacle_length`` [m] (default params.length) are followed like vehicles, once their rear
    is ahead of the vehicle's front (not by a vehicle alongside, :func:`_leader_gaps`).
    In the zone exit_s − turn_distance ≤ s < exit_s: a ≤ −(v² − v_t²)/(2 (exit_s − s)) if
    v > v_t, else a ≤ a_max (1 − (v/v_t)^δ).
    """
    p = t.params
    o_s = np.atleast_1d(np.asarray([] if obstacle_s is None else obstacle_s, dtype=float))
    m = o_s.shape[0]
    o_v = np.broadcast_to(np.asarray(0.0 if obstacle_v is None else obstacle_v, float), (m,))
    o_l = obstacle_length if obstacle_length is not None else p.length
    o_l = np.broadcast_to(np.asarray(o_l, dtype=float), (m,))
    gap, v_lead = _leader_gaps(t, o_s, o_v, o_l)
    a = idm_acceleration(t.v, t.v0, gap, t.v - v_lead, p)
    d_rem = t.exit_s - t.s  # NaN for vehicles that do not turn
    with np.errstate(invalid="ignore"):
        zone = np.isfinite(d_rem) & (d_rem <= p.turn_distance)
    vt = p.turn_speed
    brake = -(t.v**2 - vt**2) / (2.0 * np.maximum(np.nan_to_num(d_rem), _MIN_TURN_DISTANCE))
    a_turn = np.where(t.v > vt, brake, p.a_max * (1.0 - (t.v / vt) ** p.delta))
    a = np.where(zone, np.minimum(a, a_turn), a)
    return np.clip(a, -p.a_phys, p.a_max)


@functools.lru_cache(maxsize=64)
def idm_param_vector(p: IDMParams) -> FloatArray:
    """Parameters in the layout of :mod:`cavplan.sim.kernels` (A_MAX … TURN_DIST); read-only."""
    vec = np.array([p.a_max, p.b_comf, p.T, p.s0, p.delta, p.a_phys, p.turn_speed, p.turn_distance])
    vec.setflags(write=False)
    return vec


def _unchecked(t: LaneTraffic, idx: IntArray | None, s: FloatArray, v: FloatArray) -> LaneTraffic:
    """The vehicles ``idx`` (None: all, in order) of ``t`` with new s and v, without
    re-validating (internal). Unchanged read-only arrays are shared, not copied."""
    out = object.__new__(LaneTraffic)
    if idx is None:
        vals = (("ids", t.ids), ("s", s), ("v", v), ("v0", t.v0), ("length", t.length),
                ("exit_s", t.exit_s))  # fmt: skip
    else:
        vals = (("ids", t.ids[idx]), ("s", s[idx]), ("v", v[idx]), ("v0", t.v0[idx]),
                ("length", t.length[idx]), ("exit_s", t.exit_s[idx]))  # fmt: skip
    for name, val in vals:
        if val.flags.writeable:
            val.setflags(write=False)
        object.__setattr__(out, name, val)
    object.__setattr__(out, "lane_length", t.lane_length)
    object.__setattr__(out, "params", t.params)
    return out


_NO_OBSTACLE = np.zeros(0)


def step_fast(
    traffic: LaneTraffic, dt: float, obstacle_s=None, obstacle_v=None, obstacle_length=None
) -> LaneTraffic:
    """:func:`step` through the compiled kernel (same result; for the simulator's loop)."""
    from cavplan.sim.kernels import idm_step

    t = traffic
    if t.n == 0:
        return t
    if obstacle_s is None:
        o_s = o_v = o_l = _NO_OBSTACLE
    else:
        o_s = np.asarray(obstacle_s, dtype=float).reshape(-1)
        m = o_s.shape[0]
        o_v = np.broadcast_to(np.asarray(0.0 if obstacle_v is None else obstacle_v, float), (m,))
        o_l = t.params.length if obstacle_length is None else obstacle_length
        o_l = np.ascontiguousarray(np.broadcast_to(np.asarray(o_l, dtype=float), (m,)))
        o_v = np.ascontiguousarray(o_v)
    s_new, v_new, keep = idm_step(
        t.s, t.v, t.v0, t.length, t.exit_s, o_s, o_v, o_l, idm_param_vector(t.params),
        float(dt), t.lane_length,
    )  # fmt: skip
    if keep.all() and (t.n < 2 or np.all(s_new[1:] >= s_new[:-1])):
        return _unchecked(t, None, s_new, v_new)
    idx = np.flatnonzero(keep)
    idx = idx[np.argsort(s_new[idx], kind="stable")]
    return _unchecked(t, idx, s_new, v_new)


def step(
    traffic: LaneTraffic,
    dt: float,
    obstacle_s: ArrayLike | None = None,
    obstacle_v: ArrayLike | None = None,
    obstacle_length: ArrayLike | None = None,
) -> LaneTraffic:
    """Advance by ``dt`` [s] with the ballistic update (module docstring); returns a new snapshot.

    Vehicles with s ≥ exit_s (turned off) or s ≥ lane_length (left the lane) are removed; the
    result is sorted by s. Obstacles: see :func:`accelerations`.
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number, got {dt}")
    t = traffic
    a = accelerations(t, obstacle_s, obstacle_v, obstacle_length)
    v_new = t.v + a * dt
    stops = v_new < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        ds = np.where(stops, -(t.v**2) / (2.0 * a), t.v * dt + 0.5 * a * dt * dt)
    s_new = t.s + ds
    v_new = np.maximum(v_new, 0.0)
    with np.errstate(invalid="ignore"):
        keep = (s_new < t.lane_length) & ~(s_new >= t.exit_s)
    idx = np.flatnonzero(keep)
    idx = idx[np.argsort(s_new[idx], kind="stable")]
    return LaneTraffic(
        t.ids[idx], s_new[idx], v_new[idx], t.v0[idx], t.length[idx], t.exit_s[idx],
        t.lane_length, t.params,
    )  # fmt: skip


def poses(
    traffic: LaneTraffic, lane: Lane
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """World poses of the vehicle centres: (x [m], y [m], yaw [rad], v [m/s]), each (N,).

    (x, y) = P(s) and yaw = ψ(s) of the lane centre ReferencePath at the vehicles' s.
    """
    if traffic.n == 0:
        empty = np.zeros(0)
        return empty, empty.copy(), empty.copy(), empty.copy()
    c, s = lane.centre, np.clip(traffic.s, 0.0, lane.centre.length)
    x, y = np.interp(s, c.s, c.xy[:, 0]), np.interp(s, c.s, c.xy[:, 1])
    return x, y, np.interp(s, c.s, c.heading), traffic.v.copy()
