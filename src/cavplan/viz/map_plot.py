"""What cavplan understood of a user's map, drawn over the map: every lanelet (grey), the
occluders, the CAV's route, the yield line, the merge point and the PGA, the target lane and
the opposite lane, the other lanes of the target lane's direction (a multi-lane priority road),
the infrastructure's field of view, and the sight distance from the yield
line — the stretch of the target lane upstream of the merge point the CAV sees from there
(:func:`cavplan.road.visibility.end_of_sight_upstream`, 200 m sensor range).

Frame: the map's x, y [m]. Needs matplotlib (the ``viz`` extra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cavplan.maps.build import JunctionReport
from cavplan.maps.lane_graph import LaneGraph
from cavplan.road.junction import Junction
from cavplan.road.visibility import end_of_sight_upstream

SIGHT_RANGE = 200.0  # [m] the ego's sensor range the sight distance is measured with
MARGIN = 40.0  # [m] drawn around the junction's parts


def sight_distance(junction: Junction) -> float:
    """The target lane's visible length [m] upstream of the merge point, from the yield line."""
    viewer = junction.ego_route.point_at(np.array([junction.s_stop]))[0]
    return end_of_sight_upstream(junction, viewer, SIGHT_RANGE)


def plot_junction(graph: LaneGraph, junction: Junction, report: JunctionReport, out: Path):
    """Draw ``junction`` (of ``graph``, with its ``report``) to the image ``out`` (PNG, …)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    j = junction
    fig, ax = plt.subplots(figsize=(9, 9))
    for ll in graph.lanelets.values():
        ax.plot(*ll.left.T, color="0.85", lw=0.6, zorder=1)
        ax.plot(*ll.right.T, color="0.85", lw=0.6, zorder=1)
    for occ in graph.occluders:
        for part in getattr(occ, "geoms", [occ]):
            if hasattr(part, "exterior"):
                ax.fill(*part.exterior.xy, color="0.45", alpha=0.8, zorder=2,
                        label="occluders" if occ is graph.occluders[0] else None)  # fmt: skip
    for part in getattr(j.infra_fov, "geoms", [j.infra_fov]):
        if hasattr(part, "exterior"):
            ax.fill(*part.exterior.xy, color="tab:cyan", alpha=0.15, zorder=2,
                    label="infrastructure FOV" if part is not None else None)  # fmt: skip
    beside = [(ln, "tab:orange", "other lane, same direction" if k == 0 else None)
              for k, ln in enumerate(j.parallel_lanes)]  # fmt: skip
    lanes = [(j.target_lane, "tab:red", "target lane"),
             (j.opposite_lane, "tab:green", "opposite lane"), *beside]  # fmt: skip
    for lane, color, name in lanes:
        ax.fill(*lane.polygon.exterior.xy, color=color, alpha=0.18, zorder=3)
        ax.plot(*lane.centre.xy.T, color=color, lw=1.2, zorder=4, label=name)
    ax.plot(*j.ego_route.xy.T, color="tab:blue", lw=2.0, zorder=5, label="CAV route")
    s_merge = float(j.ego_to_target(j.s_exit))
    sight = sight_distance(j)
    seen = j.target_lane.centre.point_at(np.linspace(max(s_merge - sight, 0.0), s_merge, 80))
    ax.plot(*seen.T, color="gold", lw=5, alpha=0.8, zorder=4,
            label=f"seen from the yield line: {sight:.0f} m")  # fmt: skip
    n = j.ego_route.normal_at(np.array([j.s_stop]))[0]
    p = j.ego_route.point_at(np.array([j.s_stop]))[0]
    half = 0.5 * j.ego_lane.width
    ax.plot(*np.array([p - half * n, p + half * n]).T, color="k", lw=3, zorder=6,
            label=f"yield line ({report.stop_source})")  # fmt: skip
    for s, marker, name in ((j.s_exit, "o", "merge point"), (j.s_pga, "s", "PGA")):
        q = j.ego_route.point_at(np.array([s]))[0]
        ax.plot(*q, marker=marker, color="k", ms=8, zorder=7, ls="none", label=name)
    m = report.merge
    for lid in (m.route[m.i_yield], m.route[m.i_merge], m.feeder):
        c = graph[lid].centre[len(graph[lid].centre) // 2]
        ax.annotate(str(lid), c, fontsize=7, zorder=8)
    centre = j.ego_route.point_at(np.array([j.s_exit]))[0]
    reach = max(MARGIN, float(np.hypot(*(p - centre))) + MARGIN, 0.6 * j.params.infra_fov_length)
    ax.set_xlim(centre[0] - reach, centre[0] + reach)
    ax.set_ylim(centre[1] - reach, centre[1] + reach)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    route = f"{m.route[0]} → {m.route[-1]}"
    ax.set_title(f"{Path(graph.source).name}: route {route}, {report.speed_kmh:.0f} km/h",
                 fontsize=10)  # fmt: skip
    ax.legend(loc="upper left", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
