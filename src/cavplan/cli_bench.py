"""`cavplan bench` and `cavplan snapshots`: the commands beside `plan`."""

from __future__ import annotations

import json
import sys
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
from rich.table import Table


class BenchArgumentError(ValueError):
    """Bad --options / --cycles values (exit code 2)."""


def _parse_options(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise BenchArgumentError(
            f"--options: expected integers like 100,1000, got {text!r}"
        ) from None
    if not vals or any(v < 10 or v > 20_000 for v in vals):
        raise BenchArgumentError("--options: each value must be between 10 and 20000")
    return vals


def bench(
    target: Annotated[
        str, typer.Argument(help="planner (default): planning cycles; lateral: the NMPC")
    ] = "planner",
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    options: Annotated[
        str, typer.Option(help="comma-separated behaviour-option counts to benchmark")
    ] = "100,1000",
    cycles: Annotated[int, typer.Option(help="planning cycles per option count")] = 500,
    memory_cycles: Annotated[
        int, typer.Option(help="extra run of N cycles for peak memory and RSS growth (0: off)")
    ] = 0,
    sim_episodes: Annotated[
        int, typer.Option(help="30 s closed-loop episodes for the real-time factor (0: off)")
    ] = 3,
    every: Annotated[int, typer.Option(help="lateral: replay every N-th recorded OCP")] = 1,
    all_solvers: Annotated[
        bool, typer.Option("--all-solvers", help="lateral: also CasADi sqpmethod and fatrop")
    ] = False,
) -> None:
    """Planning-cycle time on the merge snapshot with five objects, and the floor ratio; or,
    with ``lateral``, the NMPC's solve time against IPOPT on recorded closed-loop OCPs.

    The floor, measured in the same run, evaluates s, v, a of the same candidates on the same
    grid and nothing else; floor_ratio = median over cycles of cycle time / floor time.
    """
    from cavplan import bench as bench_mod

    if target == "lateral":
        _bench_lateral(as_json, every, all_solvers)
        return
    if target != "planner":
        raise BenchArgumentError(f"unknown bench target {target!r} (planner, lateral)")

    counts = _parse_options(options)
    if not 1 <= cycles <= 1_000_000:
        raise BenchArgumentError("--cycles must be between 1 and 1000000")
    if not 0 <= memory_cycles <= 1_000_000:
        raise BenchArgumentError("--memory-cycles must be between 0 and 1000000")
    if not 0 <= sim_episodes <= 100:
        raise BenchArgumentError("--sim-episodes must be between 0 and 100")
    total = cycles * len(counts) + memory_cycles + sim_episodes
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
        disable=not sys.stderr.isatty(),
    ) as bar:
        task = bar.add_task("planning cycles", total=total)
        out = bench_mod.run(
            counts, cycles, memory_cycles, progress=lambda: bar.advance(task),
            sim_episodes=sim_episodes,
        )  # fmt: skip
    if as_json:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    table = Table(title="cavplan bench — merge snapshot, 5 objects, 10 s horizon, 0.1 s grid")
    for col in ("options", "evaluated", "behaviour", "p50 ms", "p99 ms", "cand./s", "floor ms",
                "floor ratio"):  # fmt: skip
        table.add_column(col, justify="right")
    for c in out["cases"]:
        table.add_row(
            str(c["options"]), str(c["options_evaluated"]), c["behavior"], f"{c['p50_ms']:.2f}",
            f"{c['p99_ms']:.2f}", f"{c['candidates_per_s']:,.0f}", f"{c['floor_p50_ms']:.2f}",
            f"{c['floor_ratio']:.2f}",
        )  # fmt: skip
    console = Console()
    console.print(table)
    if "memory" in out:
        m = out["memory"]
        console.print(
            f"memory: peak RSS {m['peak_rss_mb']:.1f} MiB, growth {m['rss_growth_mb']:+.2f} MiB "
            f"between cycle 1,000 and {m['memory_cycles']:,}"
        )
    if "simulation" in out:
        sim = out["simulation"]
        share = np.median([e["planning_share"] for e in sim["episodes"]])
        console.print(
            f"simulation ({sim['scenario']}): real-time factor median "
            f"{sim['real_time_factor_median']:.1f}×, min {sim['real_time_factor_min']:.1f}× "
            f"over {len(sim['episodes'])} episodes; planning {100 * share:.0f} % of the wall time"
        )
    console.print(f"machine: {out['machine']}")


def _bench_lateral(as_json: bool, every: int, all_solvers: bool) -> None:
    from cavplan.bench import machine
    from cavplan.bench_lateral import collect_problems, run_lateral
    from cavplan.control.nmpc import NmpcParams

    if not 1 <= every <= 1000:
        raise BenchArgumentError("--every must be between 1 and 1000")
    console = Console(stderr=True)
    if sys.stderr.isatty():
        console.print("recording the OCPs of 4 closed-loop episodes …")
    problems = collect_problems(every=every)
    with Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(), console=console, transient=True, disable=not sys.stderr.isatty(),
    ) as bar:  # fmt: skip
        task = bar.add_task("OCP solves", total=len(problems))
        out = run_lateral(problems, NmpcParams(), all_solvers, lambda: bar.advance(task))
    out["machine"] = machine()
    if as_json:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    table = Table(title=f"cavplan bench lateral — {out['problems']} recorded OCPs, "
                        f"N = {out['horizon_steps']}, Δt = {out['dt']} s")  # fmt: skip
    for col in ("solver", "p50 ms", "p99 ms", "max ms", "iterations (mean/max)", "failed"):
        table.add_column(col, justify="right")
    for name in ("al-gn", "ipopt", "sqpmethod", "fatrop"):
        if name in out:
            r = out[name]
            table.add_row(name, f"{r['p50_ms']:.2f}", f"{r['p99_ms']:.2f}", f"{r['max_ms']:.2f}",
                          f"{r['iterations_mean']:.1f} / {r['iterations_max']}",
                          str(r["failed"]))  # fmt: skip
    out_console = Console()
    out_console.print(table)
    out_console.print(
        f"IPOPT (tol 1e-8) / al-gn median time: {out['ipopt_ratio']:.1f}×; cost of al-gn "
        f"relative to IPOPT: median {100 * out['cost_rel_diff']:+.3f} %, p95 "
        f"{100 * out['cost_rel_diff_p95']:+.3f} %, max {100 * out['cost_rel_diff_max']:+.3f} % "
        f"({out['compared']} compared); largest constraint violation "
        f"{out['max_violation']:.4f}"
    )
    out_console.print(f"machine: {out['machine']}")


def snapshots() -> None:
    """List the shipped planning snapshots (use them as builtin:NAME)."""
    from cavplan.io.snapshot import BUILTIN_SNAPSHOTS, load_snapshot

    table = Table(title="shipped snapshots")
    table.add_column("name")
    table.add_column("description")
    for name, path in sorted(BUILTIN_SNAPSHOTS.items()):
        table.add_row(f"builtin:{name}", load_snapshot(path).description or "")
    Console().print(table)
