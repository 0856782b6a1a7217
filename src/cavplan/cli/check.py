"""``cavplan check``: the CommonRoad drivability checker's verdict on a solution file.

Exit codes: 0 accepted (collision-free and kinematically feasible), 1 rejected, 2 a missing or
malformed file (one ``error:`` line on stderr).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cavplan.cli.util import UsageError

EXIT_ACCEPTED, EXIT_REJECTED, EXIT_USAGE = 0, 1, 2


def scenario_beside(solution: Path) -> Path:
    """The scenario written beside ``solution`` by ``write_solution``: its name with the last
    "solution" replaced by "scenario" (``solution.xml`` → ``scenario.xml``), else
    ``scenario.xml`` in the same directory."""
    name = solution.name
    i = name.rfind("solution")
    if i >= 0:
        return solution.with_name(name[:i] + "scenario" + name[i + len("solution") :])
    return solution.with_name("scenario.xml")


def check(
    file: Annotated[
        Path,
        typer.Argument(metavar="SOLUTION.xml", help="CommonRoad solution XML", show_default=False),
    ],
    scenario: Annotated[
        Path | None,
        typer.Option(
            metavar="SCENARIO.xml",
            help="CommonRoad scenario XML (default: the scenario written beside the solution, "
            "scenario.xml for solution.xml)",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Check a CommonRoad solution with the drivability checker: collisions with the
    scenario's obstacles and kinematic feasibility of the trajectory for its vehicle model."""
    from cavplan.maps.commonroad_check import check_solution
    from cavplan.maps.errors import MapError

    scenario = scenario if scenario is not None else scenario_beside(file)
    try:
        if not file.exists():  # (a FIFO, a directory: refused by the reader, by name)
            raise MapError(f"{file}: no such solution file")
        report = check_solution(scenario, file)
    except MapError as exc:
        raise UsageError(str(exc)) from None
    table = Table(title=f"cavplan check — {file.name}", show_header=False, title_justify="left")
    table.add_column("check", style="bold")
    table.add_column("verdict")
    if report.collision_free:
        collision = "[green]collision-free[/green]"
    else:
        who = report.collision_obstacle if report.collision_obstacle is not None else "?"
        collision = (f"[red]collision[/red] with obstacle {who} at t = "
                     f"{report.collision_time:.2f} s (step {report.collision_step})")  # fmt: skip
    if report.feasible:
        feasible = "[green]feasible[/green]"
    else:
        feasible = (f"[red]infeasible[/red] at step {report.infeasible_step} "
                    f"(t = {report.infeasible_step * report.dt:.2f} s): "
                    f"{report.infeasible_reason}")  # fmt: skip
    table.add_row("collisions", collision)
    table.add_row("kinematics", feasible)
    table.add_row("vehicle", f"{report.vehicle_model} {report.vehicle_type}, box "
                             f"{report.box[0]:.2f} m × {report.box[1]:.2f} m")  # fmt: skip
    table.add_row("trajectory", f"{report.steps} states, dt {report.dt:g} s")
    table.add_row("scenario", str(scenario))
    verdict = "[green]accepted[/green]" if report.accepted else "[red]rejected[/red]"
    table.add_row("verdict", verdict)
    Console().print(table)
    raise typer.Exit(EXIT_ACCEPTED if report.accepted else EXIT_REJECTED)
