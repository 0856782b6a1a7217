"""`cavplan bench` and `cavplan snapshots`: the commands beside `plan`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from cavplan.cli.util import UsageError, endpoint_error, progress_bar


def _parse_options(
    text: str, name: str = "--options", example: str = "100,1000", hi: int = 20_000
) -> tuple[int, ...]:
    """Comma-separated integers, each between 10 and ``hi`` (UsageError otherwise)."""
    try:
        vals = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"{name}: expected integers like {example}, got {text!r}") from None
    if not vals or any(v < 10 or v > hi for v in vals):
        raise UsageError(f"{name}: each value must be between 10 and {hi}")
    return vals


TARGETS = ("planner", "lateral", "link", "peers", "campaign")


def _campaign_options(workers: str, planners: str) -> tuple[tuple[int, ...], tuple[str, ...]]:
    """--workers (distinct counts, 1–256) and --planners (known, each once) of the campaign
    target."""
    from cavplan.studies.campaign import PLANNERS

    try:
        counts = tuple(int(x) for x in workers.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--workers: expected integers like 1,2, got {workers!r}"
                                 ) from None  # fmt: skip
    if not counts or any(not 1 <= c <= 256 for c in counts) or len(set(counts)) < len(counts):
        raise UsageError("--workers: distinct worker counts between 1 and 256")
    names = tuple(p.strip() for p in planners.split(",") if p.strip())
    bad = [p for p in names if p not in PLANNERS]
    if not names or bad or len(set(names)) < len(names):
        raise UsageError(f"--planners: each once, of {', '.join(PLANNERS)} (got "
                                 f"{planners!r})")  # fmt: skip
    return counts, names


def bench(
    target: Annotated[
        str,
        typer.Argument(
            help="planner (default): planning cycles; lateral: the NMPC; link: V2X; peers: "
            "candidate throughput against frenetix and the CommonRoad reactive planner; "
            "campaign: campaign jobs/min on 1 and 2 workers"
        ),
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
    asn1: Annotated[
        Path | None, typer.Option(help="link: ASN.1 directory of the ETSI CPM (CPM timings)")
    ] = None,
    endpoint: Annotated[
        str, typer.Option(help="link: loopback Zenoh endpoint for the latency run")
    ] = "tcp/127.0.0.1:7448",
    messages: Annotated[int, typer.Option(help="link: messages of the latency run")] = 2000,
    fault_seeds: Annotated[
        int, typer.Option(help="link: episodes per MEC fault class for the reaction (0: off)")
    ] = 3,
    flood_rates: Annotated[
        str,
        typer.Option(
            help="link: comma-separated flood rates [1/s] on the vehicle's input, "
            "'max': as fast as one publisher can, 0: none ('' : no flood run)"
        ),
    ] = "0,20000,50000,max",
    candidates: Annotated[
        str, typer.Option(help="peers: comma-separated candidate counts")
    ] = "1000,10000",
    repeats: Annotated[int, typer.Option(help="peers: timed runs per side (median)")] = 7,
    episodes: Annotated[
        int, typer.Option(help="campaign: episodes per worker count (each once per planner)")
    ] = 20,
    workers: Annotated[
        str, typer.Option(help="campaign: comma-separated worker counts (the first is the base)")
    ] = "1,2",
    planners: Annotated[
        str, typer.Option(help="campaign: comma-separated planners")
    ] = "full,oracle,creeper",
) -> None:
    """Planning-cycle time on the merge snapshot with five objects, and the floor ratio; with
    ``lateral``, the NMPC's solve time against IPOPT on recorded closed-loop OCPs; with
    ``link``, the V2X path: Zenoh one-way latency between two processes on loopback, L_ext
    encode + decode (native, CPM with --asn1), sign/verify, fall-back reaction to MEC faults;
    with ``peers``, candidates/s of cavplan's kernels and of frenetix (C++) and the CommonRoad
    reactive planner on the same sampling problem (``pip install cavplan[peers]``); with
    ``campaign``, campaign jobs per minute on a LocalCluster of 1 and of 2 workers (the same
    episodes, after a warm-up job on every worker) and the speed-up.

    The floor, measured in the same run, evaluates s, v, a of the same candidates on the same
    grid and nothing else; floor_ratio = median over cycles of cycle time / floor time.
    """
    from cavplan.bench import planning as bench_mod

    if target not in TARGETS:
        raise UsageError(f"unknown bench target {target!r} ({', '.join(TARGETS)})")
    # every option is checked whichever target runs: a bad value is never ignored silently
    counts = _parse_options(options)
    peer_counts = _parse_options(candidates, "--candidates", "1000,10000", 100_000)
    for option, value, lo, hi in (
        ("--cycles", cycles, 1, 1_000_000), ("--memory-cycles", memory_cycles, 0, 1_000_000),
        ("--sim-episodes", sim_episodes, 0, 100), ("--every", every, 1, 1000),
        ("--messages", messages, 100, 100_000), ("--fault-seeds", fault_seeds, 0, 100),
        ("--repeats", repeats, 1, 1000), ("--episodes", episodes, 1, 10_000),
    ):  # fmt: skip
        if not lo <= value <= hi:
            raise UsageError(f"{option} must be between {lo} and {hi}")
    host = endpoint.split("/")[-1].rsplit(":", 1)[0].strip("[]")
    if host not in ("127.0.0.1", "::1", "localhost"):
        raise UsageError("--endpoint must be a loopback address (127.0.0.1 or ::1)")
    if (why := endpoint_error(endpoint, parse=target == "link")) is not None:
        raise UsageError(f"--endpoint: {why}")
    worker_counts, planner_names = _campaign_options(workers, planners)
    flood = _flood_rates(flood_rates)
    if target == "campaign":
        _bench_campaign(as_json, episodes, worker_counts, planner_names)
        return
    if target == "lateral":
        _bench_lateral(as_json, every, all_solvers)
        return
    if target == "link":
        _bench_link(as_json, asn1, endpoint, messages, fault_seeds, flood)
        return
    if target == "peers":
        _bench_peers(as_json, peer_counts, repeats)
        return
    total = cycles * len(counts) + memory_cycles + sim_episodes
    with progress_bar() as bar:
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


def _flood_rates(text: str) -> tuple[float | None, ...]:
    """``--flood-rates``: numbers ≥ 0 and 'max' (None), comma-separated; '' for none."""
    rates: list[float | None] = []
    for item in (x.strip() for x in text.split(",") if x.strip()):
        try:
            rate = None if item == "max" else float(item)
        except ValueError:
            rate = -1.0
        if rate is not None and not 0 <= rate <= 1e7:
            raise UsageError(f"--flood-rates: {item!r} is not 'max' or a rate "
                                     "between 0 and 1e7 per second")  # fmt: skip
        rates.append(rate)
    return tuple(rates)


def _bench_link(as_json: bool, asn1: Path | None, endpoint: str, messages: int, seeds: int,
                flood: tuple[float | None, ...] = ()) -> None:  # fmt: skip
    from cavplan.bench import link as bl
    from cavplan.studies.metadata import machine
    from cavplan.v2x.codec import CodecError
    from cavplan.v2x.link import LinkError

    console = Console(stderr=True)
    with progress_bar(console) as bar:
        task = bar.add_task("link benchmark", total=3 + seeds * len(bl.FAULTS) + len(flood))
        try:
            out = {"encoding": bl.encoding_times(asn1)}
        except CodecError as exc:
            raise UsageError(f"--asn1: {exc}") from None
        bar.advance(task)
        out["signature"] = bl.signature_times()
        bar.advance(task)
        try:
            out["zenoh_latency"] = bl.zenoh_latency(endpoint, n=messages)
        except LinkError as exc:
            raise UsageError(f"--endpoint: {exc}") from None
        bar.advance(task)
        out["fallback"] = (
            bl.fallback_reaction(range(seeds), progress=lambda: bar.advance(task)) if seeds else {}
        )
        try:
            out["flood"] = (bl.flood_absorption(endpoint, flood,
                                                progress=lambda: bar.advance(task))
                            if flood else None)  # fmt: skip
        except LinkError as exc:
            raise UsageError(f"flood run: {exc}") from None
    z, enc, sig = out["zenoh_latency"], out["encoding"], out["signature"]
    out.update(
        zenoh_p50_us=z.get("p50_us"), zenoh_p99_us=z.get("p99_us"),
        native_encode_decode_ms_60=enc["native"]["encode_decode_ms"],
        cpm_encode_decode_ms_60=enc.get("cpm", {}).get("encode_decode_ms"),
        sign_us=sig["sign_us"], verify_us=sig["verify_us"],
        fallback_reaction_s_max=max(
            (f["reaction_s_max"] for f in out["fallback"].values() if f["reaction_s_max"]),
            default=None,
        ),
        flood_absorbed_per_s=(out["flood"] or {}).get("absorbed_per_s"),
        machine=machine(),
    )  # fmt: skip
    if as_json:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    table = Table(title="cavplan bench link", show_header=False, title_justify="left")
    table.add_row(
        "Zenoh one-way latency (2 processes, loopback)",
        f"p50 {z.get('p50_us', float('nan')):.0f} µs, p99 "
        f"{z.get('p99_us', float('nan')):.0f} µs ({z.get('message_bytes', 0)} B)",
    )
    for name, e in enc.items():
        table.add_row(
            f"encode + decode, 60 objects ({name})",
            f"{e['encode_decode_ms']:.2f} ms ({e['bytes']} B)",
        )
    table.add_row("ECDSA P-256 sign / verify", f"{sig['sign_us']:.0f} / {sig['verify_us']:.0f} µs")
    for fault, f in out["fallback"].items():
        r = f["reaction_s_max"]
        table.add_row(
            f"fall-back after MEC fault: {fault}",
            "not engaged" if r is None else f"≤ {r:.1f} s ({f['collisions']} coll.)",
        )
    for row in (out["flood"] or {}).get("rates", []):
        name = (
            "none" if row["rate"] == 0 else "max" if row["rate"] is None else f"{row['rate']:g}/s"
        )
        got = (
            ""
            if row["rate"] == 0
            else (f"{row['sent_per_s']:,.0f}/s sent, {row['received_per_s']:,.0f}/s reached it, ")
        )
        table.add_row(
            f"vehicle under a flood on P/cav/in ({name})",
            f"{got}planning cycle p99 {row['cycle_p99_ms']:.0f} ms of "
            f"{out['flood']['deadline_ms']:.0f} ms: {'kept' if row['kept'] else 'missed'}"
            + ("" if row["completed"] else f" ({row['error']})"),
        )  # fmt: skip
    if out["flood"]:
        a = out["flood"]["absorbed_per_s"]
        table.add_row("flood the vehicle absorbs, cycle kept",
                      "none" if a is None else f"{a:,.0f} messages/s")  # fmt: skip
    console = Console()
    console.print(table)
    console.print(f"machine: {out['machine']}")


def _bench_peers(as_json: bool, counts: tuple[int, ...], repeats: int) -> None:
    from cavplan.bench import peers as bp

    with progress_bar() as bar:
        task = bar.add_task("peer benchmark", total=3 * len(counts))
        out = bp.run(counts, repeats, progress=lambda: bar.advance(task))
    if as_json:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    p = out["problem"]
    table = Table(title=f"cavplan bench peers — quartic/quintic lon + quintic lat, t_f "
                        f"{p['end_times_s'][0]:g}–{p['end_times_s'][-1]:g} s, "
                        f"{p['grid_points']} grid points (Δt = {p['dt_s']} s)")  # fmt: skip
    for col in ("candidates", "side", "version", "median ms", "cand./s", "feasible", "differ",
                "cavplan ×"):  # fmt: skip
        table.add_column(col, justify="right")
    for c in out["cases"]:
        for side in ("cavplan", "frenetix", "frenetix_concurrent", "commonroad_rp"):
            e = c[side]
            if not e["available"]:
                table.add_row(str(c["candidates"]), side, e.get("version") or "–",
                              f"unavailable: {e['reason']}", "", "", "", "")  # fmt: skip
                continue
            ratio = c["ratios"].get(side)
            table.add_row(
                f"{e['candidates']:,}", side, e.get("version") or "–",
                f"{1e3 * e['median_s']:.2f}", f"{e['candidates_per_s']:,.0f}",
                f"{e['feasible']:,}", "" if "disagree" not in e else str(e["disagree"]),
                "" if ratio is None else f"{ratio:.1f}",
            )  # fmt: skip
    console = Console()
    console.print(table)
    if out["ratio"] is not None:
        console.print(
            f"cavplan / frenetix (1 thread) at {out['cases'][-1]['candidates']:,} candidates: "
            f"{out['ratio']:.1f}× (target ≥ {out['target_ratio']}×)"
        )
    console.print(f"machine: {out['machine']}")


def _bench_campaign(as_json: bool, episodes: int, workers: tuple[int, ...],
                    planners: tuple[str, ...]) -> None:  # fmt: skip
    from cavplan.bench import campaign as bc

    with progress_bar() as bar:
        task = bar.add_task("campaign jobs", total=episodes * len(planners) * len(workers))
        out = bc.run(episodes, workers, planners, progress=lambda: bar.advance(task))
    if as_json:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    table = Table(title=f"cavplan bench campaign — {episodes} episodes × "
                        f"{', '.join(planners)}, code {out['code']}")  # fmt: skip
    for col in ("workers", "jobs", "wall s", "jobs/min", "utilisation", "speed-up"):
        table.add_column(col, justify="right")
    for c in out["cases"]:
        table.add_row(str(c["workers"]), str(c["jobs"]), f"{c['wall_s']:.1f}",
                      f"{c['jobs_per_min']:.1f}", f"{100 * c['utilisation']:.0f} %",
                      f"{c['speedup']:.2f}×")  # fmt: skip
    console = Console()
    console.print(table)
    if out["speedup"] is not None:
        console.print(
            f"{out['cases'][-1]['workers']} workers over {out['cases'][0]['workers']}: "
            f"{out['speedup']:.2f}× (target ≥ {out['target_speedup']}× for 2 over 1)"
        )
    console.print(f"machine: {out['machine']}")


def _bench_lateral(as_json: bool, every: int, all_solvers: bool) -> None:
    from cavplan.bench.lateral import collect_problems, run_lateral
    from cavplan.control.nmpc import NmpcParams
    from cavplan.studies.metadata import machine

    console = Console(stderr=True)
    if sys.stderr.isatty():
        console.print("recording the OCPs of 4 closed-loop episodes …")
    problems = collect_problems(every=every)
    with progress_bar(console) as bar:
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


def snapshots(
    as_json: Annotated[
        bool, typer.Option("--json", help="print [{name, description, path}] as JSON")
    ] = False,
) -> None:
    """List the shipped planning snapshots (use them as builtin:NAME)."""
    from cavplan.planning.snapshot import BUILTIN_SNAPSHOTS, load_snapshot

    if as_json:
        items = [
            {"name": f"builtin:{name}", "description": load_snapshot(path).description or "",
             "path": str(path)}
            for name, path in sorted(BUILTIN_SNAPSHOTS.items())
        ]  # fmt: skip
        sys.stdout.write(json.dumps(items, indent=1) + "\n")
        return
    table = Table(title="shipped snapshots")
    table.add_column("name")
    table.add_column("description")
    for name, path in sorted(BUILTIN_SNAPSHOTS.items()):
        table.add_row(f"builtin:{name}", load_snapshot(path).description or "")
    Console().print(table)
