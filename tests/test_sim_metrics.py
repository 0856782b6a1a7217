"""Episode metrics against hand-computed cases (a synthetic recorded episode).

The CAV drives the straight approach (heading north along x = −6.65 m) offset sideways by a
known amount, with a known acceleration ramp, so every metric has a closed form:
d_Lane = 3.5/2 − W/2 − |offset|, jerk = the ramp slope, t_PGA = the crossing time of s_PGA.
"""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.metrics.episode import episode_metrics
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.episode import Episode, PlanRecord
from cavplan.sim.scenario import BUILTIN

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)


def _episode(offset: float, jerk: float, t_end: float = 10.0, dt: float = 0.01) -> Episode:
    t = np.arange(0.0, t_end + dt / 2, dt)
    a = jerk * t  # a ramp: the jerk is constant
    v = 2.0 + 0.5 * jerk * t**2
    s = 10.0 + 2.0 * t + jerk * t**3 / 6.0
    xy = J.ego_route.point_at(s)
    x = xy[:, 0] + offset  # heading north: +x is to the right, −offset to the left
    yaw = J.ego_route.heading_at(s)
    state = np.column_stack([x, xy[:, 1], yaw, v, np.zeros_like(t), a])
    plans = [
        PlanRecord(
            tk,
            float(sk),
            "lane_keep",
            True,
            0.0,
            None,
            1.0 + k,
            True,
            np.zeros(3),
            np.zeros(3),
            "lane_keeping",
            0,
            0,
        )  # fmt: skip
        for k, (tk, sk) in enumerate(zip(t[::10], s[::10], strict=True))
    ]
    return Episode(BUILTIN["no_traffic"], 7, t, state, s, -offset * np.ones_like(t), plans, [],
                   np.inf, None, False, None, "timeout")  # fmt: skip


@pytest.mark.parametrize("offset", [0.0, 0.2, -0.4])
def test_lane_margin_is_the_hand_offset(offset):
    m = episode_metrics(_episode(offset, 0.1), PLANNER)
    w = PLANNER.config.vehicle.width
    assert m["min_d_lane"] == pytest.approx(3.5 / 2 - w / 2 - abs(offset), abs=1e-6)


def test_jerk_acceleration_and_timing_by_hand():
    ep = _episode(0.0, 0.3)
    m = episode_metrics(ep, PLANNER)
    assert m["max_abs_jerk"] == pytest.approx(0.3, abs=1e-9)
    assert m["p95_abs_jerk"] == pytest.approx(0.3, abs=1e-9)
    assert m["max_abs_a"] == pytest.approx(0.3 * 10.0, abs=1e-9)
    assert m["max_lat_acc"] == 0.0  # δ = 0 throughout
    # plan times 1, 2, …, 101 ms: percentiles by hand
    assert m["plan_p50_ms"] == pytest.approx(51.0)
    assert m["plan_p99_ms"] == pytest.approx(np.percentile(np.arange(1, 102), 99))
    # s(t) = 10 + 2t + 0.05 t³ never reaches s_PGA = 167.7 m within 10 s (s(10) = 80)
    assert m["t_pga"] is None and m["t_merge"] is None
    assert m["outcome"] == "timeout" and m["collision"] is False
    assert m["min_gap"] is None and m["min_ttc"] is None
    assert m["stop_time"] == 0.0 and m["p_risk_decision"] is None


def test_arrival_time_is_the_first_crossing():
    ep = _episode(0.0, 2.0, t_end=10.0)
    # s(t) = 10 + 2t + t³/3: solve s(t) = s_PGA for the hand value
    roots = np.roots([1.0 / 3.0, 0.0, 2.0, 10.0 - J.s_pga])
    t_true = float(np.real(roots[np.isreal(roots)][0]))
    m = episode_metrics(ep, PLANNER)
    assert m["t_pga"] == pytest.approx(t_true, abs=0.011)  # one physics step


def test_standstill_at_the_line_and_the_stopping_instant():
    """Braking at 1 m/s² from 2 m/s to rest exactly at the yield-line reference, then 4 s at
    rest: stop_time = 4 s (± one step) by hand, and the jump of a to 0 at the instant of
    stopping (the brakes hold) is not counted as jerk — the rolling jerk is 0."""
    dt = 0.01
    t = np.arange(0.0, 6.0 + dt / 2, dt)
    t_stop = 2.0
    s_end = PLANNER.s_stop_ref
    tau = np.minimum(t, t_stop)
    s = s_end - 2.0 + 2.0 * tau - 0.5 * tau**2  # reaches s_end at t_stop
    v = np.maximum(2.0 - t, 0.0)
    a = np.where(t < t_stop, -1.0, 0.0)
    xy = J.ego_route.point_at(s)
    yaw = J.ego_route.heading_at(s)
    state = np.column_stack([xy[:, 0], xy[:, 1], yaw, v, np.zeros_like(t), a])
    ep = Episode(BUILTIN["stop"], 1, t, state, s, np.zeros_like(t), [], [], 3.0, None, False,
                 None, "timeout")  # fmt: skip
    m = episode_metrics(ep, PLANNER)
    assert m["stop_time"] == pytest.approx(4.0, abs=0.06)  # v < 0.05 from t = 1.95 s on
    assert m["max_abs_jerk"] == pytest.approx(0.0, abs=1e-9)
    assert m["max_abs_a"] == 1.0
    assert m["min_gap"] == 3.0
