"""Planner configuration: typed, validated, with defaults equal to the seed paper's parameters.

Where the paper gives a number (a_min, a_max, a_perp_max, v_sl, T_pred, w_t, N_t) the default is
that number. Where it gives none (reaction times, weights, risk threshold, sampling densities),
the default is a documented choice of ours. All quantities are SI.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class VehicleParams(_Frozen):
    """Ego vehicle geometry [m]."""

    length: float = Field(4.8, gt=0, description="bounding-box length [m]")
    width: float = Field(1.9, gt=0, description="bounding-box width [m]")
    wheelbase: float = Field(2.8, gt=0, description="wheel base l [m]")


class LimitParams(_Frozen):
    """Dynamic constraints S_C of the ego (paper Sec. II)."""

    a_min: float = Field(-4.0, lt=0, description="minimum longitudinal acceleration [m/s²]")
    a_max: float = Field(2.0, gt=0, description="maximum longitudinal acceleration [m/s²]")
    a_perp_max: float = Field(1.45, gt=0, description="maximum lateral acceleration [m/s²]")
    jerk_emergency: float = Field(
        10.0, gt=0, description="jerk of the emergency brake ramp to a_min [m/s³]"
    )
    v_tolerance: float = Field(0.05, ge=0, description="tolerance of the v_max checks [m/s]")
    v_negative_tolerance: float = Field(
        1e-3, ge=0, description="tolerance of the v ≥ 0 check [m/s]"
    )
    t_grace: float = Field(
        3.0,
        gt=0,
        description="time to return below v_max from an initial excess [s] (3 s: a 1 m/s "
        "excess is shed within the comfort bound on jerk)",
    )
    a_tolerance: float = Field(1e-6, ge=0, description="tolerance of the acceleration check")
    jerk_max: float | None = Field(
        1.5,
        gt=0,
        description="comfort bound on |jerk| of the options with I >= 1 [m/s³] (not in the "
        "paper; None: the paper's S_C). Fail-safe stops (I = 0) and the emergency brake are exempt",
    )


class SafetyParams(_Frozen):
    """Parameters of the safe distance (docs/design.md §3) and the rational-driver assumption."""

    ego_reaction_time: float = Field(0.3, ge=0, description="ego reaction time δ [s]")
    other_reaction_time: float = Field(1.0, ge=0, description="other road users' δ [s]")
    other_brake_follow: float = Field(
        4.0, gt=0, description="braking of another road user following the ego [m/s²]"
    )
    other_brake_lead: float = Field(
        6.0, gt=0, description="hardest braking of another road user leading the ego [m/s²]"
    )
    other_accel_max: float = Field(
        2.5, gt=0, description="strongest acceleration of another road user [m/s²]"
    )
    other_length: float = Field(4.5, gt=0, description="default length of other vehicles [m]")
    other_width: float = Field(1.8, gt=0, description="width of other vehicles [m]")
    contact_margin: float = Field(
        0.3, ge=0, description="margin of the contact check past the point of no return [m]"
    )
    standstill_gap: float = Field(
        2.0, ge=0,
        description="bumper-to-bumper gap kept to a lead vehicle [m]: eq. 4's zone (no faster "
        "than the leader) begins this much before s_pred − s⁺, since Δ_safe alone vanishes as "
        "both stand still and a standing leader's estimate and the tracking error would close "
        "a zero gap (beyond the paper)",
    )  # fmt: skip
    speeding_tolerance: float = Field(
        1.1, ge=1, description="v/v_sl above which the rational-driver assumption is dropped"
    )


class RiskParams(_Frozen):
    """Risk model (paper eqs. 5-8) and perception assumptions of S_RA."""

    p_risk_max: float = Field(0.05, ge=0, le=1, description="maximum accepted residual risk")
    risk_tie: float = Field(
        0.02, ge=0, le=1, description="past the PNR, merges within this of the least p_risk "
        "count as equally risky; among them the one that clears the conflict zone first is "
        "taken (a crawl into the lane only prolongs it) [-]",
    )  # fmt: skip
    p_rel_min: float = Field(
        0.95,
        ge=0,
        le=1,
        description="below this p_rel the external list is dropped and L_ego alone is used",
    )
    p_rel_ego: float = Field(1.0, ge=0, le=1, description="reliability of the ego perception")
    sigma_virtual_0: float = Field(1.0, gt=0, description="σ of the virtual vehicle at t=0 [m]")
    sigma_virtual_rate: float = Field(0.5, ge=0, description="growth of its σ [m/s]")
    confirm_delay: float = Field(
        0.2, ge=0,
        description="time [s] a vehicle may already be in sight before its track is confirmed "
        "and listed; the virtual vehicle lies v_sl × (this + the list's age) inside the end of "
        "sight (0 and a fresh list: at the end of sight, as in the paper)",
    )  # fmt: skip
    sigma_accel: float = Field(
        0.2, ge=0, description="process noise [m/s²] when an object carries no prediction"
    )
    sigma_min: float = Field(
        0.1, gt=0,
        description="floor of any σ(t) [m]; also σ_floor of the σ rule: an object's p̃ is the "
        "largest normal mass any σ' in [σ_min, σ] gives, so more uncertainty never lowers it",
    )  # fmt: skip
    worst_case_length: float = Field(
        25.25, gt=0,
        description="length [m] of the worst-case occupant placed for an object whose length is "
        "corrupt (25.25 m: the longest road train allowed in the EU)",
    )  # fmt: skip
    ego_sensor_range: float = Field(80.0, gt=0, description="range of the ego sensors [m]")
    virtual_vehicle: bool = Field(
        True,
        description="a virtual vehicle at the end of sight (False only for the oracle baseline, "
        "which knows every vehicle)",
    )
    mode: Literal["probabilistic", "set_based"] = Field(
        "probabilistic",
        description="probabilistic: the risk model of eqs. 5-8 (paper); set_based: a merge is "
        "accepted only if no object's ±set_k·σ interval meets the safety interval anywhere on "
        "the passageway (p̃ ∈ {0, 1}, p_rel not blended: the formal-guarantee baseline; past the "
        "point of no return the least risky merge is still driven, as in the paper's mode)",
    )
    set_k: float = Field(3.0, gt=0, lt=8, description="set-based bound in σ [-]")


CUT_IN_OFFSET = 0.6  # [m] default cut_in_offset: twice the simulated sensors' position noise
CUT_IN_TIME = 3.0  # [s] default cut_in_time: about a lane change's duration


class EnvironmentParams(_Frozen):
    """How L_ego and L_ext are used in parallel (paper Sec. IV-A)."""

    max_object_age: float = Field(0.5, gt=0, description="older objects/messages are stale [s]")
    max_external_age: float = Field(
        2.0, gt=0,
        description="L_ext up to this age [s] stays in use after the last message (a lost or "
        "late one): its objects predicted to now, the virtual vehicle v_sl × age inside the "
        "infrastructure's end of sight; older, L_ego alone is used",
    )  # fmt: skip
    future_tolerance: float = Field(
        0.05, ge=0, description="timestamps further in the future are rejected [s]"
    )
    commit_hold: float = Field(
        4.0, ge=0,
        description="past the comfort point of no return, a merge decided with L_ext keeps the "
        "last usable L_ext (and its p_rel) for up to this long [s] if L_ext then becomes "
        "unusable (p_rel below p_rel_min or older than max_external_age); 0: off",
    )  # fmt: skip
    duplicate_gate: float = Field(
        2.0, ge=0, description="nearest-neighbour gate for redundant objects [m]"
    )
    heading_gate_deg: float = Field(
        60.0, gt=0, le=180, description="max heading difference to a lane's direction [deg]"
    )
    cut_in_offset: float = Field(
        CUT_IN_OFFSET, gt=0,
        description="a vehicle on another lane of the target lane's direction this far off its "
        "lane's centre toward the target lane is predicted to enter it [m] "
        "(cavplan.environment.cut_in)",
    )  # fmt: skip
    cut_in_time: float = Field(
        CUT_IN_TIME, ge=0,
        description="… or if its speed toward the target lane closes the gap within this [s]",
    )  # fmt: skip
    fusion: Literal["parallel", "t2t_ci"] = Field(
        "parallel",
        description="redundant pairs: keep the more trusted (paper) or fuse them by covariance "
        "intersection (baseline)",
    )


class CostParams(_Frozen):
    """Weights of the cost J of eq. 10 and of the OCP eq. 9."""

    w_t: float = Field(1.0, gt=0, description="time weight of the jerk cost (paper: 1)")
    w_tf: float = Field(0.1, ge=0, description="weight on the squared segment durations [1/s²]")
    w_risk: float = Field(1.0, ge=0, description="weight on p_risk (paper: 1)")


MAX_MERGE_POINTS = 2e7  # merge candidates × grid points of one cycle (≈ 160 MB an array)


class SamplingParams(_Frozen):
    """Sampling density of the behaviour options (Sec. III-C)."""

    T_pred: float = Field(10.0, gt=0, description="prediction / planning horizon [s]")
    dt: float = Field(0.1, gt=0, description="evaluation grid step [s]")
    merge_v_pnr: int = Field(4, ge=1, le=64, description="velocity samples at the PNR")
    merge_v_pga: int = Field(4, ge=1, le=64, description="velocity samples at the PGA")
    merge_times: int = Field(
        6, ge=1, le=512, description="uniform arrival-time samples per velocity pair"
    )
    merge_gap_offsets: tuple[float, ...] = Field(
        (-3.0, 2.0, 3.5),
        max_length=16,
        description="extra PGA arrival times relative to each road user's passing of the merge "
        "point [s] (negative: before it, positive: behind it)",
    )
    stop_times: int = Field(8, ge=1, le=256, description="final-time samples of the gentle stop")
    failsafe_times: int = Field(
        4, ge=1, le=256, description="final-time samples of the fail-safe stop"
    )
    curve_times: int = Field(10, ge=1, le=256, description="options around the guess in a curve")
    follow_times: int = Field(
        6, ge=1, le=256, description="t_f1 samples when following a lead vehicle"
    )
    follow_t2: int = Field(4, ge=1, le=64, description="t_f2 samples when following a lead vehicle")
    merge_context_margin: float = Field(
        1.5,
        ge=0,
        description="the merge context starts where s_PGA is reachable within T_pred minus this "
        "[s], so that its first candidates have slack to reach the PGA inside the horizon",
    )
    lane_keep_time: float = Field(
        4.0, gt=0, description="shortest t_f of the lane-keeping option [s]"
    )
    recovery_times: int = Field(
        8, ge=1, le=256, description="durations of the I = 1 back-up options outside the merge"
    )
    pnr_min_lead_time: float = Field(
        1.0, ge=0, description="a PNR reached sooner than this [s] is treated as passed"
    )
    min_segment_time: float = Field(0.3, gt=0, description="shortest segment Δt_f [s]")

    @model_validator(mode="after")
    def _grid(self) -> SamplingParams:
        if self.T_pred / self.dt > 10_000:
            raise ValueError("T_pred/dt gives more than 10,000 grid points")
        grid = self.T_pred / self.dt + 1
        merges = self.merge_v_pnr * self.merge_v_pga * (self.merge_times + 1)
        if merges * grid > MAX_MERGE_POINTS:
            raise ValueError(
                f"merge_v_pnr × merge_v_pga × merge_times on {grid:.0f} grid points is "
                f"{merges * grid:.3g} candidate points, more than {MAX_MERGE_POINTS:.0e} "
                "(memory: eight bytes each, in several arrays)"
            )
        return self


class PlannerConfig(_Frozen):
    """Everything the planner core needs besides the map and the objects."""

    vehicle: VehicleParams = VehicleParams()
    limits: LimitParams = LimitParams()
    safety: SafetyParams = SafetyParams()
    risk: RiskParams = RiskParams()
    environment: EnvironmentParams = EnvironmentParams()
    cost: CostParams = CostParams()
    sampling: SamplingParams = SamplingParams()
