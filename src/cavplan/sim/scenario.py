"""Scenarios of the closed-loop simulation: the paper's merging categories, parameterised.

A scenario places the CAV on the minor-road approach and main-road vehicles by the time
``t_merge`` [s] at which each would pass the merge point (x = 0) if it drove at its speed
unhindered: it starts ``v · t_merge`` [m] before the merge point (negative t_merge: already
past). Per seed, every t_merge is perturbed by N(0, ``jitter_t``²) [s], the CAV's initial speed
by N(0, ``jitter_ego_v``²) [m/s], and each driver's desired speed by the IDM factor f; the
sensor noise, detection draws and link latencies come from the same seed. Everything is
validated by pydantic, so a bad parameter is a one-line error.

On a junction whose priority road has more lanes in the target lane's direction, ``PARALLEL``
adds "beside" and "cut_in" (a vehicle on the lane next to the target lane, keeping its lane or
changing into the target lane; :func:`suite`).

Timing reference: on the empty main road the CAV, starting at s = 60 m with 8.33 m/s, passes the
merge point at about ``EGO_FREE_MERGE_TIME`` [s] (17.7 s) (measured with the default planner; the
categories are placed relative to it).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from cavplan.environment.reliability import ReliabilityParams
from cavplan.sim.minor_road import LeadVehicle
from cavplan.v2x.faults import LinkFault, MecFault
from cavplan.v2x.radio import LinkParams

EGO_FREE_MERGE_TIME = 17.7  # [s], see the module docstring

Category = Literal[
    "no_traffic", "before", "gap", "behind", "stop", "turn_off", "follow", "beside", "cut_in",
    "custom",
]  # fmt: skip
# a main-road lane: the target lane, the opposite one, or the k-th other lane of the target
# lane's direction (Junction.parallel_lanes, "parallel1" nearest the target lane)
MAIN_ROAD_LANE = r"^(target|opposite|parallel[1-9][0-9]*)$"
DEFAULT_CHANGE_TIME = 4.0  # [s] duration of a lane change into the target lane (sim.lane_change)


class MainRoadVehicle(BaseModel):
    """One main-road vehicle (SI units).

    On a parallel lane ("parallel1", …) it drives along that lane, timed by the time it would
    pass the merge point there (the ego route's merge point projected onto the lane); with
    ``change_x`` it changes into the target lane from that point on, over ``change_time``
    (:mod:`cavplan.sim.changing_vehicles`). ``turn_off_x`` and ``change_x`` exclude each other.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    lane: str = Field(
        "target", pattern=MAIN_ROAD_LANE,
        description="'target', 'opposite' or a parallel lane 'parallel1', 'parallel2', …",
    )  # fmt: skip
    t_merge: float = Field(description="time it would pass the merge point x = 0 [s]")
    v: float | None = Field(
        None, ge=0, description="initial and desired speed [m/s] (default v_sl · f)"
    )
    turn_off_x: float | None = Field(
        None,
        lt=0,
        description="where it turns right off the main road (target lane): distance [m] from "
        "the merge point along the road, negative upstream (x on the built-in junction)",
    )
    change_x: float | None = Field(
        None,
        description="a vehicle on a parallel lane: where it starts changing into the target "
        "lane, distance [m] from the merge point along the road, negative upstream",
    )
    change_time: float = Field(
        DEFAULT_CHANGE_TIME, gt=0, le=20, description="duration of the lane change [s]"
    )

    @model_validator(mode="after")
    def _check_change(self) -> MainRoadVehicle:
        if self.change_x is not None and not self.lane.startswith("parallel"):
            raise ValueError(f"change_x needs a vehicle on a parallel lane, not on '{self.lane}' "
                             "(it changes into the target lane)")  # fmt: skip
        if self.change_x is not None and self.turn_off_x is not None:
            raise ValueError("a vehicle either turns off (turn_off_x) or changes lanes (change_x)")
        return self


def check_lanes(scn: Scenario, lanes: Iterable[str]) -> None:
    """Raises ValueError (one line) if a main-road vehicle of ``scn`` is on a lane that is not
    among ``lanes`` (the junction's lane names, e.g. "target", "opposite", "parallel1")."""
    have = tuple(lanes)
    for i, v in enumerate(scn.vehicles):
        if v.lane not in have:
            raise ValueError(f"scenario '{scn.name}': vehicle {i} is on lane '{v.lane}', "
                             "which this junction does not have (its lanes: "
                             f"{', '.join(have)})")  # fmt: skip


class RecordedVehicle(BaseModel):
    """A recorded vehicle's states (SI units), replayed as they are with
    ``traffic="replay"`` (:mod:`cavplan.sim.replay`): state k at time ``t0 + k dt`` [s], its
    centre at (``x[k]``, ``y[k]``) [m] in the junction's frame, heading ``yaw[k]`` [rad], speed
    ``v[k]`` [m/s]; its box ``length`` × ``width`` [m]; ``lane`` the lane its first state lies
    on (the main road's "target" or "opposite", or "minor": the CAV's approach, the ego lane);
    ``id`` its name in the episode (e.g. the CommonRoad obstacle id)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    id: int
    lane: Literal["target", "opposite", "minor"] = "target"
    t0: float = Field(description="time of the first state [s]")
    dt: float = Field(gt=0, description="time between the states [s]")
    x: tuple[float, ...]
    y: tuple[float, ...]
    yaw: tuple[float, ...]
    v: tuple[float, ...]
    length: float = Field(4.5, gt=0, description="box length [m]")
    width: float = Field(1.8, gt=0, description="box width [m]")

    @model_validator(mode="after")
    def _check_states(self) -> RecordedVehicle:
        n = len(self.x)
        if n == 0 or any(len(getattr(self, k)) != n for k in ("y", "yaw", "v")):
            raise ValueError(f"recorded vehicle {self.id}: x, y, yaw and v need the same "
                             "number of states (at least one)")  # fmt: skip
        if min(self.v) < 0.0:
            raise ValueError(f"recorded vehicle {self.id}: a negative speed")
        return self


class Scenario(BaseModel):
    """A closed-loop episode definition (SI units).

    The clock must be consistent: 1/plan_rate and 1/infra_rate must be whole multiples of
    physics_dt (within 1e-6 relative) and 0 ≤ infra_phase < 1/infra_rate; all numbers finite.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    name: str
    category: Category = "custom"
    description: str = ""
    duration: float = Field(40.0, gt=0, le=600, description="simulated time limit [s]")
    ego_s0: float = Field(60.0, ge=0, le=110, description="CAV start on the approach [m]")
    ego_v0: float = Field(8.33, ge=0, le=12, description="CAV initial speed [m/s]")
    vehicles: tuple[MainRoadVehicle, ...] = ()
    lead: LeadVehicle | None = Field(None, description="a vehicle ahead on the minor road")
    jitter_t: float = Field(0.3, ge=0, description="std of each t_merge per seed [s]")
    jitter_ego_v: float = Field(0.2, ge=0, description="std of the CAV's initial speed [m/s]")
    p_rel: float | None = Field(
        None, ge=0, le=1,
        description="reliability of L_ext [-]: a fixed value, or None for the online estimate",
    )  # fmt: skip
    reliability: ReliabilityParams = ReliabilityParams()
    mec_fault: MecFault = Field("none", description="fault of the MEC (sim.faults)")
    link_fault: LinkFault = Field(
        "none", description="fault of the radio link or an attacker on it (sim.faults)"
    )
    fault_start: float = Field(0.0, ge=0, description="time the MEC / link fault starts [s]")
    fault_offset: float = Field(4.0, description="position offset of the 'offset' fault [m]")
    external: bool = Field(True, description="infrastructure sensors and MEC connected")
    link: LinkParams = LinkParams()
    link_security: bool = Field(
        False,
        description="in-process link: encode L_ext and seal it in signed envelopes that the "
        "vehicle verifies (always on over Zenoh)",
    )
    noise_factor: float = Field(
        1.0, ge=0, le=20,
        description="sensor noise of the ego's and the infrastructure's sensors, × nominal "
        "(the trackers and the MEC still assume the nominal noise)",
    )  # fmt: skip
    perception: Literal["sensors", "oracle"] = Field(
        "sensors",
        description="the ego's detections: its sensors (occlusion, noise), or the oracle's "
        "ground truth of every vehicle (the efficiency-limit baseline)",
    )
    physics_dt: float = Field(0.01, ge=0.001, le=0.05, description="physics step [s]")
    plan_rate: float = Field(10.0, ge=0.5, le=100, description="planner rate [Hz]")
    infra_rate: float = Field(10.0, ge=0.5, le=100, description="MEC publication rate [Hz]")
    infra_phase: float = Field(
        0.05, ge=0, description="infrastructure sampling offset after a planner tick [s]"
    )
    past_pga: float = Field(15.0, ge=0, description="episode ends this far past the PGA [m]")
    controller: Literal["nmpc", "baseline"] = Field(
        "nmpc", description="trajectory tracking: the lateral NMPC or the baseline follower"
    )
    control_rate: float = Field(20.0, ge=1, le=100, description="NMPC re-solve rate [Hz]")
    ego_d0: float = Field(0.0, ge=-1, le=1, description="CAV initial lateral offset [m]")
    ego_dpsi0: float = Field(0.0, ge=-0.3, le=0.3, description="CAV initial heading error [rad]")
    steer_lag: float = Field(0.1, gt=0, le=1, description="steering actuator time constant [s]")
    traffic: Literal["idm", "sumo", "replay"] = Field(
        "idm",
        description="who drives the main-road vehicles: cavplan's IDM lanes (sim.traffic), "
        "SUMO co-simulated through libsumo (sim.sumo_traffic; the 'sumo' extra), or nobody: "
        "the recorded vehicles replayed, non-reactive (sim.replay)",
    )
    recorded: tuple[RecordedVehicle, ...] = Field(
        (),
        description="the recorded vehicles (main road, CAV's approach) that traffic "
        "'replay' replays",
    )

    @model_validator(mode="after")
    def _check_clock(self) -> Scenario:
        for name in ("plan_rate", "infra_rate"):
            steps = 1.0 / (getattr(self, name) * self.physics_dt)
            if steps < 1.0 - 1e-9 or abs(steps - round(steps)) > 1e-6 * steps:
                raise ValueError(
                    f"1/{name} = {1.0 / getattr(self, name):.6g} s is not a whole number of "
                    f"physics steps of {self.physics_dt:g} s"
                )
        if self.infra_phase >= 1.0 / self.infra_rate:
            raise ValueError("infra_phase must be below the infrastructure period 1/infra_rate")
        if self.traffic == "replay" and self.lead is not None:
            raise ValueError("traffic 'replay' takes no vehicle ahead on the minor road (lead)")
        return self


def _v(t_merge: float, **kw) -> MainRoadVehicle:
    return MainRoadVehicle(t_merge=t_merge, **kw)


T0 = EGO_FREE_MERGE_TIME

BUILTIN: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            name="no_traffic",
            category="no_traffic",
            description="empty main road: the free merge, the reference for the other categories",
        ),
        Scenario(
            name="before",
            category="before",
            description="one vehicle from the left arrives well after the CAV: merge before it",
            vehicles=(_v(T0 + 7.0), _v(T0 - 4.0, lane="opposite")),
        ),
        Scenario(
            name="gap",
            category="gap",
            description="two vehicles from the left with a gap the CAV can merge into",
            vehicles=(_v(T0 - 1.5), _v(T0 + 8.0)),
        ),
        Scenario(
            name="behind",
            category="behind",
            description="a vehicle from the left arrives just before the CAV: merge behind it",
            vehicles=(_v(T0 + 0.5),),
        ),
        Scenario(
            name="stop",
            category="stop",
            description="a platoon from the left: stop at the yield line, merge after it",
            vehicles=tuple(_v(T0 - 1.0 + 2.2 * k) for k in range(4)),
        ),
        Scenario(
            name="follow",
            category="follow",
            description="a vehicle ahead of the CAV on the minor road yields to a car from the "
            "left, merges, and the CAV follows it",
            vehicles=(_v(T0 - 4.0),),
            lead=LeadVehicle(gap=30.0),
        ),
        Scenario(
            name="turn_off",
            category="turn_off",
            description="a vehicle from the left turns right off the main road before the merge "
            "point, so a gap opens",
            vehicles=(_v(T0 + 1.0, turn_off_x=-12.0), _v(T0 + 12.0)),
        ),
    )
}

# the scenarios of a junction with a multi-lane priority road (Junction.parallel_lanes), run
# besides BUILTIN there: a vehicle on the lane next to the target lane ("parallel1") timed like
# "behind"'s, which stays in its lane (the CAV merges as on an empty road) or changes into the
# target lane CUT_IN_X upstream of the merge point (the CAV merges behind it)
CUT_IN_X = -60.0  # [m] start of the cut-in: it ends 4 s (33–56 m at 30–50 km/h) later
PARALLEL: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            name="beside",
            category="beside",
            description="a vehicle on the lane next to the target lane passes the merge point "
            "as the CAV merges, staying in its lane: merge as on an empty road",
            vehicles=(_v(T0 + 0.5, lane="parallel1"),),
        ),
        Scenario(
            name="cut_in",
            category="cut_in",
            description="a vehicle on the lane next to the target lane changes into it 60 m "
            "before the merge point and arrives just before the CAV: merge behind it",
            vehicles=(_v(T0 + 0.5, lane="parallel1", change_x=CUT_IN_X),),
        ),
    )
}


def suite(parallel_lanes: int = 0) -> dict[str, Scenario]:
    """The scenarios run on a junction with ``parallel_lanes`` other lanes of the target lane's
    direction: BUILTIN, and PARALLEL as well if there is one."""
    return {**BUILTIN, **PARALLEL} if parallel_lanes > 0 else dict(BUILTIN)


def parse_scenario(text: str) -> Scenario:
    """``NAME`` or ``NAME:key=value,key=value`` (top-level scalar fields) → Scenario; NAME one
    of BUILTIN or PARALLEL (those need a junction with a parallel lane, :func:`check_lanes`).

    Raises ValueError with a one-line message for an unknown name or a bad parameter.
    """
    name, colon, rest = text.partition(":")
    known = suite(1)
    if name not in known:
        raise ValueError(f"unknown scenario '{name}'; known: {', '.join(known)}")
    base = known[name]
    if not rest:
        if colon:
            raise ValueError(f"scenario '{text}': no parameters after ':' (NAME or "
                             "NAME:key=value,...)")  # fmt: skip
        return base
    updates: dict[str, str] = {}
    for item in rest.split(","):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"scenario parameter '{item}' is not key=value")
        if key in ("vehicles", "link", "name", "lead", "recorded"):
            raise ValueError(f"scenario parameter '{key}' cannot be set on the command line")
        if key not in Scenario.model_fields:
            raise ValueError(f"unknown scenario parameter '{key}' for '{name}'")
        updates[key] = value.strip()
    if updates.get("traffic") == "replay":
        raise ValueError(f"scenario '{name}': traffic=replay needs recorded trajectories "
                         "(cavplan simulate --commonroad FILE --traffic replay)")  # fmt: skip
    data = base.model_dump()
    data.update(updates)
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        where = f"{loc}: " if loc else ""
        raise ValueError(f"scenario '{name}': {where}{err['msg']}") from None
