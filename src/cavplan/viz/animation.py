"""Bird's-eye animation of one episode (GIF written by Pillow; Agg canvas, no pyplot).

Static: the lanes, the house, the infrastructure field of view. Per frame (planner ticks,
every ``stride``-th): the ego sensor's range and the house's occlusion shadow seen from the
CAV, the true vehicles (grey boxes), the objects of L_ego (blue dots) and of L_ext (orange
crosses), the CAV (green box) and its planned positions over the horizon (green dots), and the
time, behaviour and speed in the title.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch
from matplotlib.patches import Polygon as MplPolygon
from PIL import Image

from cavplan.planning.planner import Planner
from cavplan.road.geometry import box_corners
from cavplan.sim.episode import Episode
from cavplan.sim.perception import shadow_polygons

EXTENT = (-95.0, 45.0, -75.0, 14.0)  # x_min, x_max, y_min, y_max [m]


def _poly_patches(geom, **kw) -> list[MplPolygon]:
    parts = getattr(geom, "geoms", [geom])
    return [MplPolygon(np.asarray(p.exterior.coords), closed=True, **kw) for p in parts
            if not p.is_empty]  # fmt: skip


def animate_episode(
    ep: Episode, planner: Planner, path: Path, stride: int = 2, fps: int = 10
) -> Path:
    """Write the animation of ``ep`` (recorded with frames) to ``path`` (.gif)."""
    if not ep.frames:
        raise ValueError("the episode has no recorded frames")
    j = planner.junction
    cfg = planner.config
    fig = Figure(figsize=(6.4, 5.4), dpi=72)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.1, 0.08, 0.87, 0.85))
    ax.set_aspect("equal")
    ax.set_xlim(EXTENT[0], EXTENT[1])
    ax.set_ylim(EXTENT[2], EXTENT[3])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    for lane in (j.target_lane, j.opposite_lane, *j.parallel_lanes, j.ego_lane):
        outline = lane.polygon.simplify(0.05)
        for p in _poly_patches(outline, facecolor="#eeeeee", edgecolor="#bbbbbb", lw=0.5):
            ax.add_patch(p)
    for p in _poly_patches(j.infra_fov, facecolor="#ff7f0e", alpha=0.12, edgecolor="none"):
        ax.add_patch(p)
    for p in _poly_patches(j.house, facecolor="#8c564b", edgecolor="k", lw=0.8):
        ax.add_patch(p)
    ax.plot(*j.ego_route.xy.T, color="#999999", lw=0.5, ls="--")
    rng = cfg.risk.ego_sensor_range
    ax.legend(
        handles=[
            Patch(facecolor="#2ca02c", edgecolor="k", label="CAV"),
            Patch(facecolor="#7f7f7f", edgecolor="k", label="vehicles (truth)"),
            Line2D([], [], marker="o", ls="", color="#1f77b4", label="L_ego"),
            Line2D([], [], marker="x", ls="", color="#ff7f0e", label="L_ext"),
            Patch(facecolor="#ff7f0e", alpha=0.25, label="infrastructure FOV"),
            Patch(facecolor="k", alpha=0.18, label="occluded from the CAV"),
        ],
        loc="lower left", fontsize=7, framealpha=0.9,
    )  # fmt: skip
    dynamic: list = []
    frames = ep.frames[::stride]

    def draw(i: int):
        for art in dynamic:
            art.remove()
        dynamic.clear()
        f = frames[i]
        ex, ey = float(f.ego[0]), float(f.ego[1])
        dynamic.append(ax.add_patch(Circle((ex, ey), rng, fill=False, ls=":", color="#1f77b4")))
        shadow = shadow_polygons([ex, ey], [j.house], rng)[0]
        for p in _poly_patches(shadow, facecolor="k", alpha=0.18, edgecolor="none"):
            dynamic.append(ax.add_patch(p))
        for o in f.others:
            c = box_corners(o[0], o[1], o[2], o[4], o[5])
            dynamic.append(ax.add_patch(MplPolygon(c, facecolor="#7f7f7f", edgecolor="k")))
        c = box_corners(ex, ey, f.ego[2], cfg.vehicle.length, cfg.vehicle.width)
        dynamic.append(ax.add_patch(MplPolygon(c, facecolor="#2ca02c", edgecolor="k")))
        if f.plan_xy.size:
            dynamic.extend(ax.plot(*f.plan_xy.T, ".", color="#2ca02c", ms=2))
        if f.ego_objects.size:
            dynamic.extend(ax.plot(*f.ego_objects.T, "o", color="#1f77b4", ms=4, label="L_ego"))
        if f.ext_objects.size:
            dynamic.extend(ax.plot(*f.ext_objects.T, "x", color="#ff7f0e", ms=6, label="L_ext"))
        plan = min(ep.plans, key=lambda p: abs(p.t - f.t))
        ax.set_title(
            f"{ep.scenario.name} seed {ep.seed}   t = {f.t:5.1f} s   v = {f.ego[3]:4.1f} m/s   "
            f"{plan.behavior}",
            fontsize=8,
        )
        return dynamic

    images = []
    for i in range(len(frames)):
        draw(i)
        canvas.draw()
        rgba = np.asarray(canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3]).quantize(colors=64))
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
