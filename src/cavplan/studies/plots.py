"""Figures of a Monte Carlo campaign (:mod:`cavplan.studies.campaign`; Agg canvas, no pyplot).

* time to the PGA per planner (box plot over the episodes that reached it);
* per fault class and planner: the mean time to the PGA (markers) and the collision rate's
  Clopper–Pearson 95 % upper bound (bars, right axis).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def t_pga_by_planner(rows: list[dict], path: Path) -> Path | None:
    """Box plot of t_PGA [s] per planner; None without any episode that reached the PGA."""
    names = list(dict.fromkeys(r["planner"] for r in rows))
    data = [[r["t_pga"] for r in rows if r["planner"] == p and r["t_pga"] is not None]
            for p in names]  # fmt: skip
    if not any(data):
        return None
    fig = Figure(figsize=(7.5, 4.0))
    ax = fig.add_subplot()
    ax.boxplot([d or [np.nan] for d in data], showmeans=True)
    ax.set_xticks(
        range(1, len(names) + 1), [f"{p}\n(n={len(d)})" for p, d in zip(names, data, strict=True)]
    )
    ax.set_ylabel("time to the PGA [s]")
    ax.set_title("time to the point of guaranteed arrival per planner")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def faults_by_planner(summary: dict, path: Path) -> Path | None:
    """Mean t_PGA [s] and the collision-rate upper bound per fault class and planner."""
    faults = summary.get("faults", {})
    if not faults:
        return None
    planners = list(summary["planners"])
    classes = list(dict.fromkeys(k.split("/", 1)[1] for k in faults))
    fig = Figure(figsize=(11.0, 4.5))
    ax = fig.add_subplot()
    ax2 = ax.twinx()
    width = 0.8 / max(len(planners), 1)
    x = np.arange(len(classes))
    for i, p in enumerate(planners):
        st = [faults.get(f"{p}/{c}") for c in classes]
        t = [np.nan if s is None or s["t_pga_mean"] is None else s["t_pga_mean"] for s in st]
        hi = [np.nan if s is None else s["collision_rate_ci95"][1] for s in st]
        xi = x - 0.4 + (i + 0.5) * width
        ax2.bar(xi, hi, width, alpha=0.18, color=f"C{i}")
        ax.plot(xi, t, "o", color=f"C{i}", label=p)
    ax.set_xticks(x, classes, rotation=30, ha="right")
    ax.set_ylabel("mean time to the PGA [s] (markers)")
    ax2.set_ylabel("collision rate, 95 % upper bound (bars)")
    ax2.set_ylim(0.0, 1.0)
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("per fault class")
    fig.tight_layout()
    return _save(fig, path)
