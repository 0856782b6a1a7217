"""The CAV's software stack (:class:`cavplan.sim.cav.CavStack`): recognising its own echo in
an L_ext that is a few lost messages old."""

from __future__ import annotations

import numpy as np

from cavplan.config import PlannerConfig
from cavplan.environment.external import ExternalMessage
from cavplan.environment.objects import ObjectState
from cavplan.planning.planner import Planner
from cavplan.road.junction import load_builtin
from cavplan.sim.cav import SELF_GATE, CavStack, EgoDetections
from cavplan.sim.episode import make_tracker
from cavplan.sim.scenario import BUILTIN
from cavplan.vehicle.model import VehicleModel

J = load_builtin("occluded_yield_junction")
V = 8.0  # [m/s] the CAV's speed along its route


def _pose(t: float) -> np.ndarray:
    s = 60.0 + V * t
    xy = J.ego_route.point_at(np.array([s]))[0]
    yaw = float(J.ego_route.heading_at(np.array([s]))[0])
    return np.array([xy[0], xy[1], yaw, V, 0.0, 0.0])


def test_the_echo_of_an_old_list_is_where_the_cav_was_not_where_it_is():
    """At t = 1 s the newest L_ext is stamped 0.4 s (five messages lost): the CAV's echo in it
    lies where the CAV was then, 4.8 m behind (beyond the 2.5 m gate around where it is now),
    and is removed; a real car 3 m beside that old position is kept."""
    scn = BUILTIN["no_traffic"]
    planner = Planner(J, PlannerConfig())
    model = VehicleModel(wheelbase=planner.config.vehicle.wheelbase)
    tracker = make_tracker(scn, J.ego_route, model, planner.config.limits.a_perp_max)
    cav = CavStack(scn, planner, tracker)
    none = np.zeros(0)
    det = EgoDetections(none.astype(str), none, none)
    then = _pose(0.4)
    normal = np.array([-np.sin(then[2]), np.cos(then[2])])
    echo = ObjectState("mec1", float(then[0]), float(then[1]), float(then[2]), V, "external", 0.4)
    car_xy = then[:2] + 3.0 * normal
    car = ObjectState("mec2", float(car_xy[0]), float(car_xy[1]), 0.0, 5.0, "external", 0.4)
    info = None
    for k in range(101):
        t = 0.01 * k
        msgs = [ExternalMessage(0.4, 1, (echo, car))] if k == 45 else []
        _, _, out = cav.step(t, _pose(t), 60.0 + V * t, 0.0, 0.0, det if k % 10 == 0 else None,
                             msgs)  # fmt: skip
        info = out or info
    now = _pose(1.0)
    assert np.hypot(*(then[:2] - now[:2])) > SELF_GATE + 2.0  # the old test would keep it
    assert info.t == 1.0 and info.n_ext == 1
    np.testing.assert_allclose(info.ext_xy, [car_xy])


def test_plan_info_with_candidates_survives_the_vehicle_process_wire():
    """PlanInfo → msgpack → PlanInfo (the vehicle process's answer) keeps every field,
    including the candidates' (K, G') s array, kinds and statuses."""
    import msgspec

    from cavplan.services.vehicle_service import _info_from_wire, _info_to_wire
    from cavplan.sim.cav import PlanInfo

    rng = np.random.default_rng(3)
    info = PlanInfo(
        1.5, 120.0, "merge", True, 0.01, 8.2, 3.1, True, rng.random(101), rng.random(101),
        "merge", 2, 1, candidates_s=rng.random((4, 21)), candidates_kind=("merge",) * 4,
        candidates_status=("feasible", "risk", "jerk", "feasible"),
    )  # fmt: skip
    wire = msgspec.msgpack.decode(msgspec.msgpack.encode(_info_to_wire(info)))
    back = _info_from_wire(wire)
    for k, v in info.__dict__.items():
        got = getattr(back, k)
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(got, v.reshape(got.shape))
            assert got.shape == v.shape or v.ndim == 1, k
        else:
            assert got == v, k
