"""The compiled kernels against their numpy references (same numbers, same decisions)."""

from __future__ import annotations

import numpy as np
import pytest

from cavplan.environment.objects import EgoState, ObjectState, PlanningInput
from cavplan.longitudinal.candidates import concatenate, evaluate_batch
from cavplan.planning.planner import Planner
from cavplan.road import load_builtin

J = load_builtin("occluded_yield_junction")
PLANNER = Planner(J)


def _inputs(rng: np.random.Generator, n: int):
    route, lane = J.ego_route, J.target_lane.centre
    for _ in range(n):
        s = float(rng.uniform(0.0, route.length - 5.0))
        x, y = route.point_at(np.array([s]))[0]
        yaw = float(route.heading_at(np.array([s]))[0])
        ego = EgoState(float(x), float(y), yaw, float(rng.uniform(0, 9)), float(rng.uniform(-3, 2)))
        objs = []
        for i in range(int(rng.integers(0, 4))):
            if rng.random() < 0.5:
                st = float(rng.uniform(100, 260))
                px, py = lane.point_at(np.array([st]))[0]
                h = float(lane.heading_at(np.array([st]))[0])
            else:  # a lead vehicle on the ego route
                st = min(s + float(rng.uniform(5, 40)), route.length - 1)
                px, py = route.point_at(np.array([st]))[0]
                h = float(route.heading_at(np.array([st]))[0])
            v = float(rng.uniform(0, 9))
            objs.append(ObjectState(f"o{i}", float(px), float(py), h, v, "external", 0.0))
        yield PlanningInput(ego, tuple(objs), 0.98, 0.0, 0.0)


@pytest.mark.parametrize("seed", range(4))
def test_fused_evaluation_and_check_equal_the_numpy_references(seed):
    """On random situations (with and without lead vehicles, every context): the compiled
    trajectories equal the numpy evaluation, and the fused check gives the reasons and
    passageways of the numpy constraint functions of eqs. 4 and 11 and of iss.passageway."""
    rng = np.random.default_rng(seed)
    for inp in _inputs(rng, 25):
        c = PLANNER.prepare(inp)
        x0, ctx, rel, groups = c.x0, c.context, c.relevant, c.groups
        for level in {g.importance for g in groups}:
            lv = [g for g in groups if g.importance == level]
            traj, reason, passage = PLANNER._evaluate_level(x0, lv, c.check)
            ref = concatenate(
                [evaluate_batch(x0, g.batch, PLANNER.t, 1.0, backend="numpy") for g in lv]
            )
            np.testing.assert_allclose(traj.s, ref.s, atol=1e-9)
            np.testing.assert_allclose(traj.v, ref.v, atol=1e-9)
            np.testing.assert_allclose(traj.a, ref.a, atol=1e-9)
            r_ref, p_ref = PLANNER.reference_check(ref, x0, ctx, rel, level)
            assert list(reason) == list(r_ref)
            ok = reason != "a_bounds"  # rows rejected for a stop early in the kernel
            np.testing.assert_array_equal(passage.leaves_stop_set[ok], p_ref.leaves_stop_set[ok])
            np.testing.assert_array_equal(passage.reaches_pga[ok], p_ref.reaches_pga[ok])
            np.testing.assert_array_equal(passage.i_pnr[ok], p_ref.i_pnr[ok])
            np.testing.assert_array_equal(passage.i_pga[ok], p_ref.i_pga[ok])
