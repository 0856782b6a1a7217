"""`cavplan experiment paper`: the seed paper's Section V in simulation
(:mod:`cavplan.studies.experiment`).

Writes to OUT: ``experiment.json`` (every episode's metrics with its figure, the measured
values and the paper's), ``report.md`` (the comparison table), and the figures
``fig3_d_lane.png``, ``fig4_st.png``, ``fig5_gap_classes.png``, ``fig6_st.png``,
``fig7_v_a_jerk.png``. User errors raise :class:`UsageError` (exit code 2).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cavplan.cli.util import UsageError, make_out_dir, progress_bar


def experiment(
    name: Annotated[str, typer.Argument(help="the experiment: 'paper' (Sec. V of the paper)")],
    out: Annotated[
        Path | None, typer.Option(help="output directory (default runs/experiment-<time>/)")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="worker processes (default: 2 if there are 2 CPUs)")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print experiment.json")] = False,
) -> None:
    """Reproduce the paper's validation (lane keeping Fig. 3, timing per category Fig. 4,
    gap classes Fig. 5, changing environment Fig. 6, full trajectories Fig. 7) in closed-loop
    simulation: 30 episodes; prints the paper's values beside the measured ones."""
    from cavplan.io.jsonable import jsonable
    from cavplan.planning.planner import Planner
    from cavplan.road.junction import load_builtin
    from cavplan.studies import experiment as ex
    from cavplan.studies.simulate import run_episodes
    from cavplan.viz import episode_plots as ep_plots

    if name != "paper":
        raise UsageError(f"unknown experiment {name!r} (available: paper)")
    if workers is None:
        workers = 2 if (os.cpu_count() or 1) >= 2 else 1
    if not 1 <= workers <= 64:
        raise UsageError("--workers must be between 1 and 64")
    out_dir = out or Path("runs") / _dt.datetime.now().strftime("experiment-%Y%m%d-%H%M%S")
    make_out_dir(out_dir)
    jobs = ex.jobs()
    groups: dict[str, list] = {}
    for fig, scn, seed in jobs:
        groups.setdefault(fig, []).append((scn, seed))
    planner = Planner(load_builtin("occluded_yield_junction"))
    episodes, rows = [], []
    with progress_bar() as bar:
        task = bar.add_task("episodes", total=len(jobs))
        for fig, items in groups.items():
            scns = list(dict.fromkeys(s for s, _ in items))
            seeds = sorted({seed for _, seed in items})
            if fig == "fig5":  # one seed per gap scenario: the i-th with seed i
                seeds = [0]
            eps, rs = run_episodes(scns, seeds, planner, workers=workers,
                                   progress=lambda m: bar.advance(task))  # fmt: skip
            if fig == "fig5":
                order = {s.name: i for i, (s, _) in enumerate(items)}
                eps = sorted(eps, key=lambda e: order[e.scenario.name])
                rs = sorted(rs, key=lambda r: order[r["scenario"]])
            for r in rs:
                r["figure"] = fig
            episodes += eps
            rows += rs
    measured = ex.compare(rows)
    figs = {}
    f34 = [e for e, r in zip(episodes, rows, strict=True) if r["figure"] == "fig3_fig4"]
    figs["fig3"] = ep_plots.d_lane_over_s(f34, planner, out_dir, "fig3_d_lane.png")
    cat4 = [e for e in f34 if e.scenario.category in ("no_traffic", "before", "behind", "stop")]
    figs["fig4"] = ep_plots.st_by_category(cat4, planner, out_dir, "fig4_st.png")
    f5 = [(e, r) for e, r in zip(episodes, rows, strict=True) if r["figure"] == "fig5"]
    ref = next((e for e in f34 if e.scenario.category == "before"), None)
    figs["fig5"] = ep_plots.gap_classes([e for e, _ in f5], [r["gap_class"] for _, r in f5],
                                        ref, planner, out_dir)  # fmt: skip
    f6 = [e for e, r in zip(episodes, rows, strict=True) if r["figure"] == "fig6"]
    figs["fig6"] = ep_plots.st_by_category(f6, planner, out_dir, "fig6_st.png")
    figs["fig7"] = ep_plots.velocity_acceleration_jerk(f34, planner, out_dir, "fig7_v_a_jerk.png")
    table = ex.table_rows(measured)
    from cavplan.studies.metadata import run_metadata

    doc = {"run": run_metadata(sorted({r["seed"] for r in rows if "seed" in r}) or None),
           "paper": ex.PAPER, "measured": measured, "episodes": rows,
           "figures": {k: str(v) for k, v in figs.items() if v is not None}}  # fmt: skip
    (out_dir / "experiment.json").write_text(json.dumps(jsonable(doc), indent=1))
    md = ["# cavplan experiment paper — Sec. V of the seed paper in simulation", "",
          f"{measured['episodes']} episodes, {measured['merged']} merged, "
          f"{measured['collisions']} collisions.", "",
          "| quantity | paper | measured | note |", "|---|---|---|---|"]  # fmt: skip
    md += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in table]
    md += ["", *[f"![{k}]({Path(v).name})" for k, v in figs.items() if v is not None]]
    (out_dir / "report.md").write_text("\n".join(md) + "\n")
    if as_json:
        sys.stdout.write(json.dumps(jsonable(doc)) + "\n")
        return
    t = Table(title=f"cavplan experiment paper — {measured['episodes']} episodes, "
              f"{measured['collisions']} collisions")  # fmt: skip
    for c in ("quantity", "paper", "measured", "note"):
        t.add_column(c)
    for row in table:
        t.add_row(*row)
    console = Console()
    console.print(t)
    console.print(f"report: {out_dir / 'report.md'}")
