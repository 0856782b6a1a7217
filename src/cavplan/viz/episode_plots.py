"""Figures of a simulated suite in the style of the seed paper's Sec. V (Agg canvas, no pyplot).

* s–t per category (Figs. 4–6): the CAV's route position over time for every seed, with the
  yield line and the PGA;
* d_Lane over s (Fig. 3): the distance of the CAV's box to the nearer lane boundary;
* v, a and jerk over time (Fig. 7) for one episode of the stop, gap and behind categories;
* the arrival times t_PGA per scenario (their spread is what the paper discusses).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cavplan.metrics.episode import jerk, lane_margin
from cavplan.planning.planner import Planner
from cavplan.sim.episode import Episode

CATEGORY_COLOURS = {
    "no_traffic": "#1f77b4",
    "before": "#17becf",
    "gap": "#d62728",
    "behind": "#2ca02c",
    "stop": "#9467bd",
    "turn_off": "#ff7f0e",
    "beside": "#bcbd22",
    "cut_in": "#e377c2",
    "custom": "#7f7f7f",
}


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def _colour(ep: Episode) -> str:
    return CATEGORY_COLOURS.get(ep.scenario.category, "#7f7f7f")


def st_by_category(
    episodes: list[Episode], planner: Planner, out: Path, filename: str = "st_by_category.png"
) -> Path | None:
    """s(t) [m] of every episode, one panel per scenario."""
    names = list(dict.fromkeys(e.scenario.name for e in episodes))
    if not names:
        return None
    cols = min(3, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig = Figure(figsize=(4.2 * cols, 3.2 * rows), layout="constrained")
    j = planner.junction
    for k, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, k + 1)
        for ep in (e for e in episodes if e.scenario.name == name):
            ax.plot(ep.t, ep.s, color=_colour(ep), lw=1.0, alpha=0.8)
        for s_line, label, style in (
            (j.s_stop, "yield line", ":"), (j.s_pga, "PGA", "--"),
        ):  # fmt: skip
            ax.axhline(s_line, color="k", ls=style, lw=0.8)
            ax.text(0.5, s_line, label, fontsize=7, va="bottom")
        ax.set_ylim(j.s_stop - 40.0, j.s_pga + 20.0)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("s [m]")
        ax.grid(alpha=0.3)
    return _save(fig, out / filename)


def d_lane_over_s(
    episodes: list[Episode], planner: Planner, out: Path, filename: str = "d_lane.png"
) -> Path | None:
    """d_Lane [m] over the route position s [m] for all episodes."""
    if not episodes:
        return None
    fig = Figure(figsize=(8, 3.6), layout="constrained")
    ax = fig.add_subplot()
    seen = set()
    for ep in episodes:
        dl = lane_margin(ep, planner)
        label = ep.scenario.category if ep.scenario.category not in seen else None
        seen.add(ep.scenario.category)
        ax.plot(ep.s, dl, color=_colour(ep), lw=0.8, alpha=0.7, label=label)
    j = planner.junction
    ax.axhline(0.0, color="r", lw=1.0)
    for s_line in (j.s_curve_start, j.s_stop, j.s_exit):
        ax.axvline(s_line, color="k", ls=":", lw=0.7)
    ax.set_xlabel("s [m]")
    ax.set_ylabel("d_Lane [m]")
    ax.set_title("lane keeping: distance of the CAV's box to the nearer lane boundary", fontsize=9)
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    return _save(fig, out / filename)


def velocity_acceleration_jerk(
    episodes: list[Episode], planner: Planner, out: Path, filename: str = "v_a_jerk.png"
) -> Path | None:
    """v, a, jerk over t for the first episode of the stop, gap and behind categories (or the
    first three episodes if those categories did not run)."""
    pick = []
    for cat in ("stop", "gap", "behind"):
        ep = next((e for e in episodes if e.scenario.category == cat), None)
        if ep is not None:
            pick.append(ep)
    if not pick:
        pick = episodes[:3]
    if not pick:
        return None
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    axes = [fig.add_subplot(3, 1, i + 1) for i in range(3)]
    for ep in pick:
        lab = f"{ep.scenario.name} (seed {ep.seed})"
        axes[0].plot(ep.t, ep.state[:, 3], color=_colour(ep), lw=1.0, label=lab)
        axes[1].plot(ep.t, ep.state[:, 5], color=_colour(ep), lw=1.0)
        axes[2].plot(ep.t, jerk(ep), color=_colour(ep), lw=0.8)
    for ax, lab in zip(axes, ("v [m/s]", "a [m/s²]", "jerk [m/s³]"), strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=7)
    return _save(fig, out / filename)


def arrival_times(episodes: list[Episode], planner: Planner, out: Path) -> Path | None:
    """t_PGA [s] of every episode per scenario (strip plot)."""
    j = planner.junction
    names = list(dict.fromkeys(e.scenario.name for e in episodes))
    if not names:
        return None
    fig = Figure(figsize=(7, 3.2), layout="constrained")
    ax = fig.add_subplot()
    for k, name in enumerate(names):
        eps = [e for e in episodes if e.scenario.name == name]
        tp = [e.t[np.argmax(e.s >= j.s_pga)] for e in eps if np.any(e.s >= j.s_pga)]
        ax.scatter(np.full(len(tp), k), tp, color=_colour(eps[0]), s=14, alpha=0.8)
    ax.set_xticks(range(len(names)), names, fontsize=8)
    ax.set_ylabel("t_PGA [s]")
    ax.set_title("arrival time at the point of guaranteed arrival", fontsize=9)
    ax.grid(alpha=0.3)
    return _save(fig, out / "t_pga.png")


def gap_classes(
    episodes: list[Episode], classes: list[int], reference: Episode | None, planner: Planner,
    out: Path, filename: str = "fig5_gap_classes.png",
) -> Path | None:  # fmt: skip
    """Fig. 5: s(t) [m] of gap merges, class 1 red, class 2 green, and a merge before another
    road user dotted blue (``reference``)."""
    if not episodes:
        return None
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.add_subplot()
    seen = set()
    for ep, c in zip(episodes, classes, strict=True):
        lab = f"class {c}" if c not in seen else None
        seen.add(c)
        ax.plot(ep.t, ep.s, color="#d62728" if c == 1 else "#2ca02c", lw=1.0, label=lab)
    if reference is not None:
        ax.plot(reference.t, reference.s, ":", color="#1f77b4", lw=1.5, label="before (ref.)")
    j = planner.junction
    ax.axhline(j.s_stop, color="k", ls=":", lw=0.8)
    ax.axhline(j.s_pga, color="k", ls="--", lw=0.8)
    ax.set_ylim(j.s_stop - 40.0, j.s_pga + 20.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("s [m]")
    ax.set_title("merging into a gap: two classes (paper Fig. 5)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, out / filename)
