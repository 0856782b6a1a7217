"""Ego vehicle: nonlinear single-track (bicycle) model with actuator lag and limits.

State x = (x [m], y [m], ψ [rad], v [m/s], δ [rad], a [m/s²]) in the map frame; inputs are the
commanded steering angle δ_cmd [rad] and acceleration a_cmd [m/s²]. Dynamics (docs/design.md §6, the
model of the lateral tracking, here in world coordinates):

    ẋ = v cos ψ,  ẏ = v sin ψ,  ψ̇ = v δ / (l (1 + (v/v_char)²)),
    δ̇ = clip((δ_cmd − δ)/τ_δ, ±δ̇_max),  ȧ = (a_cmd − a)/τ_a,  v̇ = a (v stays ≥ 0),

with δ ∈ [−δ_max, δ_max] and a ∈ [a_min, a_max]. Integrated by classic RK4 at a fixed step; the
limits are applied after each step. Vectorised over a leading batch axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class VehicleModel(BaseModel):
    """Parameters of the single-track model (defaults: a mid-size passenger car)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    wheelbase: float = Field(2.8, gt=0, description="l [m]")
    v_char: float = Field(20.0, gt=0, description="characteristic velocity [m/s]")
    delta_max: float = Field(0.55, gt=0, description="steering angle limit [rad]")
    delta_rate_max: float = Field(0.7, gt=0, description="steering rate limit [rad/s]")
    tau_delta: float = Field(0.1, gt=0, description="steering actuator time constant [s]")
    tau_a: float = Field(0.25, gt=0, description="drive/brake actuator time constant [s]")
    a_min: float = Field(-6.0, lt=0, description="hardest braking the vehicle can do [m/s²]")
    a_max: float = Field(3.0, gt=0, description="strongest acceleration [m/s²]")


@dataclass(frozen=True)
class VehicleState:
    """Batch of states (..., 6): x, y, psi, v, delta, a (see the module docstring)."""

    x: np.ndarray

    @property
    def v(self) -> np.ndarray:
        return self.x[..., 3]


def min_turning_radius(p: VehicleModel) -> float:
    """The smallest radius [m] of a path the model can drive: its curvature ψ̇/v =
    δ / (l (1 + (v/v_char)²)) is largest at δ = δ_max as v → 0, so R_min = l / δ_max (of the
    reference point; 5.09 m with the defaults). No speed follows a tighter bend."""
    return p.wheelbase / p.delta_max


def yaw_rate(v: np.ndarray, delta: np.ndarray, p: VehicleModel) -> np.ndarray:
    """ψ̇ = v δ / (l (1 + (v/v_char)²)) [rad/s]."""
    return v * delta / (p.wheelbase * (1.0 + (v / p.v_char) ** 2))


def lateral_acceleration(v: np.ndarray, delta: np.ndarray, p: VehicleModel) -> np.ndarray:
    """a⊥ = v ψ̇ = δ v² / (l (1 + (v/v_char)²)) [m/s²] (paper eq. 13)."""
    return v * yaw_rate(v, delta, p)


def _derivative(x: np.ndarray, u: np.ndarray, p: VehicleModel) -> np.ndarray:
    psi, delta, a = x[..., 2], x[..., 4], x[..., 5]
    v = np.maximum(x[..., 3], 0.0)  # brakes hold a standing vehicle: no reversing
    d = np.empty_like(x)
    d[..., 0] = v * np.cos(psi)
    d[..., 1] = v * np.sin(psi)
    d[..., 2] = yaw_rate(v, delta, p)
    d[..., 3] = np.where((x[..., 3] <= 0.0) & (a < 0.0), 0.0, a)
    d[..., 4] = np.clip((u[..., 0] - delta) / p.tau_delta, -p.delta_rate_max, p.delta_rate_max)
    d[..., 5] = (u[..., 1] - a) / p.tau_a
    return d


def step(x: np.ndarray, u: np.ndarray, dt: float, p: VehicleModel) -> np.ndarray:
    """One RK4 step of dt [s] from states x (..., 6) with inputs u (..., 2) = (δ_cmd, a_cmd).

    Commands are clipped to the limits first; after the step δ and a are clipped to their
    ranges and v is kept ≥ 0 (a braking vehicle stops, it does not reverse).
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float).copy()
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise ValueError("vehicle state or command is not finite")
    u[..., 0] = np.clip(u[..., 0], -p.delta_max, p.delta_max)
    u[..., 1] = np.clip(u[..., 1], p.a_min, p.a_max)
    k1 = _derivative(x, u, p)
    k2 = _derivative(x + 0.5 * dt * k1, u, p)
    k3 = _derivative(x + 0.5 * dt * k2, u, p)
    k4 = _derivative(x + dt * k3, u, p)
    out = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    out[..., 4] = np.clip(out[..., 4], -p.delta_max, p.delta_max)
    out[..., 5] = np.clip(out[..., 5], p.a_min, p.a_max)
    stopped = out[..., 3] <= 0.0  # at rest the brakes hold it: actual acceleration 0
    out[..., 3] = np.maximum(out[..., 3], 0.0)
    out[..., 5] = np.where(stopped & (out[..., 5] < 0.0), 0.0, out[..., 5])
    return out


def param_vector(p: VehicleModel) -> np.ndarray:
    """(l, v_char, δ_max, δ̇_max, τ_δ, τ_a, a_min, a_max): the layout of the compiled step."""
    return np.array(
        [p.wheelbase, p.v_char, p.delta_max, p.delta_rate_max, p.tau_delta, p.tau_a, p.a_min,
         p.a_max]
    )  # fmt: skip


def step_fast(x: np.ndarray, u: np.ndarray, dt: float, params: np.ndarray) -> np.ndarray:
    """:func:`step` for ONE state (6,) through the compiled kernel; params from
    :func:`param_vector`. Same limits and the same finiteness check."""
    from cavplan.vehicle.kernel import vehicle_step

    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise ValueError("vehicle state or command is not finite")
    return vehicle_step(np.asarray(x, float), np.asarray(u, float), float(dt), params)
