"""s–t diagram of one planning cycle (like the seed paper's figures), rendered with Agg.

Shows every candidate that was kept (``result.candidates``, from ``plan(keep_candidates=True)``):
feasible ones thin green, rejected ones thin grey, those pruned by the cost bound light blue;
the chosen trajectory thick; horizontal lines at the yield line s_stop, the curve exit s_exit and
the point of guaranteed arrival s_PGA; and, optionally, the objects' predictions as bands
μ ± 2σ in ego-route coordinates. Uses matplotlib's object API with the Agg canvas (no pyplot,
no change of the global backend).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from cavplan.planning.result import PlanResult
from cavplan.risk.model import ObjectPredictions
from cavplan.road.junction import Junction

STYLES = {  # status class -> (colour, line width, alpha, label)
    "feasible": ("#2ca02c", 0.8, 0.6, "feasible"),
    "rejected": ("#7f7f7f", 0.5, 0.35, "rejected"),
    "pruned_by_cost": ("#9ecae1", 0.5, 0.5, "pruned by cost"),
}
OBJECT_COLOURS = ("#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")
VIRTUAL_COLOUR = "#bcbd22"


def _status_class(status: str) -> str:
    return status if status in ("feasible", "pruned_by_cost") else "rejected"


def _draw_candidates(ax, result: PlanResult) -> list:
    """Candidate lines by status class; returns legend handles with counts."""
    handles = []
    if not result.candidates:
        return handles
    by_class: dict[str, list[np.ndarray]] = {k: [] for k in STYLES}
    for cs in result.candidates:
        if not cs.bounded:  # the same ones again, judged without a bound
            continue
        tr = cs.trajectories
        for i, status in enumerate(cs.status):
            by_class[_status_class(str(status))].append(np.column_stack([tr.t, tr.s[i]]))
    for key in ("pruned_by_cost", "rejected", "feasible"):  # feasible on top
        lines = by_class[key]
        if not lines:
            continue
        colour, width, alpha, label = STYLES[key]
        ax.add_collection(LineCollection(lines, colors=colour, linewidths=width, alpha=alpha))
        handles.append(Line2D([], [], color=colour, lw=1.5, label=f"{label} ({len(lines)})"))
    return handles


def _draw_objects(ax, objects: ObjectPredictions, t: np.ndarray) -> list:
    """μ ± 2σ bands (ego-route s) and mean lines of the predicted objects."""
    handles = []
    for k in range(objects.count):
        mu, sigma = objects.mu[k], objects.sigma[k]
        if mu.shape != t.shape:
            raise ValueError(f"object {objects.ids[k]}: prediction grid {mu.shape} != {t.shape}")
        virtual = objects.ids[k].startswith("virtual")
        colour = VIRTUAL_COLOUR if virtual else OBJECT_COLOURS[k % len(OBJECT_COLOURS)]
        # an occupant or a pair: the band spans its whole stretch of lane; an unknown σ (∞)
        # is drawn as the plot's s range
        ext = 0.0 if objects.hidden_mask()[k] else objects.extent_array()[k]
        rear = mu - ext
        lim = 1e4
        ax.fill_between(
            t,
            np.clip(rear - 2 * sigma, -lim, lim),
            np.clip(mu + 2 * sigma, -lim, lim),
            color=colour,
            alpha=0.15 if virtual else 0.22,
            hatch="//" if virtual else None,
            linewidth=0,
        )
        ax.plot(t, mu, color=colour, lw=1.0, ls=":" if virtual else "-")
        handles.append(Patch(color=colour, alpha=0.4, label=f"{objects.ids[k]} μ ± 2σ"))
    return handles


def plot_st(
    result: PlanResult,
    junction: Junction,
    path: str | Path,
    objects: ObjectPredictions | None = None,
) -> Path:
    """Write the s–t diagram of ``result`` on ``junction`` to ``path`` (format by extension).

    objects: predictions (mu, sigma [m] of shape (N_o, G) on result.t, in ego-route s) drawn as
    μ ± 2σ bands; None draws no objects. Returns the written path.
    """
    path = Path(path)
    t = np.asarray(result.t, dtype=float)
    fig = Figure(figsize=(9.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)

    handles = _draw_candidates(ax, result)
    if objects is not None and objects.count:
        handles += _draw_objects(ax, objects, t)
    ax.plot(t, result.s, color="black", lw=2.8, zorder=5)
    handles.insert(0, Line2D([], [], color="black", lw=2.8, label=f"chosen: {result.behavior}"))

    s0 = float(result.s[0])
    s_hi = max(float(np.max(result.s)), junction.s_pga) + 20.0
    s_lo = min(s0, junction.s_stop) - 10.0
    for s_line, name, style in (
        (junction.s_stop, "s_stop (yield line)", "--"),
        (junction.s_exit, "s_exit (merge point)", "-."),
        (junction.s_pga, "s_PGA", ":"),
    ):
        ax.axhline(s_line, color="#1f77b4", lw=1.0, ls=style, zorder=4)
        ax.text(
            t[-1],
            s_line,
            f" {name} = {s_line:.2f} m",
            va="bottom",
            ha="right",
            fontsize=8,
            color="#1f77b4",
            zorder=6,
            bbox={"facecolor": "white", "alpha": 0.7, "linewidth": 0, "pad": 1},
        )
    if result.t_pga is not None:
        ax.axvline(result.t_pga, color="black", lw=0.8, ls=":")

    ax.set_xlim(float(t[0]), float(t[-1]))
    ax.set_ylim(s_lo, s_hi)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("position s along the ego route [m]")
    t_pga = "—" if result.t_pga is None else f"{result.t_pga:.2f} s"
    ax.set_title(
        f"s–t diagram: {result.behavior} (I = {result.importance}), "
        f"p_risk = {result.p_risk:.3f}, t_PGA = {t_pga}, cost = {result.cost:.3f}",
        fontsize=10,
    )
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    fig.savefig(path)
    return path
