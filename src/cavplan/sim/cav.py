"""The CAV's software in the closed loop: what runs on the vehicle, apart from the world.

:class:`CavStack` receives the L_ext messages the radio link delivers, tracks its own sensors'
detections into L_ego, estimates p_rel, plans at the planning ticks and tracks the plan
(:mod:`cavplan.control.tracking`) at every physics step. The simulator
(:func:`cavplan.sim.episode.run_episode`) calls :meth:`CavStack.step` once per physics step;
:class:`cavplan.services.vehicle_service.RemoteCav` makes the same call across a process boundary
(``cavplan simulate --link zenoh``).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from cavplan.environment.external import ExternalMessage, ExternalReceiver
from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.environment.reliability import ReliabilityEstimator
from cavplan.planning.interface import PlannerLike
from cavplan.planning.result import PlanResult
from cavplan.sim.scenario import Scenario
from cavplan.sim.sensing import EgoPerception

SELF_GATE = 2.5  # [m]: L_ext objects this close to where the CAV was are the CAV itself
TRAIL_S = 3.0  # [s] of the CAV's own past positions kept to recognise its echo in L_ext
MERGING = ("merge", "follow_to_pga")  # behaviours that cross the yield line to the PGA
CANDIDATE_STRIDE = 5  # grid points of a kept candidate: every 5th (0.5 s on the 0.1 s grid)


@dataclass(frozen=True)
class EgoDetections:
    """The ego sensors' detections at a planning tick: lane names, arc lengths s [m], speeds
    v [m/s] (:meth:`cavplan.sim.sensing.EgoPerception.sense`) — or, for the oracle baseline,
    ``objects``: L_ego itself, the ground truth (the tracker is bypassed; in-process only)."""

    lane: np.ndarray
    s: np.ndarray
    v: np.ndarray
    objects: tuple[ObjectState, ...] | None = None


@dataclass
class PlanInfo:
    """What one planning cycle at time t [s] and route position s [m] saw and decided (the
    episode's record, :data:`cavplan.sim.episode.PlanRecord`), with the positions of the
    objects it used, for the frames."""

    t: float
    s: float
    behavior: str
    feasible: bool
    p_risk: float
    t_pga: float | None
    total_ms: float
    use_external: bool
    plan_s: np.ndarray
    plan_v: np.ndarray
    context: str
    n_ego: int
    n_ext: int
    past_pnr: bool = False
    risk_relaxed: bool = False
    p_rel: float = 1.0
    ego_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2) [m]
    ext_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (M, 2) [m]
    evidence: object = None  # the reliability Evidence of the cycle, if estimated
    jerk_next: float = 0.0  # max |planned jerk| [m/s³] on the grid up to the next tick
    jerk_relaxed: bool = False  # no candidate within the comfort bound on jerk was valid
    held: bool = False  # planned with the last usable L_ext, held (EnvironmentParams.commit_hold)
    # Algorithm 1's candidates of the cycle (only with CavStack.keep_candidates): s [m] on
    # every CANDIDATE_STRIDE-th grid point (K, G'), their kinds and statuses (CandidateSet)
    candidates_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    candidates_kind: tuple[str, ...] = ()
    candidates_status: tuple[str, ...] = ()
    first_pass: bool = True  # chosen by Algorithm 1's first pass (PlanResult.first_pass)
    # objects with a corrupt field placed as worst-case occupants, and those without a usable
    # position (PlanResult.corrupt_objects, unplaced_objects)
    n_corrupt: int = 0
    n_unplaced: int = 0
    pass_name: str = "algorithm1"  # the pass that chose (PlanResult.pass_name)


@dataclass
class CavStack:
    """The vehicle side of an episode (module docstring)."""

    # a CAV given the L_ext envelopes as delivered verifies them itself (a vehicle process,
    # services.vehicle_service); this one is given the verified messages
    wants_raw: ClassVar[bool] = False
    scn: Scenario
    planner: PlannerLike
    tracker: object  # BaselineTracker | NmpcTracker
    perception: EgoPerception = field(init=False)
    receiver: ExternalReceiver = field(default_factory=ExternalReceiver)
    plan: object = None
    t_plan: float = 0.0
    keep_candidates: bool = False  # record Algorithm 1's candidates in PlanInfo (for logs)
    # called with (input, result) of every planning call, in order (a second plan under
    # commit_hold included): what explain and tests record, instead of patching the planner
    recorder: Callable[[PlanningInput, PlanResult], None] | None = None
    # the last usable L_ext: (its external objects, time stamp, p_rel), for commit_hold
    usable: tuple | None = None
    # last time [s] the ego's view contradicted L_ext (Evidence ghosts, missed, offset,
    # implausible): a list from near then may be wrong where the ego cannot see; not held
    t_suspect: float = -np.inf

    def __post_init__(self) -> None:
        self.perception = EgoPerception(self.planner.junction)
        self.reliability = ReliabilityEstimator(self.planner.junction, self.scn.reliability)
        # (t, x, y) of every step: an L_ext object is the CAV's echo if it lies where the CAV
        # was at the object's time stamp (the list may be a few lost messages old)
        self._trail: deque = deque(maxlen=int(TRAIL_S / self.scn.physics_dt) + 2)

    def _position_at(self, stamps: np.ndarray) -> np.ndarray:
        """(N, 2) positions [m] of the CAV at the times ``stamps`` [s] (clamped to the trail)."""
        tr = np.array(self._trail).reshape(-1, 3)
        return np.stack([np.interp(stamps, tr[:, 0], tr[:, 1]),
                         np.interp(stamps, tr[:, 0], tr[:, 2])], -1)  # fmt: skip

    def receive(self, messages: list[ExternalMessage]) -> None:
        self.receiver.accept(messages)

    def plan_cycle(self, t: float, x: np.ndarray, s_e: float, det: EgoDetections) -> PlanInfo:
        """One planning cycle at t [s] with the ego state x (x, y, ψ, v, δ, a) at route
        position s_e [m]."""
        scn = self.scn
        if det.objects is not None:
            ego_objs = det.objects
        else:
            ego_objs = self.perception.track(t, det.lane, det.s, det.v)
        ext_objs: tuple[ObjectState, ...] = ()
        ext_stamp = None
        latest = self.receiver.latest
        if latest is not None:
            ext_stamp = latest.stamp
            # an object is the CAV's echo only if it is finitely close (NaN ones stay)
            objs = latest.objects
            stamps = np.array([o.timestamp for o in objs], dtype=float)
            was = self._position_at(np.where(np.isfinite(stamps), stamps, t))
            ext_objs = tuple(
                o for o, w in zip(objs, was, strict=True)
                if not np.hypot(o.x - w[0], o.y - w[1]) <= SELF_GATE
            )  # fmt: skip
        evidence = None
        if scn.p_rel is not None:
            p_rel = scn.p_rel
        elif scn.external:
            p_rel = self.reliability.update(t, x[:2], ego_objs, ext_objs, ext_stamp)
            evidence = self.reliability.last
            if evidence.ghosts or evidence.missed or evidence.offset or evidence.implausible:
                self.t_suspect = t
        else:
            p_rel = 0.0
        inp = PlanningInput(
            EgoState(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[5]), t),
            ego_objs + ext_objs, p_rel, t, ext_stamp,
        )  # fmt: skip
        plan = self._plan(inp)
        tick = time.perf_counter()
        plan_ms = plan.timings_ms["total_ms"]
        plan, held = self._hold(plan, inp, ego_objs)
        total_ms = plan_ms + (time.perf_counter() - tick) * 1e3  # with a second plan, if any
        if held is not None:  # the plan used the held list
            ext_objs = tuple(o for o in held.objects if o.source == "external")
        cand_s, cand_kind, cand_status = np.zeros((0, 0)), (), ()
        # Algorithm 1's own pass, and its second chance (other options, within the bound)
        sets = [c for c in plan.candidates or () if c.bounded]
        if sets:
            cand_s = np.concatenate([c.trajectories.s[:, ::CANDIDATE_STRIDE] for c in sets])
            cand_kind = tuple(str(k) for c in sets for k in c.kind)
            cand_status = tuple(str(r) for c in sets for r in c.status)
        self.plan, self.t_plan = plan, t
        upto = self.planner.t <= 1.0 / scn.plan_rate + 1e-9  # both ends of the driven part
        jerk_next = float(np.max(np.abs(plan.j[upto]))) if upto.any() else 0.0
        return PlanInfo(
            t=t, s=float(s_e), behavior=plan.behavior, feasible=plan.feasible,
            p_risk=plan.p_risk, t_pga=plan.t_pga, total_ms=total_ms,
            use_external=plan.use_external, plan_s=plan.s.copy(), plan_v=plan.v.copy(),
            context=plan.context, n_ego=len(ego_objs), n_ext=len(ext_objs),
            past_pnr=plan.past_pnr, risk_relaxed=plan.risk_relaxed, p_rel=p_rel,
            ego_xy=np.array([[o.x, o.y] for o in ego_objs]).reshape(-1, 2),
            ext_xy=np.array([[o.x, o.y] for o in ext_objs]).reshape(-1, 2), evidence=evidence,
            jerk_next=jerk_next, jerk_relaxed=plan.jerk_relaxed, held=held is not None,
            candidates_s=cand_s, candidates_kind=cand_kind, candidates_status=cand_status,
            first_pass=plan.first_pass, n_corrupt=len(plan.corrupt_objects),
            n_unplaced=len(plan.unplaced_objects), pass_name=plan.pass_name,
        )  # fmt: skip

    def _plan(self, inp: PlanningInput) -> PlanResult:
        """One call of the planner, passed on to the recorder."""
        result = self.planner.plan(inp, keep_candidates=self.keep_candidates)
        if self.recorder is not None:
            self.recorder(inp, result)
        return result

    def _hold(self, plan, inp: PlanningInput, ego_objs: tuple):
        """Commitment under a loss of L_ext (``EnvironmentParams.commit_hold``). A cycle whose
        plan could not use L_ext (p_rel below p_rel_min, or the list too old), right after a
        merge planned with L_ext, past the comfort point of no return
        (:meth:`~cavplan.planning.planner.Planner.comfort_committed`), is planned again with
        the last usable L_ext (its objects, time stamp and p_rel, ``PlanningInput.held``)
        beside the current L_ego; that plan is kept if it still merges with it. Only a list
        lost by age is held (an MEC outage, lost or rejected messages): not one the ego's view
        contradicted (ghosts, missed, offset or implausible objects) from max_external_age
        before it was sent on, since it may then be wrong where the ego cannot see. Returns
        (plan, the held input or None)."""
        if plan.use_external:  # (inp is the cycle's own input, never a held one)
            ext = tuple(o for o in inp.objects if o.source == "external")
            self.usable = (ext, inp.external_timestamp, inp.p_rel)
            return plan, None
        prev, usable = self.plan, self.usable
        if usable is None or prev is None or not prev.use_external:
            return plan, None
        env = self.planner.config.environment
        if (env.commit_hold <= 0.0
                or prev.behavior not in MERGING
                or self.t_suspect >= usable[1] - env.max_external_age
                or inp.t_now - usable[1] > env.max_external_age + env.commit_hold
                or not self.planner.comfort_committed(inp)):  # fmt: skip
            return plan, None
        held = replace(inp, objects=ego_objs + usable[0], p_rel=usable[2],
                       external_timestamp=usable[1], held=True)  # fmt: skip
        again = self._plan(held)
        if again.use_external and again.behavior in MERGING:
            return again, held
        return plan, None

    def command(self, t: float, x: np.ndarray, s_e: float, d_e: float, dpsi_e: float):
        """(δ command [rad], a command [m/s²]) at t [s] (after a first plan)."""
        p = self.plan
        return self.tracker.command(t, x, s_e, d_e, dpsi_e, self.planner.t, p.s, p.v, p.a,
                                    self.t_plan)  # fmt: skip

    def step(self, t, x, s_e, d_e, dpsi_e, det: EgoDetections | None, messages):
        """One physics step: deliveries, a planning cycle if ``det`` is given, the command.
        Returns (δ, a, PlanInfo | None)."""
        self.receive(messages)
        self._trail.append((float(t), float(x[0]), float(x[1])))
        info = self.plan_cycle(t, x, s_e, det) if det is not None else None
        delta, a = self.command(t, x, s_e, d_e, dpsi_e)
        return float(delta), float(a), info

    @property
    def control_log(self) -> list:
        return list(getattr(self.tracker, "log", []))

    def stats(self) -> dict:
        return {"received": self.receiver.received, "out_of_order": self.receiver.out_of_order}
