"""`cavplan bench peers`: candidate throughput of cavplan's kernels against Frenet planners.

One sampling problem for every side, in the Frenet frame of a straight reference path: K
candidates, each a longitudinal polynomial from x0_lon = (s, v, a) to (v_f, a_f = 0) at t_f
(free end position: the minimum-jerk solution is a quartic) and a lateral quintic from x0_lat =
(d, ḋ, d̈) to (d_f, 0, 0) at t_f; t_f ∈ END_TIMES [s], v_f and d_f uniform in V_END [m/s] and
D_END [m] (seeded). Every candidate is evaluated on the grid 0, dt, …, horizon; after t_f it
holds v_f and d_f. Checks on the whole grid: |a| ≤ a_max and v ≥ 0 (both sides), v ≤ v_max
(cavplan; not binding here, frenetix 0.4.0 has no such check: `CheckVelocityConstraint` is a
no-op). Costs: the closed-form squared-jerk integrals of both polynomials.

- cavplan: `evaluate_batch` (w_t = 1, the minimum-jerk OCP) on a longitudinal batch with the
  targets (s_f, v_f, 0), s_f the end position of the free-end quartic (the fixed-end quintic to
  it *is* that quartic), fused with `kernel.check_grid`'s checks; and on a lateral batch with the
  targets (d_f, 0, 0), unchecked. Single thread (numba).
- frenetix: `TrajectoryHandler.generate_trajectories` (its C++ batch path: one quartic and one
  quintic per row of the sampling matrix) and `evaluate_all_current_functions`: `FillCoordinates`
  (s, d on the grid and the Cartesian projection: θ, κ, v, a, x, y; rejects ṡ < 0),
  `CheckAccelerationConstraint` on the Cartesian acceleration (switching velocity off), and the
  longitudinal and lateral jerk costs, for every candidate. Single thread; the taskflow variant
  (`..._concurrent`) is reported too. frenetix 0.4.0's FillCoordinates reports s̈ and d̈ at half
  their value (its polynomials' own `__call__(t, 2)` is right): the factor is measured on one
  sample (`frenetix_sddot_scale`) and the bound scaled by it. On a straight path with d ≡ 0 its
  Cartesian v, a are then ṡ, s̈, so both sides reject the same candidates; with d ≠ 0 a few
  differ (`disagree`).
- CommonRoad reactive planner: its Python sampling objects (`QuarticTrajectory`,
  `QuinticTrajectory`, `TrajectorySample`, coefficient caches cleared) and its kinematic check
  `ReactivePlanner._check_kinematics` (private; called on a planner holding only what it reads),
  on the first RP_MAX_CANDIDATES candidates.

Timing: warm-up, then `repeats` runs (each long enough to time: ≥ MIN_RUN_S, several calls if
needed), median wall time; candidates/s = K / median; ratio = cavplan's candidates/s / the peer's.
"""

from __future__ import annotations

import math
import os
import statistics
import time
import types
from dataclasses import dataclass
from importlib import metadata

import numpy as np

from cavplan.longitudinal.candidates import TargetBatch, evaluate_batch, time_grid
from cavplan.studies.metadata import machine

END_TIMES = (3.0, 3.5, 4.0, 4.5, 5.0)  # t_f [s]
HORIZON = 5.0  # [s]
DT = 0.1  # [s]
X0_LON = (20.0, 10.0, 0.5)  # s [m], v [m/s], a [m/s²]
X0_LAT = (0.3, 0.0, 0.0)  # d [m], ḋ [m/s], d̈ [m/s²]
V_END = (0.0, 20.0)  # sampled end speeds [m/s]
D_END = (-2.0, 2.0)  # sampled end offsets [m]
A_MAX = 3.0  # |a| bound [m/s²]
V_MAX = 30.0  # cavplan's speed limit [m/s]
REF_LENGTH = 400.0  # straight reference path along x [m]
NO_SWITCH = 1e6  # frenetix/RP switching velocity [m/s]: a_max at every speed
RP_MAX_CANDIDATES = 2000
MIN_RUN_S = 0.02
TARGET_RATIO = 1.5


@dataclass(frozen=True)
class PeerProblem:
    """K candidates: end times t_end [s], end speeds v_end [m/s], end offsets d_end [m] (K,)."""

    t_end: np.ndarray
    v_end: np.ndarray
    d_end: np.ndarray
    x0_lon: np.ndarray
    x0_lat: np.ndarray
    horizon: float = HORIZON
    dt: float = DT
    a_max: float = A_MAX
    v_max: float = V_MAX

    @property
    def size(self) -> int:
        return int(self.t_end.size)

    @property
    def grid(self) -> np.ndarray:
        return time_grid(self.horizon, self.dt)

    @property
    def s_end(self) -> np.ndarray:
        return quartic_end_position(self.x0_lon, self.v_end, self.t_end)

    def lon_batch(self) -> TargetBatch:
        """Targets (s_f, v_f, 0) at t_f, one segment each."""
        st = np.stack([self.s_end, self.v_end, np.zeros(self.size)], axis=-1)
        return TargetBatch(st[:, None, :], self.t_end[:, None].copy())

    def lat_batch(self) -> TargetBatch:
        """Targets (d_f, 0, 0) at t_f (d plays the role of s)."""
        z = np.zeros(self.size)
        st = np.stack([self.d_end, z, z], axis=-1)
        return TargetBatch(st[:, None, :], self.t_end[:, None].copy())

    def sampling_matrix(self) -> np.ndarray:
        """frenetix rows: t0, t1, s0, ṡ0, s̈0, ṡ1, s̈1, d0, ḋ0, d̈0, d1, ḋ1, d̈1 (K, 13)."""
        m = np.zeros((self.size, 13))
        m[:, 1] = self.t_end
        m[:, 2:5] = self.x0_lon
        m[:, 5] = self.v_end
        m[:, 7:10] = self.x0_lat
        m[:, 10] = self.d_end
        return m

    def subset(self, n: int) -> PeerProblem:
        return PeerProblem(self.t_end[:n], self.v_end[:n], self.d_end[:n], self.x0_lon,
                           self.x0_lat, self.horizon, self.dt, self.a_max, self.v_max)  # fmt: skip


def quartic_end_position(x0: np.ndarray, v_end: np.ndarray, t_end: np.ndarray) -> np.ndarray:
    """s(t_f) [m] of the quartic from x0 = (s, v, a) to v(t_f) = v_end, a(t_f) = 0."""
    s0, v0, a0 = (float(x) for x in x0)
    dv = v_end - v0 - a0 * t_end
    da = -a0
    return s0 + v0 * t_end + 0.5 * a0 * t_end**2 + t_end * (0.5 * dv - da * t_end / 12.0)


def build_problem(n: int, seed: int = 0, d_range: float | None = None) -> PeerProblem:
    """n candidates sampled with `seed`; d_range [m] overrides D_END (0: no lateral motion)."""
    rng = np.random.default_rng(seed)
    d_lo, d_hi = D_END if d_range is None else (-d_range, d_range)
    for tf in END_TIMES:  # frenetix evaluates 1 + int(t_f/dt) samples: t_f must land on the grid
        if int(1 + tf / DT) != round(tf / DT) + 1:
            raise ValueError(f"end time {tf} s is not a whole number of {DT} s steps")
    t_end = rng.choice(np.asarray(END_TIMES), n)
    v_end = rng.uniform(*V_END, n)
    d_end = rng.uniform(d_lo, d_hi, n)
    x0_lat = np.asarray(X0_LAT, dtype=float) if d_range != 0.0 else np.zeros(3)
    return PeerProblem(t_end, v_end, d_end, np.asarray(X0_LON, dtype=float), x0_lat)


def cavplan_check_args(problem: PeerProblem) -> tuple:
    """`check_grid` arguments: |a| ≤ a_max, v ≥ 0, v ≤ v_max; no stop line, no lead vehicle."""
    lims = np.array([-problem.a_max, problem.a_max, 0.0, 0.0, 0.0, 1.0, 0.0])
    stop = np.array([np.nan, np.nan, 0.0, problem.a_max])
    g = problem.grid.size
    return (lims, np.array([0.0]), np.array([problem.v_max]), stop, np.zeros((0, g)),
            np.zeros((0, g)), np.zeros(0), np.zeros(3))  # fmt: skip


def run_cavplan(problem: PeerProblem, lon: TargetBatch, lat: TargetBatch, check: tuple):
    """Longitudinal trajectories, lateral trajectories and the feasible mask (K,)."""
    t = problem.grid
    traj_lon, checked = evaluate_batch(problem.x0_lon, lon, t, 1.0, check=check)
    traj_lat = evaluate_batch(problem.x0_lat, lat, t, 1.0)
    return traj_lon, traj_lat, checked[0] == 0


def _time(fn, repeats: int) -> float:
    """Median wall time [s] of one call: warm-up, then repeats runs of ≥ MIN_RUN_S each."""
    fn()
    t0 = time.perf_counter()
    fn()
    inner = max(1, math.ceil(MIN_RUN_S / max(time.perf_counter() - t0, 1e-9)))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        runs.append((time.perf_counter() - t0) / inner)
    return statistics.median(runs)


def _entry(n: int, median_s: float, feasible: int, **extra) -> dict:
    return {"available": True, "candidates": n, "median_s": median_s,
            "candidates_per_s": n / median_s, "feasible": feasible, **extra}  # fmt: skip


def _unavailable(reason: str, version: str | None = None) -> dict:
    return {"available": False, "version": version, "reason": reason, "candidates": 0,
            "median_s": None, "candidates_per_s": None}  # fmt: skip


def _reason(exc: Exception) -> str:
    hint = " (pip install 'cavplan[peers]')" if isinstance(exc, ImportError) else ""
    return f"{type(exc).__name__}: {exc}{hint}"


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def cavplan_peer(problem: PeerProblem, repeats: int) -> tuple[dict, np.ndarray]:
    """cavplan's entry and its feasible mask (K,)."""
    lon, lat, check = problem.lon_batch(), problem.lat_batch(), cavplan_check_args(problem)
    median = _time(lambda: run_cavplan(problem, lon, lat, check), repeats)
    ok = run_cavplan(problem, lon, lat, check)[2]
    entry = _entry(problem.size, median, int(ok.sum()), version=_version("cavplan"), reason="",
                   path="evaluate_batch (numba): lon fused with check_grid, lat")  # fmt: skip
    return entry, ok


def _reference_path() -> np.ndarray:
    x = np.linspace(0.0, REF_LENGTH, int(REF_LENGTH / 0.5) + 1)
    return np.stack([x, np.zeros_like(x)], axis=1)


def _frenetix_base(dt: float, horizon: float):
    import frenetix
    from frenetix import trajectory_functions as tfn

    cosy = frenetix.CoordinateSystemWrapper(_reference_path())
    h = frenetix.TrajectoryHandler(dt)
    h.add_function(tfn.FillCoordinates(False, 0.0, cosy, horizon))
    return h, tfn


def frenetix_sddot_scale(dt: float = DT, horizon: float = HORIZON) -> float:
    """s̈ that frenetix's FillCoordinates reports / the true s̈ (0.5 in 0.4.0), from one sample."""
    h, _ = _frenetix_base(dt, horizon)
    h.generate_trajectories(np.array([[0.0, 2.0, 20.0, 10.0, 1.0, 12.0] + [0.0] * 7]), False)
    h.evaluate_all_current_functions(True)
    (tr,) = list(h.get_sorted_trajectories())
    scale = float(np.asarray(tr.curvilinear.s_ddot)[0])
    if not 0.1 < scale < 10.0:
        raise RuntimeError(f"frenetix reports s̈(0) = {scale} for a true 1 m/s²")
    return scale


def frenetix_handler(problem: PeerProblem, sddot_scale: float | None = None):
    """A TrajectoryHandler with FillCoordinates, the acceleration check and the jerk costs.

    The bound is a_max · sddot_scale so that it rejects what |s̈| ≤ a_max rejects.
    """
    scale = (
        frenetix_sddot_scale(problem.dt, problem.horizon) if sddot_scale is None else sddot_scale
    )
    h, tfn = _frenetix_base(problem.dt, problem.horizon)
    bound = problem.a_max * scale
    acc = tfn.feasability_functions.CheckAccelerationConstraint(NO_SWITCH, bound, True)
    h.add_feasability_function(acc)
    h.add_cost_function(tfn.cost_functions.CalculateLongitudinalJerkCost("lon_jerk", 1.0))
    h.add_cost_function(tfn.cost_functions.CalculateLateralJerkCost("lat_jerk", 1.0))
    return h


def run_frenetix(handler, matrix: np.ndarray, concurrent: bool = False) -> None:
    handler.reset_Trajectories()
    handler.generate_trajectories(matrix, False)
    if concurrent:
        handler.evaluate_all_current_functions_concurrent(True)
    else:
        handler.evaluate_all_current_functions(True)


def frenetix_feasible(handler, n: int) -> np.ndarray:
    """Feasible mask (n,) of the handler's trajectories, in sampling-matrix order."""
    ok = np.zeros(n, dtype=bool)
    for tr in list(handler.get_sorted_trajectories()):
        ok[tr.uniqueId] = tr.feasible
    return ok


def frenetix_samples(problem: PeerProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """frenetix's feasible mask (K,) and s, d on the grid (K, G; NaN where it gave up)."""
    h = frenetix_handler(problem)
    run_frenetix(h, problem.sampling_matrix())
    g = problem.grid.size
    s = np.full((problem.size, g), np.nan)
    d = np.full((problem.size, g), np.nan)
    for tr in list(h.get_sorted_trajectories()):
        c = tr.curvilinear
        if tr.valid and len(c.s) == g:
            s[tr.uniqueId], d[tr.uniqueId] = c.s, c.d
    return frenetix_feasible(h, problem.size), s, d


def frenetix_peers(problem: PeerProblem, repeats: int, reference: np.ndarray) -> dict[str, dict]:
    """frenetix single-thread and concurrent, or both unavailable with the reason; `reference`
    is cavplan's feasible mask (the entries count the candidates judged otherwise)."""
    version = _version("frenetix")
    try:
        scale = frenetix_sddot_scale(problem.dt, problem.horizon)
        h = frenetix_handler(problem, scale)
    except Exception as exc:  # not installed, or an API that differs from 0.4.0
        reason = _reason(exc)
        return {"frenetix": _unavailable(reason, version),
                "frenetix_concurrent": _unavailable(reason, version)}  # fmt: skip
    m = problem.sampling_matrix()
    out = {}
    for name, conc in (("frenetix", False), ("frenetix_concurrent", True)):
        median = _time(lambda conc=conc: run_frenetix(h, m, conc), repeats)
        run_frenetix(h, m, conc)
        ok = frenetix_feasible(h, problem.size)
        path = "TrajectoryHandler.generate_trajectories + evaluate_all_current_functions"
        extra = {"threads": os.cpu_count()} if conc else {}
        out[name] = _entry(problem.size, median, int(ok.sum()), version=version, reason="",
                           path=path + ("_concurrent" if conc else ""), sddot_scale=scale,
                           disagree=int((ok != reference).sum()), **extra)  # fmt: skip
    return out


def _rp_planner(problem: PeerProblem):
    """A ReactivePlanner holding only what `_check_kinematics` reads (no scenario needed)."""
    from commonroad_clcs.config import CLCSParams
    from commonroad_rp.reactive_planner import ReactivePlanner
    from commonroad_rp.utility.utils_coordinate_system import CoordinateSystem

    ns = types.SimpleNamespace
    p = ReactivePlanner.__new__(ReactivePlanner)
    p.dt, p.N = problem.dt, int(round(problem.horizon / problem.dt))
    p._co = CoordinateSystem(_reference_path(), preprocess_reference=False,
                             clcs_params=CLCSParams())  # fmt: skip
    p._draw_traj_set, p._low_vel_mode = False, False
    p.x_0 = ns(orientation=0.0)
    p.config = ns(debug=ns(multiproc=False),
                  planning=ns(constraints_to_check=["velocity", "acceleration"]))  # fmt: skip
    p.vehicle_params = ns(a_max=problem.a_max, v_switch=NO_SWITCH, delta_max=1.0,
                          wheelbase=2.5, v_delta_max=1.0)  # fmt: skip
    return p


def run_reactive_planner(planner, problem: PeerProblem) -> np.ndarray:
    """Sampling objects (caches cleared) and the kinematic check; the feasible mask (K,)."""
    from commonroad_rp.polynomial_trajectory import QuarticTrajectory, QuinticTrajectory
    from commonroad_rp.trajectories import TrajectorySample

    for fn in (QuarticTrajectory._calc_coeffs_static_, QuinticTrajectory._calc_coeffs_static):
        getattr(fn, "cache_clear", lambda: None)()
    planner._infeasible_reason_dict = {"velocity": 0, "acceleration": 0}
    trajs = []
    for tf, vf, df in zip(problem.t_end, problem.v_end, problem.d_end, strict=True):
        lon = QuarticTrajectory(tau_0=0, delta_tau=tf, x_0=problem.x0_lon, x_d=np.array([vf, 0.0]))
        lat = QuinticTrajectory(tau_0=0, delta_tau=tf, x_0=problem.x0_lat,
                                x_d=np.array([df, 0.0, 0.0]))  # fmt: skip
        trajs.append(TrajectorySample(problem.horizon, problem.dt, lon, lat))
    feasible, _ = planner._check_kinematics(trajs)
    index = {id(tr): k for k, tr in enumerate(trajs)}
    ok = np.zeros(len(trajs), dtype=bool)
    ok[[index[id(tr)] for tr in feasible]] = True
    return ok


def reactive_planner_peer(problem: PeerProblem, repeats: int, reference: np.ndarray) -> dict:
    version = _version("commonroad-reactive-planner")
    try:
        planner = _rp_planner(problem)
        sub = problem.subset(min(problem.size, RP_MAX_CANDIDATES))
        ok = run_reactive_planner(planner, sub)
    except Exception as exc:
        return _unavailable(_reason(exc), version)
    median = _time(lambda: run_reactive_planner(planner, sub), min(repeats, 3))
    return _entry(sub.size, median, int(ok.sum()), version=version, reason="",
                  commonroad_io=_version("commonroad-io"),
                  disagree=int((ok != reference[: sub.size]).sum()),
                  path="Python sampling objects + ReactivePlanner._check_kinematics")  # fmt: skip


def describe() -> dict:
    return {
        "frame": "Frenet, straight reference path along x",
        "longitudinal": f"x0 = {X0_LON} (s m, v m/s, a m/s²) to (v_f, a_f = 0) at t_f: quartic "
        "(frenetix, RP) = cavplan's minimum-jerk quintic to (s_f of that quartic, v_f, 0)",
        "lateral": f"quintic from {X0_LAT} (d m, ḋ m/s, d̈ m/s²) to (d_f, 0, 0) at t_f",
        "end_times_s": list(END_TIMES), "v_end_m_s": list(V_END), "d_end_m": list(D_END),
        "horizon_s": HORIZON, "dt_s": DT, "grid_points": time_grid(HORIZON, DT).size,
        "checks": f"|a| <= {A_MAX} m/s² and v >= 0 on the whole grid (all); v <= {V_MAX} m/s "
        "(cavplan only; not binding). frenetix/RP check the Cartesian a (with d), cavplan s̈",
        "costs": "closed-form squared-jerk integrals, lon and lat, every candidate",
        "cavplan": "evaluate_batch, numba, 1 thread: lon fused with check_grid + lat unchecked",
        "frenetix": "C++ batch: generate_trajectories + evaluate_all_current_functions "
        "(FillCoordinates incl. Cartesian projection, acceleration check, jerk costs)",
        "commonroad_rp": "Python: sampling objects + _check_kinematics (lazy: Cartesian part only "
        f"for longitudinally feasible), first {RP_MAX_CANDIDATES} candidates at most",
    }  # fmt: skip


def run(counts=(1000, 10000), repeats: int = 7, seed: int = 0, progress=None) -> dict:
    """The benchmark for each candidate count: entries per side, ratios, feasibility agreement."""
    cases = []
    for n in counts:
        problem = build_problem(n, seed)
        entry, ok = cavplan_peer(problem, repeats)
        case = {"candidates": n, "cavplan": entry}
        if progress:
            progress()
        case.update(frenetix_peers(problem, repeats, ok))
        if progress:
            progress()
        case["commonroad_rp"] = reactive_planner_peer(problem, repeats, ok)
        if progress:
            progress()
        rate = case["cavplan"]["candidates_per_s"]
        case["ratios"] = {
            k: rate / case[k]["candidates_per_s"] if case[k]["available"] else None
            for k in ("frenetix", "frenetix_concurrent", "commonroad_rp")
        }
        cases.append(case)
    head = cases[-1]["ratios"]["frenetix"] if cases else None
    return {
        "machine": machine(), "problem": describe(), "repeats": repeats, "seed": seed,
        "cases": cases, "ratio": head, "target_ratio": TARGET_RATIO,
        "meets_target": None if head is None else head >= TARGET_RATIO,
    }  # fmt: skip
