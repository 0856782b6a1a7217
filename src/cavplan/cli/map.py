"""``cavplan map`` (export the built-in junction, show what cavplan understood of a route) and
``cavplan junctions`` (every yield route of a map, and which qualify): users' Lanelet2 and
CommonRoad maps."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cavplan.cli.simulate import parse_origin as _origin
from cavplan.cli.util import UsageError

map_app = typer.Typer(
    help="Maps: export the built-in junction, show what cavplan reads of a route."
)

CoordinatesOpt = Annotated[
    str,
    typer.Option(
        help="Lanelet2: 'latlon' (lat/lon around --origin or the first node), 'local' (the "
        "nodes' local_x/local_y tags) or 'auto' (local if every node has them and no --origin)"
    ),
]
OriginOpt = Annotated[
    str | None,
    typer.Option(help="Lanelet2: LAT,LON of the projection origin (default: the first node)"),
]


@map_app.command("export")
def export(
    out: Annotated[Path, typer.Argument(help="OSM file to write")],
    origin: Annotated[str, typer.Option(help="LAT,LON of the local origin (x = y = 0)")] = (
        "49.0,8.4"
    ),
) -> None:
    """Write the built-in junction as a Lanelet2 map (lanelets, right_of_way with its stop line,
    the house as a building) and print the route to pass to `cavplan simulate --map`."""
    from cavplan.maps.errors import MapError
    from cavplan.maps.lanelet2_export import export_lanelet2
    from cavplan.road.junction import load_builtin

    lat_lon = _origin(origin)
    if out.exists() and out.is_dir():
        raise UsageError(f"{out} is a directory")
    try:
        ids = export_lanelet2(load_builtin("occluded_yield_junction"), out, lat_lon)
    except (MapError, OSError, RuntimeError) as e:
        raise UsageError(f"cannot write {out}: {e}") from None
    Console(soft_wrap=True).print(
        f"wrote {out}; run it with: cavplan simulate --map {out} --route {ids['ego']} "
        f"{ids['main_east']} --origin {origin}"
    )


def _graph(map_file: Path, origin: str | None, coordinates: str):
    from cavplan.maps.any_map import read_lane_graph
    from cavplan.maps.errors import MapError

    try:
        return read_lane_graph(map_file, _origin(origin) if origin else None, coordinates)
    except MapError as e:
        raise UsageError(str(e)) from None


@map_app.command("show")
def show(
    map_file: Annotated[Path, typer.Argument(help="Lanelet2 OSM or CommonRoad XML file")],
    route: Annotated[tuple[int, int], typer.Option(help="FROM_ID TO_ID (lanelet ids)")],
    origin: OriginOpt = None,
    coordinates: CoordinatesOpt = "auto",
    plot: Annotated[
        Path | None,
        typer.Option(help="draw the route, yield line, lanes, FOV, sight and occluders"),
    ] = None,
) -> None:
    """The junction cavplan derives from a route of a map: yield line, merge point, PGA, speed
    limit, lanes and occluders, and what it assumed where the map says nothing."""
    from cavplan.maps.any_map import route_junction
    from cavplan.maps.errors import MapError

    graph = _graph(map_file, origin, coordinates)
    try:
        j, rep = route_junction(graph, route[0], route[1])
    except MapError as e:
        raise UsageError(str(e)) from None
    c = Console(soft_wrap=True)
    m = rep.merge
    c.print(f"route {' → '.join(str(i) for i in m.route)}")
    c.print(f"yield lanelet {m.route[m.i_yield]} ({m.rule.kind} {m.rule.id or ''}), "
            f"{len(m.interior)} junction-interior lanelet(s), merge lanelet "
            f"{m.route[m.i_merge]}, priority lane from lanelet {m.feeder}")  # fmt: skip
    c.print(f"route length {j.ego_route.length:.2f} m; yield line at s = {j.s_stop:.2f} m "
            f"({rep.stop_source}), merge point {j.s_exit:.2f} m, PGA {j.s_pga:.2f} m; "
            f"v_sl {rep.speed_kmh:.0f} km/h ({rep.speed_source})")  # fmt: skip
    c.print(f"target lane {j.target_lane.centre.length:.1f} m × {j.target_lane.width:.2f} m, "
            f"opposite lane {j.opposite_lane.centre.length:.1f} m; curve radius "
            f"{min(j.params.turn_radius, j.params.s_curve_radius):.1f} m; occluders "
            f"{j.house.area:.0f} m²")  # fmt: skip
    for note in rep.notes:
        c.print(f"note: {note}")
    if plot is not None:
        from cavplan.viz.map_plot import plot_junction, sight_distance

        if plot.exists() and plot.is_dir():
            raise UsageError(f"--plot {plot} is a directory")
        try:
            plot_junction(graph, j, rep, plot)
        except (OSError, ValueError) as e:
            raise UsageError(f"--plot {plot}: {e}") from None
        c.print(f"sight distance from the yield line {sight_distance(j):.0f} m; wrote {plot}")


def _route_row(graph, r) -> dict:
    """One yield route as JSON-able values (its junction built where it qualifies)."""
    from cavplan.config import PlannerConfig
    from cavplan.context.horizon import horizon_config
    from cavplan.maps.build import junction_of
    from cavplan.maps.errors import MapError

    row = {"from": r.route[0], "to": r.route[-1], "yield_lanelet": r.yield_id,
           "route": list(r.route), "qualifies": r.merge is not None, "reason": r.reason,
           "message": r.message}  # fmt: skip
    if r.merge is None:
        return row
    m = r.merge
    try:
        j, rep = junction_of(graph, m)
    except (MapError, ValueError) as e:
        row.update(qualifies=False, reason="geometry", message=str(e))
        return row
    try:
        horizon_config(j, PlannerConfig())
    except ValueError as e:
        row.update(qualifies=False, reason="horizon", message=f"{graph.source}: {e}")
        return row
    stop = j.ego_route.point_at([j.s_stop])[0]
    merge = j.ego_route.point_at([j.s_exit])[0]
    row.update(
        merge_lanelet=m.route[m.i_merge], interior=list(m.interior), feeder=m.feeder,
        yield_line={"s": j.s_stop, "x": float(stop[0]), "y": float(stop[1]),
                    "source": rep.stop_source},
        merge_point={"s": j.s_exit, "x": float(merge[0]), "y": float(merge[1])},
        target_lane_length=float(j.ego_to_target(j.s_exit)),
        map_target_length=float(sum(graph[i].length for i in m.target_chain)),
        speed_limit_kmh=rep.speed_kmh, speed_source=rep.speed_source, notes=list(rep.notes),
    )  # fmt: skip
    return row


def junctions(
    maps: Annotated[list[Path], typer.Argument(help="Lanelet2 OSM or CommonRoad XML files")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON instead of tables")] = False,
    origin: OriginOpt = None,
    coordinates: CoordinatesOpt = "auto",
) -> None:
    """Every yield route of each map: the yield-then-merge routes cavplan plans on (from/to
    ids to pass to --route, yield line, merge point, target-lane length, speed limit) and,
    for the others, why they do not qualify (a crossing, an all-way stop, a traffic light, …)."""
    from cavplan.maps.yield_junctions import yield_routes

    out = []
    for path in maps:
        graph = _graph(path, origin, coordinates)
        out.append({"file": str(path), "lanelets": len(graph.lanelets),
                    "rules": len(graph.rules), "notes": list(graph.notes),
                    "routes": [_route_row(graph, r) for r in yield_routes(graph)]})  # fmt: skip
    if as_json:
        typer.echo(json.dumps(out, indent=2))
        return
    c = Console(soft_wrap=True)
    for f in out:
        good = [r for r in f["routes"] if r["qualifies"]]
        t = Table(title=f"{f['file']}: {len(good)} of {len(f['routes'])} yield routes qualify "
                  f"({f['lanelets']} lanelets, {f['rules']} yield rules)")  # fmt: skip
        cols = ("--route", "yield", "interior", "merge", "yield → merge [m]",
                "merge point x, y [m]", "target lane [m]", "v_sl [km/h]", "status")  # fmt: skip
        for col in cols:
            t.add_column(col)
        for r in f["routes"]:
            if r["qualifies"]:
                t.add_row(f"{r['from']} {r['to']}", str(r["yield_lanelet"]),
                          str(len(r["interior"])), str(r["merge_lanelet"]),
                          f"{r['merge_point']['s'] - r['yield_line']['s']:.1f}",
                          f"{r['merge_point']['x']:.1f}, {r['merge_point']['y']:.1f}",
                          f"{r['target_lane_length']:.0f}", f"{r['speed_limit_kmh']:.0f}",
                          "ok")  # fmt: skip
            else:
                t.add_row(f"{r['from']} {r['to']}", str(r["yield_lanelet"]), "", "", "", "",
                          "", "", f"{r['reason']}: {r['message'].split(': ', 1)[-1]}")  # fmt: skip
        c.print(t)
        for note in f["notes"]:
            c.print(f"note: {note}")
