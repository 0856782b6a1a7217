"""Situation contexts (paper Sec. III): pre-computation along the route and the online update."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.config import PlannerConfig
from cavplan.context.situation import (
    min_time_to_reach,
    precompute_contexts,
    select_context,
)
from cavplan.context.update import shift_template
from cavplan.longitudinal.candidates import TargetBatch, evaluate_batch
from cavplan.road import load_builtin

CFG = PlannerConfig()
J = load_builtin("occluded_yield_junction")
CONTEXTS = precompute_contexts(J, CFG)


def test_contexts_cover_the_route_without_gaps():
    """The contexts tile [0, route end): each starts where the previous one ends."""
    assert CONTEXTS[0].s_start == 0.0
    for a, b in zip(CONTEXTS, CONTEXTS[1:], strict=False):
        assert a.s_end == pytest.approx(b.s_start)
        assert a.s_start < a.s_end
    assert CONTEXTS[-1].s_end >= J.ego_route.length
    kinds = [c.kind for c in CONTEXTS]
    assert kinds == ["lane_keeping", "curve", "merge", "lane_keeping"]


def test_merge_context_ends_at_rule_change_and_starts_where_it_is_reachable():
    """The merge context ends at s_PGA; its start is the first position from which s_PGA is
    reachable within T_pred minus the margin — checked by brute-force time integration of the
    fastest admissible speed profile (forward simulation at the a_max / v_max limits)."""
    merge = next(c for c in CONTEXTS if c.kind == "merge")
    assert merge.s_end == pytest.approx(J.s_pga)
    assert merge.constraints.s_stop == pytest.approx(J.s_stop)
    horizon = CFG.sampling.T_pred - CFG.sampling.merge_context_margin
    v_max = merge.constraints.v_max

    def brute(s0: float) -> float:
        # time-stepped: accelerate with a_max up to v_max(s), brake in time for the next limit
        dt, s, t = 1e-3, s0, 0.0
        v = float(v_max(np.array([s0]))[0])
        grid = np.arange(s0, J.s_pga + 1.0, 0.05)
        vm = v_max(grid)
        vb = vm.copy()  # braking envelope
        for i in range(grid.size - 2, -1, -1):
            vb[i] = min(vb[i], np.sqrt(vb[i + 1] ** 2 + 2 * 4.0 * 0.05))
        while s < J.s_pga:
            lim = np.interp(s, grid, vb)
            v = min(v + CFG.limits.a_max * dt, lim)
            s += v * dt
            t += dt
        return t

    assert brute(merge.s_start) == pytest.approx(horizon, abs=0.05)
    assert brute(merge.s_start - 1.0) > horizon
    assert min_time_to_reach(
        merge.s_start, J.s_pga, v_max, CFG.limits.a_max, CFG.limits.a_min
    ) == pytest.approx(horizon, abs=0.05)


def test_speed_limit_profile_of_the_contexts():
    """S_C's v_max is v_sl on the straights and the 12.5 m-radius speed (4.26 m/s) in the S-curve
    (eq. 2 with the constant-speed-in-curves heuristic)."""
    vm = CONTEXTS[0].constraints.v_max
    assert vm(np.array([50.0]))[0] == pytest.approx(J.v_sl)
    assert vm(np.array([J.s_stop]))[0] == pytest.approx(np.sqrt(1.45 * 12.5), abs=0.01)
    assert vm(np.array([J.s_pga + 5]))[0] == pytest.approx(J.v_sl)


def test_select_context_by_projection():
    """SelectContext returns the context with s_j ≤ s < s_j+1."""
    for s in [0.0, 10.0, 100.0, 140.0, J.s_pga - 0.01, J.s_pga, 250.0]:
        c = select_context(CONTEXTS, s)
        assert c.s_start <= s < c.s_end
    assert select_context(CONTEXTS, -5.0) is CONTEXTS[0]
    assert select_context(CONTEXTS, 1e6) is CONTEXTS[-1]


def test_curve_templates_are_about_ten_options_around_the_guess():
    """The curve context carries ~10 pre-computed options aiming at the curve start at v_curve."""
    curve = next(c for c in CONTEXTS if c.kind == "curve")
    (tmpl,) = curve.templates
    assert tmpl.states.shape == (CFG.sampling.curve_times, 1, 3)
    assert np.allclose(tmpl.states[:, 0, 0], curve.assumptions.curve.s_start)
    guess = (
        2
        * (curve.assumptions.curve.s_start - curve.s_start)
        / (tmpl.start_state[1] + curve.assumptions.curve.v_curve)
    )
    assert tmpl.times.min() < guess < tmpl.times.max()


def test_shift_puts_current_position_on_the_option():
    """After the online shift by τ₀, the targets keep their states and every final time is
    reduced by the time τ₀ at which the option's nominal trajectory passes s(0) — so the option
    evaluated from the template state at τ₀ reaches its targets at the shifted times. Checked by
    evaluating the nominal trajectory independently on a fine grid."""
    curve = next(c for c in CONTEXTS if c.kind == "curve")
    (tmpl,) = curve.templates
    s0 = curve.s_start + 20.0
    (batch,) = shift_template(tmpl, s0, 1.0, CFG.sampling.min_segment_time, dt=0.01)
    grid = np.arange(0.0, tmpl.times.max(), 0.001)
    nominal = evaluate_batch(tmpl.start_state, TargetBatch(tmpl.states, tmpl.times), grid, 1.0)
    for k in range(batch.size):
        tau0 = grid[np.argmin(np.abs(nominal.s[k] - s0))]
        assert batch.times[k, 0] == pytest.approx(tmpl.times[k, 0] - tau0, abs=0.02)


def test_shift_drops_passed_targets():
    """Targets behind s(0) are dropped; an option with no target left disappears."""
    curve = next(c for c in CONTEXTS if c.kind == "curve")
    (tmpl,) = curve.templates
    assert shift_template(tmpl, curve.assumptions.curve.s_start + 1.0, 1.0, 0.3) == []


def test_v_max_on_a_real_route_is_eq2_at_the_radius_of_its_own_geometry():
    """Moelln problem 3 started in lanelet 54739 (junction_checks.moelln_bend_start, on the
    shipped derived scenario): over its start bend (s ≤ 15 m) and its merge turn (50–75 m)
    S_C's v_max is √(a⊥,max · R_min), R_min the smallest radius of circles through route
    points 1 m apart (the geometry, not the path's stored κ): ≈ 6.8 m → 3.1 m/s and ≈ 6.3 m →
    3.0 m/s. The planner's curve speed sees the map's bends."""
    pytest.importorskip("commonroad")
    from junction_checks import moelln_bend_start

    j = moelln_bend_start(3).junction
    v_max = precompute_contexts(j, CFG)[0].constraints.v_max
    s = np.arange(0.0, j.ego_route.length, 0.25)
    a, b, c = (j.ego_route.point_at(s[k : s.size - 8 + k]) for k in (0, 4, 8))
    u, w = b - a, c - a
    cross = np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])  # twice the triangle's area
    radius = np.prod([np.hypot(*(q - p).T) for p, q in ((a, b), (b, c), (c, a))], 0) / (2 * cross)
    mid = s[4:-4]
    for lo, hi, r_expect in ((0.0, 15.0, 6.8), (50.0, 75.0, 6.3)):
        inside = (mid >= lo) & (mid <= hi)
        k = np.argmin(radius[inside])
        r_min, s_min = radius[inside][k], mid[inside][k]
        assert r_min == pytest.approx(r_expect, abs=0.1)
        limit = float(v_max(np.array([s_min]))[0])
        assert limit == pytest.approx(np.sqrt(CFG.limits.a_perp_max * r_min), rel=0.01)
