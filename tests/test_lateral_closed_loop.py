"""The lateral NMPC in the closed loop: robustness to initial offsets and actuator lag."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import parse_scenario


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(load_builtin("occluded_yield_junction"), PlannerConfig())


@pytest.mark.parametrize(
    "spec",
    [
        "no_traffic:ego_d0=0.3,ego_dpsi0=0.0873",
        "no_traffic:ego_d0=-0.3,ego_dpsi0=-0.0873",
        "no_traffic:ego_d0=0.3,ego_dpsi0=-0.0873",
        "no_traffic:ego_d0=-0.3,ego_dpsi0=0.0873,steer_lag=0.2",
        "gap:steer_lag=0.2",
    ],
)
def test_recovers_from_offsets_and_lag(planner, spec):
    """Starting 0.3 m off the centre line with 5° heading error (and/or a steering actuator
    twice as slow as the controller assumes), the CAV stays on its lane, returns to the
    centre line within 5 s and merges; |a⊥| stays within 1.45 m/s² + 0.05."""
    ep = run_episode(parse_scenario(spec), 0, planner, record_frames=False)
    m = episode_metrics(ep, planner)
    assert m["outcome"] == "merged"
    assert m["min_d_lane"] > 0.1, m
    assert m["max_lat_acc"] <= 1.45 + 0.05
    later = (ep.t > 5.0) & (ep.s < 115.0)  # before the S-curve, after the transient
    assert np.max(np.abs(ep.d[later])) < 0.05
    assert m["nmpc_fallbacks"] <= 0.02 * len(ep.control)


def test_baseline_controller_stays_selectable(planner):
    ep = run_episode(parse_scenario("no_traffic:controller=baseline"), 0, planner,
                     record_frames=False)  # fmt: skip
    m = episode_metrics(ep, planner)
    assert m["outcome"] == "merged" and m["controller"] == "baseline"
    assert ep.control == [] and m["nmpc_p50_ms"] is None


def test_nmpc_tracks_the_plan_closer_than_the_baseline_in_the_s_curve(planner):
    """Both controllers on the same free merge: the NMPC's lateral error in the S-curve is at
    most the baseline's (it previews the curvature over 3 s)."""
    err = {}
    for ctrl in ("nmpc", "baseline"):
        ep = run_episode(parse_scenario(f"no_traffic:controller={ctrl}"), 0, planner,
                         record_frames=False)  # fmt: skip
        curve = (ep.s > 118.0) & (ep.s < 158.0)
        err[ctrl] = float(np.max(np.abs(ep.d[curve])))
    assert err["nmpc"] <= err["baseline"], err
