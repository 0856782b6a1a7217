"""1-D Kalman tracking of objects along a lane (arc length s [m], speed v [m/s]).

State x = [s, v] [m, m/s], covariance P [m², m²/s, m²/s²]. Constant-velocity model driven by
continuous white-noise acceleration of spectral density q [m²/s³]; over a step dt [s]

    F(dt) = [[1, dt], [0, 1]],   Q(dt) = q [[dt³/3, dt²/2], [dt²/2, dt]],
    x⁻ = F x,   P⁻ = F P Fᵀ + Q.

Positions are measured, z = H x + r with H = [1, 0], r ~ N(0, σ_s²):

    S = H P⁻ Hᵀ + σ_s²,   K = P⁻ Hᵀ / S,   x⁺ = x⁻ + K (z − H x⁻),
    P⁺ = (I − K H) P⁻ (I − K H)ᵀ + σ_s² K Kᵀ   (Joseph form),   NIS = (z − H x⁻)² / S.

With ``sigma_vm`` set, a detection's measured speed (radar Doppler) z_v is used as well: a
second scalar update with H = [0, 1] and r ~ N(0, σ_vm²) after the position one (the same
posterior as the joint update with R = diag(σ_s², σ_vm²), the noises being independent); a
track started from a measured speed then has σ_v = σ_vm instead of σ_v0. Detections without a
speed (NaN) get the position update only. Gating uses the position alone.

Association is global nearest neighbour (linear_sum_assignment) on the squared Mahalanobis
distance d² = (z − H x⁻)² / S of same-lane pairs with d² ≤ gate (χ²₁ 99 % = 6.63). With
``merge_distance`` set, two tracks of a lane closer than it at the step time are one object
(vehicles' centres are at least a length and a gap apart): the one with fewer hits is dropped.

Time must move forward. A tracker remembers the time `t` [s] of its last step and the latest
measurement time `t_meas` [s] it has processed; `track_step` raises ValueError("out-of-order ...")
if the step time is before `t` or a detection is older than `t_meas` (retrodiction is not
supported), and ValueError("future ...") if a detection is newer than the step time.

Degraded sensors (``adapt_window`` set): the measurement noise is estimated online from the
innovations. Every associated track gives ν² with its S = H P⁻ Hᵀ + R (position; speed alike
against the prior, ν_v ~ N(0, P⁻_vv + σ_vm²), if within the gate g too); the tracker keeps
the last ``adapt_window`` of them per channel. Only gated innovations are seen, so R̂ is the
maximum-likelihood variance of a censored sample: with v_i = H P⁻_i Hᵀ + R,

    log L(R) = Σ −½ log v_i − ν_i² / (2 v_i) − log F₁(g S_i / v_i)    (F₁: χ²₁ CDF),

maximised on a grid of ``ADAPT_GRID`` × the nominal variance. Once at least ``adapt_window``/4
innovations are in and R̂ exceeds ``adapt_ratio`` times the nominal σ_s² (σ_vm²), R̂ replaces it
in the gate, the updates and new tracks' P: a sensor noisier than nominal (``noise_factor``)
then gives wider, honest σ instead of overconfident tracks and duplicates. Below the ratio the
nominal values are used unchanged. Gated innovations are bounded, so a manoeuvre or a wrong
pairing cannot trip the estimate.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment
from scipy.special import erf

from cavplan.environment.objects import LanePrediction

_INFEASIBLE = 1e12  # assignment cost of a pair outside the gate or on another lane


class TrackerParams(BaseModel):
    """Parameters of the lane tracker (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    q: float = Field(0.5, gt=0, description="white-noise acceleration spectral density [m²/s³]")
    sigma_s: float = Field(0.5, gt=0, description="position measurement std σ_s [m]")
    gate: float = Field(6.63, gt=0, description="Mahalanobis gate d² (χ²₁ 99 %) [-]")
    max_coast: float = Field(1.0, ge=0, description="coast time before a track is dropped [s]")
    sigma_v0: float = Field(3.0, gt=0, description="initial speed std of a new track [m/s]")
    reacquire_distance: float = Field(
        3.0, ge=0, description="an unassociated detection this close to a track resets it [m]"
    )
    v0: float = Field(0.0, description="initial speed mean of a new track [m/s]")
    sigma_vm: float | None = Field(
        None, gt=0,
        description="speed measurement std σ_vm [m/s] (None: speeds only start tracks)",
    )  # fmt: skip
    adapt_window: int | None = Field(
        None, ge=8,
        description="innovations averaged in the measurement-noise estimate (None: off)",
    )  # fmt: skip
    adapt_ratio: float = Field(
        2.0, gt=1, description="the estimate replaces the nominal variance above this ratio [-]"
    )
    merge_distance: float = Field(
        0.0, ge=0,
        description="two tracks of a lane closer than this are one object: the one with fewer "
        "hits is dropped [m] (0: off; real vehicles' centres are a length and a gap apart)",
    )  # fmt: skip


# the lane tracker of the simulated sensors (the ego's and the MEC's): the sensors' 0.3 m / 0.3 m/s
# noise, the speed measured, the noise estimated online, duplicates within 3 m merged
SENSOR_TRACKER = TrackerParams(
    q=0.5, sigma_s=0.3, sigma_v0=1.5, sigma_vm=0.3, adapt_window=100, merge_distance=3.0
)


DEFAULT_PARAMS = TrackerParams()
ADAPT_GRID = np.geomspace(0.5, 100.0, 64)  # [-] candidate R̂ / nominal variance


def censored_variance(rows: np.ndarray, gate: float, nominal: float) -> float:
    """Maximum-likelihood measurement variance R̂ (module docstring) from rows (k, 3) of
    (ν², S used, H P⁻ Hᵀ) of innovations seen only if ν² ≤ gate S; on ADAPT_GRID × nominal."""
    R = nominal * ADAPT_GRID[:, None]
    nu2, S, hph = rows[None, :, 0], rows[None, :, 1], rows[None, :, 2]
    v = hph + R
    ll = -0.5 * np.log(v) - nu2 / (2.0 * v) - np.log(erf(np.sqrt(0.5 * gate * S / v)))
    return float(R[int(np.argmax(ll.sum(axis=1))), 0])


def cv_transition(dt: float | np.ndarray, q: float = DEFAULT_PARAMS.q):
    """F(dt), Q(dt) of the constant-velocity model, each of shape dt.shape + (2, 2).

    F = [[1, dt], [0, 1]],  Q = q [[dt³/3, dt²/2], [dt²/2, dt]]  (dt [s], q [m²/s³]).
    """
    dt = np.asarray(dt, dtype=float)
    one, zero = np.ones_like(dt), np.zeros_like(dt)
    F = np.stack([np.stack([one, dt], -1), np.stack([zero, one], -1)], -2)
    Q = q * np.stack(
        [np.stack([dt**3 / 3.0, dt**2 / 2.0], -1), np.stack([dt**2 / 2.0, dt], -1)], -2
    )
    return F, Q


def predict(x: np.ndarray, P: np.ndarray, dt, p: TrackerParams = DEFAULT_PARAMS):
    """Propagate N tracks by dt [s] (scalar or (N,)): x⁻ = F x (N, 2), P⁻ = F P Fᵀ + Q (N, 2, 2)."""
    x, P = np.asarray(x, dtype=float), np.asarray(P, dtype=float)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), x.shape[:-1])
    if np.any(dt < 0):
        raise ValueError("predict: dt must be >= 0 (no retrodiction)")
    F, Q = cv_transition(dt, p.q)
    xp = np.einsum("...ij,...j->...i", F, x)
    Pp = F @ P @ np.swapaxes(F, -1, -2) + Q
    return xp, 0.5 * (Pp + np.swapaxes(Pp, -1, -2))


def _scalar_update(x: np.ndarray, P: np.ndarray, nu: np.ndarray, i: int, r: float):
    """Update of N states with innovations nu (N,) of component i, variance r: S = Pᵢᵢ + r,
    K = P[:, i] / S, x⁺ = x + K ν, Joseph-form symmetrised P⁺; returns x⁺, P⁺, S."""
    S = P[..., i, i] + r
    K = P[..., :, i] / S[..., None]
    xu = x + K * nu[..., None]
    A = np.eye(2) - K[..., :, None] * np.eye(2)[i]
    Pu = A @ P @ np.swapaxes(A, -1, -2) + r * K[..., :, None] * K[..., None, :]
    return xu, 0.5 * (Pu + np.swapaxes(Pu, -1, -2)), S


def update(x: np.ndarray, P: np.ndarray, z, p: TrackerParams = DEFAULT_PARAMS):
    """Position update of N tracks with z [m] (N,); returns x⁺ (N, 2), P⁺ (N, 2, 2), NIS (N,).

    S = P₀₀ + σ_s², K = P[:, 0] / S, x⁺ = x + K ν with ν = z − s, Joseph-form P⁺, NIS = ν² / S.
    """
    x, P = np.asarray(x, dtype=float), np.asarray(P, dtype=float)
    nu = np.broadcast_to(np.asarray(z, dtype=float), x.shape[:-1]) - x[..., 0]
    xu, Pu, S = _scalar_update(x, P, nu, 0, p.sigma_s**2)
    return xu, Pu, nu**2 / S


def update_speed(x: np.ndarray, P: np.ndarray, zv, sigma_vm: float):
    """Speed update of N tracks with measured speeds zv [m/s] (N,) of std σ_vm [m/s]; returns
    x⁺ (N, 2), P⁺ (N, 2, 2). H = [0, 1]: S = P₁₁ + σ_vm², K = P[:, 1] / S, Joseph form as
    :func:`update`. Rows with a non-finite zv are returned unchanged."""
    x, P = np.asarray(x, dtype=float), np.asarray(P, dtype=float)
    zv = np.broadcast_to(np.asarray(zv, dtype=float), x.shape[:-1])
    ok = np.isfinite(zv)
    xu, Pu, _ = _scalar_update(x, P, np.where(ok, zv - x[..., 1], 0.0), 1, sigma_vm**2)
    return np.where(ok[..., None], xu, x), np.where(ok[..., None, None], Pu, P)


@dataclass(frozen=True)
class Track:
    """One lane track: state x = [s, v] (2,) [m, m/s] and P (2, 2) at t_last_update [s]."""

    id: int
    lane: str
    x: np.ndarray
    P: np.ndarray
    t_last_update: float
    hits: int = 1

    @property
    def s(self) -> float:
        return float(self.x[0])

    @property
    def v(self) -> float:
        return float(self.x[1])


@dataclass(frozen=True)
class Detections:
    """A batch of M position detections: lane names (M,), arc lengths s [m] (M,), times t [s].

    v [m/s] (M,), optional: a measured speed along the lane: the initial speed of a track the
    detection starts (NaN or None: the tracker's prior v0), and a measurement of the track's speed
    if ``TrackerParams.sigma_vm`` is set.
    """

    lane: np.ndarray
    s: np.ndarray
    t: np.ndarray
    v: np.ndarray | None = None

    def __post_init__(self) -> None:
        lane = np.asarray(self.lane, dtype=str).reshape(-1)
        s = np.asarray(self.s, dtype=float).reshape(-1)
        t = np.broadcast_to(np.asarray(self.t, dtype=float), s.shape).copy()
        v = np.full(s.shape, np.nan) if self.v is None else np.asarray(self.v, dtype=float)
        v = np.broadcast_to(v.reshape(-1) if v.ndim else v, s.shape).copy()
        if lane.shape != s.shape:
            raise ValueError("Detections: lane and s must have the same length")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(t))):
            raise ValueError("Detections: s and t must be finite")
        object.__setattr__(self, "lane", lane)
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "v", v)

    @staticmethod
    def empty() -> Detections:
        return Detections(np.array([], dtype=str), np.array([]), np.array([]))


@dataclass(frozen=True)
class MultiTracker:
    """Immutable set of tracks with the step time t [s] and latest measurement time t_meas [s]."""

    tracks: tuple[Track, ...] = field(default_factory=tuple)
    t: float = -np.inf
    t_meas: float = -np.inf
    next_id: int = 0
    # the last innovations of the measurement-noise estimate (module docstring; only with
    # adapt_window): per channel (position, speed) rows (ν², S, H P⁻ Hᵀ)
    noise: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 3)), np.zeros((0, 3)))
    variances: tuple[float, float] | None = None  # noise_variances, as the last step found them

    def noise_variances(self, p: TrackerParams = DEFAULT_PARAMS) -> tuple[float, float]:
        """The measurement variances (σ_s², σ_vm²) [m², m²/s²] the next step uses: the nominal
        ones, or the estimate R̂ where it exceeds them ``adapt_ratio`` times (σ_vm² is NaN
        without speed updates). Kept from the last step (computed with its ``p``)."""
        nominal = (p.sigma_s**2, np.nan if p.sigma_vm is None else p.sigma_vm**2)
        if p.adapt_window is None:
            return nominal
        if self.variances is not None:
            return self.variances
        out = []
        for rows, nom in zip(self.noise, nominal, strict=True):
            enough = rows.shape[0] >= p.adapt_window / 4 and np.isfinite(nom)
            est = censored_variance(rows, p.gate, nom) if enough else 0.0
            out.append(est if est > p.adapt_ratio * nom else nom)
        return out[0], out[1]

    @staticmethod
    def from_tracks(tracks: Sequence[Track]) -> MultiTracker:
        """Tracker whose clock is the latest update of `tracks`."""
        tracks = tuple(tracks)
        t = max((tr.t_last_update for tr in tracks), default=-np.inf)
        return MultiTracker(tracks, t, t, max((tr.id for tr in tracks), default=-1) + 1)

    def step(self, detections: Detections, t: float, p: TrackerParams = DEFAULT_PARAMS):
        return track_step(self, detections, t, p)

    def __len__(self) -> int:
        return len(self.tracks)

    def __iter__(self) -> Iterator[Track]:
        return iter(self.tracks)


def _initial_P(zv: np.ndarray, p: TrackerParams) -> np.ndarray:
    """(k, 2, 2) covariances of tracks started from detections with speeds zv [m/s] (k,):
    diag(σ_s², σ_vm²) where a speed was measured and σ_vm is set, else diag(σ_s², σ_v0²)."""
    measured = np.isfinite(zv) & (p.sigma_vm is not None)
    sv = np.where(measured, p.sigma_vm if p.sigma_vm is not None else p.sigma_v0, p.sigma_v0)
    P = np.zeros((zv.size, 2, 2))
    P[:, 0, 0], P[:, 1, 1] = p.sigma_s**2, sv**2
    return P


def track_step(
    tracks: MultiTracker | Sequence[Track],
    detections: Detections,
    t: float,
    p: TrackerParams = DEFAULT_PARAMS,
) -> MultiTracker:
    """One tracker cycle at time t [s]; pure (returns a new MultiTracker).

    Detections are processed in groups of equal timestamp, oldest first: every track is predicted
    from its last update to the group time, pairs on the same lane with d² ≤ gate are associated
    by global nearest neighbour and updated, unassociated detections start new tracks
    (x = [z, v_meas or v0], P = diag(σ_s², σ_vm² or σ_v0²)) — unless one lies within
    ``reacquire_distance`` of the prediction of a track of its lane that was not updated in this
    group: that track is re-initialised there (same id; the object manoeuvred out of its gate).
    Tracks not updated for more than max_coast are dropped
    (t − t_last_update > max_coast); the others coast (their state stays at the last update).

    Raises ValueError("out-of-order ...") if t is before the tracker time or a detection is older
    than the latest measurement already processed, ValueError("future ...") if a detection is
    newer than t.
    """
    trk = tracks if isinstance(tracks, MultiTracker) else MultiTracker.from_tracks(tracks)
    t = float(t)
    if t < trk.t:
        raise ValueError(f"out-of-order step: t = {t} s is before the tracker time {trk.t} s")
    det = detections
    if det.t.size and det.t.min() < trk.t_meas:
        raise ValueError(
            f"out-of-order detections: stamp {det.t.min()} s is older than the last update "
            f"{trk.t_meas} s of the tracker"
        )
    if det.t.size and det.t.max() > t:
        raise ValueError(f"future detections: stamp {det.t.max()} s is after the step time {t} s")

    ids = np.array([tr.id for tr in trk.tracks], dtype=int)
    lanes = np.array([tr.lane for tr in trk.tracks], dtype=str)
    x = np.array([tr.x for tr in trk.tracks], dtype=float).reshape(-1, 2)
    P = np.array([tr.P for tr in trk.tracks], dtype=float).reshape(-1, 2, 2)
    tlu = np.array([tr.t_last_update for tr in trk.tracks], dtype=float)
    hits = np.array([tr.hits for tr in trk.tracks], dtype=int)
    next_id = trk.next_id
    nominal_p = p
    r_s, r_v = trk.noise_variances(p)
    if r_s != p.sigma_s**2 or (p.sigma_vm is not None and r_v != p.sigma_vm**2):
        sv = None if np.isnan(r_v) else float(np.sqrt(r_v))
        p = p.model_copy(update={"sigma_s": float(np.sqrt(r_s)), "sigma_vm": sv})
    samples: tuple[list, list] = ([], [])  # (ν², S, H P⁻ Hᵀ) rows per channel

    for tg in np.unique(det.t):
        sel = det.t == tg
        z, zl, zv = det.s[sel], det.lane[sel], det.v[sel]
        used = np.zeros(z.size, dtype=bool)
        if ids.size:
            xp, Pp = predict(x, P, tg - tlu, p)
            d2 = (z[None, :] - xp[:, 0, None]) ** 2 / (Pp[:, 0, 0, None] + p.sigma_s**2)
            feasible = (lanes[:, None] == zl[None, :]) & (d2 <= p.gate)
            if feasible.any():
                r, c = linear_sum_assignment(np.where(feasible, d2, _INFEASIBLE))
                ok = feasible[r, c]
                r, c = r[ok], c[ok]
                hph = Pp[r, 0, 0]
                samples[0].append(np.stack([(z[c] - xp[r, 0]) ** 2, hph + p.sigma_s**2, hph], -1))
                x[r], P[r], _ = update(xp[r], Pp[r], z[c], p)
                if p.sigma_vm is not None:
                    # the speed innovation against the prior: N(0, P⁻_vv + σ_vm²) whatever
                    # the position noise is
                    hph = Pp[r, 1, 1]
                    S_v = hph + p.sigma_vm**2
                    nu2 = (zv[c] - xp[r, 1]) ** 2
                    inside = np.isfinite(nu2) & (nu2 <= p.gate * S_v)
                    samples[1].append(np.stack([nu2, S_v, hph], -1)[inside])
                    x[r], P[r] = update_speed(x[r], P[r], zv[c], p.sigma_vm)
                tlu[r], hits[r], used[c] = tg, hits[r] + 1, True
        if ids.size and (~used).any() and p.reacquire_distance > 0:
            # a detection outside every gate but right at a track of its lane (the object
            # manoeuvred): re-acquire that track instead of starting a duplicate (xp of the
            # association above is still the prediction of every track not updated here)
            for c in np.flatnonzero(~used):
                same = (lanes == zl[c]) & (tlu < tg)  # not already updated in this group
                if not same.any():
                    continue
                dist = np.where(same, np.abs(xp[:, 0] - z[c]), np.inf)
                r = int(np.argmin(dist))
                if dist[r] <= p.reacquire_distance:
                    v_init = zv[c] if np.isfinite(zv[c]) else xp[r, 1]
                    x[r], P[r] = np.array([z[c], v_init]), _initial_P(zv[c : c + 1], p)[0]
                    tlu[r], hits[r], used[c] = tg, hits[r] + 1, True
        k = int(np.count_nonzero(~used))
        if k:
            ids = np.concatenate([ids, next_id + np.arange(k)])
            next_id += k
            lanes = np.concatenate([lanes, zl[~used]])
            v_init = np.where(np.isfinite(zv[~used]), zv[~used], p.v0)
            x = np.concatenate([x, np.stack([z[~used], v_init], -1)])
            P = np.concatenate([P, _initial_P(zv[~used], p)])
            tlu = np.concatenate([tlu, np.full(k, tg)])
            hits = np.concatenate([hits, np.ones(k, dtype=int)])

    alive = t - tlu <= p.max_coast
    if p.merge_distance > 0 and ids.size > 1:
        alive &= ~_duplicates(lanes, x[:, 0] + x[:, 1] * (t - tlu), hits, ids, p.merge_distance)
    keep = np.flatnonzero(alive)
    new_tracks = tuple(
        Track(int(ids[i]), str(lanes[i]), x[i].copy(), P[i].copy(), float(tlu[i]), int(hits[i]))
        for i in keep
    )
    t_meas = max(trk.t_meas, float(det.t.max())) if det.t.size else trk.t_meas
    if p.adapt_window is None:
        return MultiTracker(new_tracks, t, t_meas, next_id, trk.noise)
    noise = tuple(np.concatenate([trk.noise[k], *samples[k]])[-p.adapt_window :] for k in (0, 1))
    out = MultiTracker(new_tracks, t, t_meas, next_id, noise)
    return replace(out, variances=out.noise_variances(nominal_p))


def _duplicates(lanes, s, hits, ids, distance: float) -> np.ndarray:
    """Mask of the tracks to drop: of two on one lane with |Δs| < distance [m] (s at the step
    time), the one with fewer hits (equal hits: the newer id); chains are resolved from the
    best track down."""
    drop = np.zeros(ids.size, dtype=bool)
    for i in np.lexsort((ids, -hits)):  # best first: most hits, then oldest id
        if not drop[i]:
            near = (lanes == lanes[i]) & (np.abs(s - s[i]) < distance)
            near[i] = False
            drop |= near
    return drop


def lane_prediction(
    track: Track,
    t_now: float,
    horizon: float = 10.0,
    dt: float = 0.1,
    p: TrackerParams = DEFAULT_PARAMS,
) -> LanePrediction:
    """Gaussian prediction μ(τ), σ(τ) along the track's lane for τ = 0, dt, …, horizon [s].

    Latency compensation: the state is first predicted from t_last_update to t_now (x₀, P₀);
    then with the same model μ(τ) = s₀ + v₀ τ and σ(τ) = sqrt(P_ss(τ)), where
    P_ss(τ) = P₀₀ + 2 P₀₁ τ + P₁₁ τ² + q τ³ / 3 grows monotonically. τ is counted from t_now.
    """
    if t_now < track.t_last_update:
        raise ValueError(
            f"out-of-order prediction: t_now = {t_now} s is before the last update "
            f"{track.t_last_update} s"
        )
    if not (horizon > 0 and dt > 0):
        raise ValueError("lane_prediction: horizon and dt must be > 0")
    x0, P0 = predict(track.x[None], track.P[None], t_now - track.t_last_update, p)
    tau = dt * np.arange(int(np.floor(horizon / dt + 1e-9)) + 1)
    xk, Pk = predict(np.repeat(x0, tau.size, 0), np.repeat(P0, tau.size, 0), tau, p)
    return LanePrediction(track.lane, tau, xk[:, 0], np.sqrt(Pk[:, 0, 0]))


def lane_predictions(
    tracks: Sequence[Track],
    t_now: float,
    horizon: float = 10.0,
    dt: float = 0.1,
    p: TrackerParams = DEFAULT_PARAMS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`lane_prediction` of many tracks at once, in closed form.

    Returns (τ (K,), μ (N, K), σ (N, K), x₀ (N, 2)) with x₀, P₀ the states predicted from each
    track's last update to t_now, μ(τ) = s₀ + v₀ τ and σ(τ)² = P₀,ss + 2 P₀,sv τ + P₀,vv τ² +
    q τ³/3 — the same numbers as propagating F, Q step by step.
    """
    if not (horizon > 0 and dt > 0):
        raise ValueError("lane_predictions: horizon and dt must be > 0")
    tau = dt * np.arange(int(np.floor(horizon / dt + 1e-9)) + 1)
    if not tracks:
        z = np.zeros((0, tau.size))
        return tau, z, z.copy(), np.zeros((0, 2))
    age = t_now - np.array([tr.t_last_update for tr in tracks])
    if np.any(age < 0):
        raise ValueError(f"out-of-order prediction: t_now = {t_now} s is before a last update")
    x0, P0 = predict(np.array([tr.x for tr in tracks]), np.array([tr.P for tr in tracks]), age, p)
    mu = x0[:, 0, None] + x0[:, 1, None] * tau
    var = (
        P0[:, 0, 0, None] + 2.0 * P0[:, 0, 1, None] * tau + P0[:, 1, 1, None] * tau**2
        + p.q * tau**3 / 3.0
    )  # fmt: skip
    return tau, mu, np.sqrt(var), x0
