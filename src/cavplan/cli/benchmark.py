"""``cavplan benchmark real``: the real-junction benchmark (:mod:`cavplan.bench.real`) — every
qualifying route of every map of a folder in closed loop, a table, JSON and ``report.html``
with the picture of each route (``cavplan map show --plot``)."""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from cavplan.cli.util import UsageError

benchmark_app = typer.Typer(help="Benchmarks of the planner's behaviour on real maps.")

COLUMNS = (("route", "route"), ("traffic", "traffic"), ("episodes", "n"), ("merged", "merged"),
           ("collisions_cav", "coll. CAV"), ("collisions_recorded_driver", "coll. rec."),
           ("t_pga_mean", "t_PGA [s]"), ("min_d_lane", "d_Lane min [m]"),
           ("max_abs_jerk", "|jerk| max"), ("yield_to_merge", "yield→merge [m]"),
           ("horizon", "T_pred [s]"), ("infra_fov", "infra view [m]"),
           ("drivability", "drivability"))  # fmt: skip


def _cell(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def _picture(row: dict, out: Path) -> str | None:
    """The route's picture (``map show --plot``) in ``out``; its file name, or None."""
    from cavplan.maps.any_map import read_lane_graph, route_junction
    from cavplan.viz.map_plot import plot_junction

    if row.get("kind") != "lanelet2" or not row.get("loaded"):
        return None
    a, b = (int(v) for v in row["route"].split())
    name = f"{Path(row['file']).stem}_{a}_{b}.png".replace("-", "m")
    try:
        graph = read_lane_graph(row["file"])
        j, rep = route_junction(graph, a, b)
        plot_junction(graph, j, rep, out / name)
    except Exception:  # the picture is a courtesy: the row stands without it
        return None
    return name


def _report(rows: list[dict], out: Path, command: str) -> Path:
    body = [f"<h1>cavplan real-junction benchmark</h1><p><code>{html.escape(command)}</code></p>",
            "<table border=1 cellspacing=0 cellpadding=3><tr><th>file</th>"]  # fmt: skip
    body += [f"<th>{html.escape(h)}</th>" for _, h in COLUMNS] + ["<th>note</th></tr>"]
    for r in rows:
        cells = [html.escape(Path(r["file"]).name)] + [html.escape(_cell(r.get(k))) for k, _ in
                                                       COLUMNS]  # fmt: skip
        note = html.escape(r.get("error", ""))
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + f"<td>{note}</td></tr>")
    body.append("</table>")
    for r in rows:
        if r.get("picture"):
            body.append(f"<h3>{html.escape(Path(r['file']).name)} {html.escape(r['route'])}"
                        f"</h3><img src='{html.escape(r['picture'])}' width=640>")  # fmt: skip
    page = out / "report.html"
    page.write_text("<html><body>" + "\n".join(body) + "</body></html>", encoding="utf-8")
    return page


@benchmark_app.command("real")
def real(
    maps: Annotated[
        Path | None,
        typer.Option(
            help="folder of Lanelet2 OSM / CommonRoad XML maps (default: the maps "
            "shipped with cavplan)"
        ),  # fmt: skip
    ] = None,
    seeds: Annotated[int, typer.Option(min=1, max=1000, help="seeds per scenario")] = 1,
    scenarios: Annotated[
        str,
        typer.Option(
            help="built-in scenarios for Lanelet2 routes (comma-separated; a route whose "
            "priority road has more lanes in the target lane's direction also runs 'beside' "
            "and 'cut_in')"
        ),
    ] = "no_traffic,gap,behind,stop",
    workers: Annotated[int, typer.Option(min=0, max=64, help="processes (0: one per core)")] = 0,
    out: Annotated[Path, typer.Option(help="folder for report.html, rows.json, pictures")] = (
        Path("runs/benchmark-real")
    ),
    as_json: Annotated[bool, typer.Option("--json", help="print the rows as JSON")] = False,
) -> None:
    """Every qualifying yield-then-merge route of every map in --maps, in closed loop: Lanelet2
    routes through the built-in scenarios (IDM traffic; with a parallel lane also 'beside' and
    'cut_in'), CommonRoad planning problems with their
    recorded traffic replayed; per route loaded, merged, collisions by attribution, t_PGA, min
    d_Lane, max |jerk|, the drivability checker's verdict. Writes OUT/report.html (with each
    route's picture) and OUT/rows.json."""
    import sys

    from cavplan.bench.real import PACKAGE_MAPS, map_files, route_tasks, run_benchmark
    from cavplan.sim.scenario import BUILTIN

    folder = maps or PACKAGE_MAPS
    if not folder.is_dir():
        raise UsageError(f"--maps {folder}: not a folder")
    names = tuple(s.strip() for s in scenarios.split(",") if s.strip())
    unknown = [n for n in names if n not in BUILTIN]
    if unknown or not names:
        raise UsageError(f"--scenarios: unknown {', '.join(unknown) or '(none)'}; "
                                      f"known: {', '.join(BUILTIN)}")  # fmt: skip
    files = map_files(folder)
    if not files:
        raise UsageError(f"--maps {folder}: no .osm or .xml files")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: not a folder")
    out.mkdir(parents=True, exist_ok=True)
    err = Console(stderr=True)
    tasks, failed = route_tasks(files)
    err.print(f"{len(files)} map files, {len(tasks)} routes; {len(failed)} files not read")

    def progress(done, total, row):
        state = "ok" if row.get("loaded") else f"not loaded: {row.get('error', '')}"
        err.print(f"[{done}/{total}] {Path(row['file']).name} {row['route']}: {state}")

    rows = run_benchmark(tasks, seeds, names, workers or None, progress) + failed
    for r in rows:
        r["picture"] = _picture(r, out)
    (out / "rows.json").write_text(json.dumps(rows, indent=2), encoding="utf-8")
    page = _report(rows, out, " ".join(["cavplan", *sys.argv[1:]]))
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    t = Table(title=f"real-junction benchmark — {len(rows)} routes")
    t.add_column("file")
    for _, head in COLUMNS:
        t.add_column(head)
    for r in rows:
        cells = [_cell(r.get(k)) for k, _ in COLUMNS]
        if not r.get("loaded"):
            cells[-1] = r.get("error", "")
        t.add_row(Path(r["file"]).name, *cells)
    c = Console(soft_wrap=True)
    c.print(t)
    c.print(f"report: {page}")
