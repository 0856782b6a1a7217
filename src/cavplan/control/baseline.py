"""Baseline tracking controller: a kinematic path follower plus longitudinal trajectory tracking.

This is the simulator's stand-in for the paper's lateral NMPC (Sec. IV-E), and stays as the
baseline against which that controller is compared. It has two decoupled parts.

Lateral — kinematic (geometric) path following with curvature feed-forward. With the Frenet
offset d [m] (left positive) and heading error Δψ [rad] of the vehicle reference point to the
route, the commanded path curvature is

    κ_cmd = κ_ref(s + v·t_preview) − k_d·d − k_ψ·sin Δψ,

which for small errors gives d'' + k_ψ d' + k_d d = 0 in arc length (natural spatial frequency
√k_d [1/m], damping k_ψ / (2√k_d)). The preview t_preview [s] covers the steering lag. The
steering angle follows from inverting the single-track model's yaw rate
(:func:`cavplan.vehicle.model.yaw_rate`): δ_cmd = atan(l (1 + (v/v_char)²) κ_cmd).

Longitudinal — feed-forward of the planned acceleration, read ``a_lead`` [s] ahead to cover the
drive/brake lag, plus proportional feedback on the errors to the plan:

    a_cmd = a_plan(τ + a_lead) + k_v (v_plan(τ) − v) + k_s (s_plan(τ) − s),

with τ = t − t_plan the time since the plan was made. Past the end of the plan, the last state
is held (a_plan = 0 at a standstill).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.road.path import ReferencePath
from cavplan.vehicle.model import VehicleModel


class BaselineParams(BaseModel):
    """Gains of the baseline tracking controller (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    k_d: float = Field(0.08, gt=0, description="lateral offset gain k_d [1/m²]")
    k_psi: float = Field(0.5, gt=0, description="heading error gain k_ψ [1/m]")
    t_preview: float = Field(0.25, ge=0, description="curvature preview time [s]")
    k_s: float = Field(0.4, ge=0, description="position error gain k_s [1/s²]")
    k_v: float = Field(1.0, ge=0, description="speed error gain k_v [1/s]")
    a_lead: float = Field(0.25, ge=0, description="acceleration feed-forward lead [s]")


def steering_command(
    s: float, d: float, dpsi: float, v: float, route: ReferencePath, model: VehicleModel,
    p: BaselineParams,
) -> float:  # fmt: skip
    """δ_cmd [rad] from the Frenet pose (s [m], d [m], Δψ [rad]) and speed v [m/s]."""
    kappa_ref = float(np.interp(s + max(v, 0.0) * p.t_preview, route.s, route.kappa))
    kappa = kappa_ref - p.k_d * d - p.k_psi * np.sin(dpsi)
    return float(np.arctan(model.wheelbase * (1.0 + (v / model.v_char) ** 2) * kappa))


def acceleration_command(
    tau: float, s: float, v: float, plan_t: np.ndarray, plan_s: np.ndarray, plan_v: np.ndarray,
    plan_a: np.ndarray, p: BaselineParams,
) -> float:  # fmt: skip
    """a_cmd [m/s²] at τ [s] after the plan's start, from the ego's s [m] and v [m/s]."""
    a_ff = float(np.interp(tau + p.a_lead, plan_t, plan_a))
    s_ref = float(np.interp(tau, plan_t, plan_s))
    v_ref = float(np.interp(tau, plan_t, plan_v))
    return a_ff + p.k_v * (v_ref - v) + p.k_s * (s_ref - s)
