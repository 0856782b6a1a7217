"""`cavplan plan SNAPSHOT`: one planning cycle (Algorithm 1) on a snapshot, the decision as a
table or JSON, and optionally the s-t diagram of every candidate."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cavplan.cli.util import UsageError
from cavplan.io.jsonable import jsonable
from cavplan.planning.planner import InvalidPlanningInput, Planner
from cavplan.planning.result import PlanResult
from cavplan.planning.snapshot import load_snapshot, resolve

PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def _fmt(value: float | None, unit: str = "", digits: int = 3) -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.{digits}f}{' ' + unit if unit else ''}"


def _decision_table(result: PlanResult, title: str) -> Table:
    """The decision and its diagnostics as a two-column rich table."""
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("quantity", style="bold")
    table.add_column("value")
    behaviour = result.behavior if result.feasible else f"[red]{result.behavior}[/red]"
    table.add_row("behavior", behaviour)
    table.add_row("importance", str(result.importance))
    table.add_row("chosen by", result.pass_name)
    table.add_row("context", result.context)
    targets = [
        f"s={x[0]:.2f} m, v={x[1]:.2f} m/s, a={x[2]:.2f} m/s², t_f={tf:.2f} s"
        for x, tf in zip(result.targets, result.target_times, strict=True)
    ]
    table.add_row("targets", "\n".join(targets) or "—")
    table.add_row("t_PGA", _fmt(result.t_pga, "s", 2))
    table.add_row("cost", _fmt(result.cost, "", 4))
    table.add_row("p_risk", _fmt(result.p_risk, "", 4))
    table.add_row(
        "options total / evaluated", f"{result.options_total} / {result.options_evaluated}"
    )
    rejected = ", ".join(f"{k}: {v}" for k, v in sorted(result.rejections.items()))
    table.add_row("rejections", rejected or "none")
    table.add_row("p_rel used", _fmt(result.p_rel_used, "", 3))
    table.add_row("L_ext used", "yes" if result.use_external else "no")
    table.add_row("end of sight", _fmt(result.end_of_sight, "m upstream", 1))
    table.add_row("relevant objects", ", ".join(result.relevant_objects) or "none")
    dropped = "; ".join(f"{k}: {', '.join(v)}" for k, v in sorted(result.dropped_objects.items()))
    table.add_row("dropped objects", dropped or "none")
    if result.corrupt_objects or result.unplaced_objects:
        table.add_row(
            "corrupt objects",
            f"placed as worst-case occupants: {', '.join(result.corrupt_objects) or 'none'}; "
            f"no usable position: {', '.join(result.unplaced_objects) or 'none'}",
        )
    timings = ", ".join(f"{k.removesuffix('_ms')} {v:.2f}" for k, v in result.timings_ms.items())
    table.add_row("timings [ms]", timings or "—")
    return table


def _check_plot_path(plot: Path) -> None:
    if plot.suffix.lower() not in PLOT_SUFFIXES:
        raise UsageError(
            f"--plot: unsupported format '{plot.suffix}' (use {', '.join(PLOT_SUFFIXES)})"
        )
    if plot.is_dir():
        raise UsageError(f"--plot: {plot} is a directory")
    parent = plot.resolve().parent
    if not parent.is_dir():
        raise UsageError(f"--plot: directory {parent} does not exist")


def plan(
    snapshot: Annotated[
        str, typer.Argument(help="snapshot file (.yaml/.yml/.json) or builtin:NAME")
    ] = "builtin:merge_empty",
    as_json: Annotated[
        bool, typer.Option("--json", help="print result.to_dict() as one JSON object")
    ] = False,
    plot: Annotated[
        Path | None,
        typer.Option("--plot", help="write an s-t diagram of all candidates (e.g. plan.png)"),
    ] = None,
) -> None:
    """Run one planning cycle (Algorithm 1) on a snapshot and print the decision."""
    if plot is not None:
        _check_plot_path(plot)
    path = resolve(snapshot)
    snap = load_snapshot(path)
    junction = snap.build_junction()
    planner = Planner(junction, snap.planner_config())
    inp = snap.to_planning_input(junction)
    try:
        result = planner.plan(inp, exhaustive=plot is not None, keep_candidates=plot is not None)
    except InvalidPlanningInput as exc:
        raise InvalidPlanningInput(f"{snap.source}: {exc}") from None

    if plot is not None:
        from cavplan.environment.relevance import extract_relevant_objects
        from cavplan.viz.st_plot import plot_st

        rel = extract_relevant_objects(junction, float(result.s[0]), inp, planner.t, planner.config)
        try:
            plot_st(result, junction, plot, objects=rel.risk_objects)
        except OSError as exc:
            raise UsageError(f"--plot: cannot write {plot} ({exc.strerror or exc})") from None

    if as_json:
        sys.stdout.write(json.dumps(jsonable(result.to_dict()), allow_nan=False) + "\n")
        sys.stdout.flush()
        return
    console = Console()
    title = f"{snap.name}: {snap.description}" if snap.description else str(snap.name)
    console.print(_decision_table(result, title))
    if plot is not None:
        console.print(f"s-t diagram written to {plot}")
