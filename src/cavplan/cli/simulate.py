"""`cavplan simulate` and `cavplan scenarios`: the closed-loop simulation's commands."""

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

from cavplan.cli.util import (
    LOG,
    UsageError,
    endpoint_error,
    make_out_dir,
    missing_extra,
    progress_bar,
)

DEFAULT_SIM_ENDPOINT = "tcp/127.0.0.1:7447"  # where `cavplan mec` connects by default


def _fmt(v, digits: int = 2) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def _parse_animate(text: str, names: list[str], seeds: list[int]) -> tuple[str, int] | None:
    if text == "none":
        return None
    if text == "auto":
        for pref in ("gap", "turn_off", "behind", "stop"):
            if pref in names:
                return pref, seeds[0]
        return names[0], seeds[0]
    name, _, seed = text.partition("@")
    if name not in names:
        raise UsageError(f"--animate: scenario '{name}' is not in this run")
    try:
        s = int(seed) if seed else seeds[0]
    except ValueError:
        raise UsageError(f"--animate: bad seed '{seed}'") from None
    if s not in seeds:
        raise UsageError(f"--animate: seed {s} is not in this run")
    return name, s


def _check_parameters(text: str) -> None:
    """A scenario parameter given twice in NAME:key=value,... (the last would win silently)."""
    keys = [item.partition("=")[0].strip() for item in text.partition(":")[2].split(",")]
    twice = sorted({k for k in keys if k and keys.count(k) > 1})
    if twice:
        raise UsageError(f"scenario {text!r}: parameter {', '.join(twice)} given "
                                      "twice")  # fmt: skip


def parse_origin(text: str) -> tuple[float, float]:
    """--origin LAT,LON [deg] of a map's projection."""
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--origin must be LAT,LON, not {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise UsageError(f"--origin {text!r} is not a latitude, longitude")
    return lat, lon


def _map_junction(map_file: Path | None, route: tuple[int, int] | None, origin: str | None,
                  coordinates: str = "auto"):  # fmt: skip
    """The junction of --map/--route/--origin/--coordinates (None: the built-in one), the
    simulated infrastructure's view as long as the merge needs
    (:func:`cavplan.context.horizon.needed_sight`, at least 85 m); notes on stderr."""
    if map_file is None:
        if route is not None or origin is not None:
            raise UsageError("--route and --origin need --map")
        return None
    if route is None:
        raise UsageError("--map needs --route FROM_ID TO_ID")
    lat_lon = None if origin is None else parse_origin(origin)
    from cavplan.maps.any_map import route_junction
    from cavplan.maps.lanelet2 import MapError, read_lanelet2
    from cavplan.sim.infrastructure_view import with_needed_view

    try:
        graph = read_lanelet2(map_file, lat_lon, coordinates)
        j, report = with_needed_view(
            lambda fov: route_junction(graph, route[0], route[1], infra_fov_length=fov)
        )
    except (MapError, ValueError) as e:
        raise UsageError(f"--map: {e}") from None
    err = Console(stderr=True, soft_wrap=True)
    for note in report.notes:
        err.print(f"--map: {note}")
    fov = j.params.infra_fov_length
    err.print(f"--map: v_sl {report.speed_kmh:.0f} km/h ({report.speed_source}); the "
              f"infrastructure sees {fov:.0f} m up the priority road")  # fmt: skip
    return j


def _commonroad_case(path: Path, problem: int | None, traffic: str | None):
    """The CommonRoad case of --commonroad/--problem and its cavplan scenario with --traffic
    (None: replay if the file has recorded traffic, else idm); one-line errors."""
    from cavplan.maps.commonroad import (
        MapError,
        case_from_scenario,
        find_planning_problem,
        read_scenario,
    )
    from cavplan.sim.commonroad_traffic import case_scenario
    from cavplan.sim.infrastructure_view import with_needed_view

    try:
        scenario, pps = read_scenario(path)  # (read once: the view may need a second build)
        pp = find_planning_problem(pps, problem, path)
        case = with_needed_view(
            lambda fov: case_from_scenario(scenario, pp, source=path, infra_fov_length=fov)
        )
        return case, [case_scenario(case, traffic)]
    except (MapError, ValueError) as e:
        raise UsageError(f"--commonroad: {e}") from None


def _with_parallel_lanes(scns, junction, default_suite: bool):
    """(scenarios, names): ``scns`` and, when they are the default suite and the junction has
    a parallel lane, the scenarios of one (:data:`cavplan.sim.scenario.PARALLEL`, IDM traffic
    only); a scenario with a vehicle on a lane the junction does not have (or on a parallel
    lane under SUMO) is a one-line error."""
    from cavplan.sim.scenario import PARALLEL, check_lanes

    parallel = () if junction is None else junction.parallel_lanes
    if default_suite and parallel and all(s.traffic == "idm" for s in scns):
        scns = [*scns, *PARALLEL.values()]
    lanes = ("target", "opposite", *(ln.name for ln in parallel))
    for s in scns:
        try:
            check_lanes(s, lanes)
        except ValueError as e:
            raise UsageError(str(e)) from None
        if s.traffic == "sumo" and any(v.lane.startswith("parallel") for v in s.vehicles):
            raise UsageError(f"scenario '{s.name}': traffic 'sumo' drives the "
                                          "target and opposite lanes only")  # fmt: skip
    return scns, [s.name for s in scns]


def _traffic_line(case, scn) -> str:
    """What drives the main road of a --commonroad run, and what was left out (one line)."""
    off = len(case.scenario.dynamic_obstacles) - len(case.recorded)  # (all on them recorded)
    out = f"{off} obstacle{'s' if off != 1 else ''} off the main road and the approach left out"
    approach = sum(r.lane == "minor" for r in case.recorded)  # on the CAV's approach
    if scn.traffic == "replay":
        return (
            f"--commonroad: planning problem {case.planning_problem_id}, traffic replay: "
            f"{len(scn.recorded)} recorded vehicles replayed (non-reactive; {approach} on the "
            f"CAV's approach), {out}"
        )
    dropped = len(case.recorded) - approach - len(case.vehicles)  # (stopping before the merge)
    return (
        f"--commonroad: planning problem {case.planning_problem_id}, traffic {scn.traffic}: "
        f"{len(scn.vehicles)} vehicles re-created from their recordings, {out}"
        + (f", {dropped} stopping before the merge point left out" if dropped else "")
        + (f", {approach} on the CAV's approach left out (replayed only)" if approach else "")
    )


def _check_asn1(asn1: Path) -> None:
    """--asn1 DIR before anything starts: the CPM modules read (regular files only) and
    compiled (cached for the run)."""
    from cavplan.v2x.codec import CodecError, make_codec

    try:
        make_codec(asn1)
    except CodecError as exc:
        raise UsageError(f"--asn1: {exc}") from None


def _write_solution(out_dir: Path, episodes, anim: tuple[str, int], case) -> Path:
    """The animated episode as a CommonRoad solution (and scenario) in ``out_dir``."""
    from cavplan.maps.commonroad import MapError
    from cavplan.maps.commonroad_export import write_solution

    ep = next(e for e in episodes if e.frames and (e.scenario.name, e.seed) == anim)
    try:
        return write_solution(ep, case, out_dir)["solution"]
    except MapError as e:
        raise UsageError(f"--commonroad: {e}") from None


def _write_log(path: Path, episodes, anim: tuple[str, int], planner) -> None:
    """The MCAP log of the animated episode (one-line error if it did not run or fails)."""
    from cavplan.viz.mcap_log import LAYOUT, LogError, layout_path, write_episode_mcap

    ep = next((e for e in episodes if e.frames and (e.scenario.name, e.seed) == anim), None)
    if ep is None:
        raise UsageError(f"--log: episode {anim[0]}@{anim[1]} has no frames")
    try:
        from cavplan.studies.metadata import as_strings, run_metadata

        meta = as_strings(run_metadata([anim[1]]))
        write_episode_mcap(ep, planner.junction, path, planner.config, metadata=meta)
        # the Foxglove layout of these topics beside it (Layouts → Import from file)
        layout_path(path).write_text(LAYOUT.read_text())
    except LogError as e:
        raise UsageError(f"--log: {e}") from None


def simulate(
    scenario: Annotated[
        list[str] | None,
        typer.Argument(
            help="scenarios to run, NAME or NAME:key=value,... (default: the whole built-in "
            "suite; see `cavplan scenarios`; on a --map junction whose priority road has more "
            "lanes in the target lane's direction also 'beside' and 'cut_in')",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="first seed; episodes use seed … seed+seeds−1")] = 0,
    seeds: Annotated[int, typer.Option(help="seeds per scenario")] = 5,
    out: Annotated[
        Path | None, typer.Option(help="output directory (default runs/<timestamp>/)")
    ] = None,
    animate: Annotated[
        str,
        typer.Option(help="episode to animate: NAME[@SEED], 'auto' (a gap episode) or 'none'"),
    ] = "auto",
    workers: Annotated[
        int | None,
        typer.Option(help="worker processes (default: 2 if there are 2 or more CPUs, else 1)"),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print summary.json to stdout")] = False,
    link: Annotated[
        str,
        typer.Option(help="MEC link: 'inprocess' (fast) or 'zenoh' (the MEC as its own process)"),
    ] = "inprocess",
    endpoint: Annotated[
        str | None,
        typer.Option(
            help="Zenoh endpoint the simulator listens on (--link zenoh; default "
            "tcp/127.0.0.1:7447)"
        ),
    ] = None,
    keys: Annotated[
        Path | None,
        typer.Option(help="key directory with mec.key.pem / *.pub.pem (default: fresh keys)"),
    ] = None,
    asn1: Annotated[
        Path | None, typer.Option(help="ASN.1 directory of the ETSI CPM: L_ext as CPM (zenoh)")
    ] = None,
    planner_name: Annotated[
        str,
        typer.Option(
            "--planner",
            help="planner: full (the paper's), t2t_ci, ego_only, creeper, set_based, oracle "
            "(the baselines of `cavplan campaign`)",
        ),
    ] = "full",
    map_file: Annotated[
        Path | None,
        typer.Option(
            "--map",
            help="a Lanelet2 OSM map to run on instead of the built-in junction "
            "(needs --route; the 'maps' extra)",
        ),
    ] = None,
    route: Annotated[
        tuple[int, int] | None,
        typer.Option(help="--map: the route, FROM_ID TO_ID (lanelet ids)", show_default=False),
    ] = None,
    origin: Annotated[
        str | None,
        typer.Option(help="--map: LAT,LON of the projection origin (default: the first node)"),
    ] = None,
    coordinates: Annotated[
        str,
        typer.Option(
            help="--map: 'auto' (the nodes' local_x/local_y where every node has them, "
            "else lat/lon), 'latlon' or 'local'"
        ),  # fmt: skip
    ] = "auto",
    commonroad: Annotated[
        Path | None,
        typer.Option(
            help="a CommonRoad scenario XML to run instead of the scenarios: its junction, its "
            "traffic and the CAV's start (the 'peers' extra)",
        ),
    ] = None,
    problem: Annotated[
        int | None,
        typer.Option(
            help="--commonroad: the planning problem (its id; default: the lowest)",
            show_default=False,
        ),
    ] = None,
    traffic: Annotated[
        str | None,
        typer.Option(
            help="who drives the main-road vehicles: 'idm' (built in), 'sumo' (SUMO via "
            "libsumo, the 'sumo' extra) or 'replay' (--commonroad: the recorded trajectories, "
            "non-reactive); default: replay for a --commonroad file with recorded traffic, "
            "else idm",
            show_default=False,
        ),
    ] = None,
    log: Annotated[
        Path | None,
        typer.Option(
            help="write the animated episode (--animate) as an MCAP log for Foxglove "
            "(the 'viz' extra)",
        ),
    ] = None,
    vehicle_process: Annotated[
        bool | None,
        typer.Option(
            "--vehicle-process/--no-vehicle-process",
            help="--link zenoh: the CAV's software as a third process (`cavplan vehicle`; the "
            "default with zenoh) or in the world's process",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Closed-loop simulation of the occluded junction: episodes, metrics, figures, report.

    With --link zenoh the MEC server runs as a separate process (`cavplan mec`) connected over
    Eclipse Zenoh; messages are encoded, signed and verified; the episodes run one at a time
    and give the same decisions as in-process for the same seed; the CAV's software (tracking,
    verification, p_rel, planner, NMPC) runs as a third process (--no-vehicle-process: in the
    world's). --keys DIR is checked before a process starts (mec.key.pem: a regular file of mode
    0600, unencrypted PEM, P-256; its public half DIR/mec.pub.pem). If the vehicle process
    dies, its episode ends 'aborted'; if the MEC dies, its episode runs on without it (a warning;
    in summary.json as mec_lost, with the time). No episode starts after either: the run stops,
    writes summary.json of what ran and exits with code 1 (a MEC lost in the last episode: the
    warning only).

    --planner runs one of the baselines instead of the paper's planner (the ego-only ones
    without the MEC, the oracle with ground-truth perception).

    --map FILE.osm --route FROM_ID TO_ID runs the scenarios on a Lanelet2 map: the route must
    yield (a right_of_way element) and then merge into the priority road; buildings occlude
    (`cavplan map export` writes the built-in junction as such a map).

    --commonroad FILE.xml runs the scenario of a CommonRoad file: the junction from its lanelet
    network (the route of its planning problem, --problem ID or the lowest id, must yield,
    then merge into the priority road), its dynamic obstacles on the main road as the
    main-road traffic (those on the CAV's approach too, with replay), the CAV's start from the
    planning problem. With recorded trajectories the traffic is replayed as recorded,
    non-reactive (--traffic replay, the default then; --traffic idm re-creates the main road's
    vehicles as IDM drivers that react); a collision under replay is the CAV's unless it stood
    or was hit from behind and did not itself drive into the other from behind (a recorded
    driver's, who could not react): summary.json and the table count both. The animated
    episode's executed trajectory is written as a CommonRoad solution for its planning
    problem beside the scenario (OUT/commonroad/: after a replay with the file's obstacles as
    recorded, else with the traffic as executed); `cavplan check` gives the drivability
    checker's verdict on it.

    --traffic sumo lets SUMO drive the main-road vehicles (the CAV is synchronised into SUMO
    every physics step; the SUMO network is built from whichever junction runs).

    --log run.mcap writes the --animate episode per planning cycle as an MCAP file: lanes,
    buildings, fields of view and occlusion shadows, the vehicles, the objects of L_ego and
    L_ext, the chosen trajectory and the decision (`cavplan.viz.mcap_log`).

    Writes to OUT: summary.json (one row per episode and one per scenario), the figures
    st_by_category.png, t_pga.png, d_lane.png and v_a_jerk.png, episode.gif (bird's-eye view)
    and report.html (tables and figures on one page).
    """
    if link == "zenoh" and keys is not None:  # first: a bad key is refused in an instant
        _check_keys(keys)
    if link == "zenoh" and asn1 is not None:  # and a bad ASN.1 directory (read, compiled)
        _check_asn1(asn1)
    from cavplan.sim.scenario import BUILTIN, parse_scenario
    from cavplan.studies.simulate import RunAborted, category_summary, run_episodes, write_results

    if workers is None:
        workers = 2 if (os.cpu_count() or 1) >= 2 else 1
    if not 1 <= workers <= 64:
        raise UsageError("--workers must be between 1 and 64")
    if not 1 <= seeds <= 1000:
        raise UsageError("--seeds must be between 1 and 1000")
    if not 0 <= seed <= 2**31:
        raise UsageError("--seed must be between 0 and 2^31")
    if traffic not in (None, "idm", "sumo", "replay"):
        raise UsageError(f"--traffic must be 'idm', 'sumo' or 'replay', not "
                                      f"{traffic!r}")  # fmt: skip
    if commonroad is None and problem is not None:
        raise UsageError("--problem needs --commonroad FILE")
    if commonroad is None and traffic == "replay":
        raise UsageError("--traffic replay needs recorded trajectories: "
                                      "--commonroad FILE")  # fmt: skip
    case = None
    if commonroad is not None:
        if scenario or map_file is not None:
            raise UsageError("--commonroad runs the file's scenario: no scenario "
                                          "names and no --map with it")  # fmt: skip
        case, scns = _commonroad_case(commonroad, problem, traffic)
    else:
        for s in scenario or ():
            _check_parameters(s)
        try:
            scns = [parse_scenario(s) for s in (scenario or list(BUILTIN))]
        except ValueError as e:
            raise UsageError(str(e)) from None
    if traffic == "sumo" and case is None:
        scns = [s.model_validate({**s.model_dump(), "traffic": "sumo"}) for s in scns]
    names = [s.name for s in scns]
    if len(set(names)) != len(names):
        raise UsageError("a scenario is given twice")
    if link not in ("inprocess", "zenoh"):
        raise UsageError(f"--link must be 'inprocess' or 'zenoh', not {link!r}")
    if link == "inprocess" and (keys is not None or asn1 is not None or vehicle_process
                                or endpoint is not None):  # fmt: skip
        raise UsageError("--endpoint, --keys, --asn1 and --vehicle-process need "
                                      "--link zenoh")  # fmt: skip
    endpoint = DEFAULT_SIM_ENDPOINT if endpoint is None else endpoint
    if link == "zenoh" and (why := endpoint_error(endpoint)) is not None:
        raise UsageError(f"--endpoint: {why}")
    if vehicle_process is None:
        vehicle_process = link == "zenoh"
    from cavplan.studies import campaign as cm

    if planner_name not in cm.PLANNERS:
        raise UsageError(f"--planner must be one of {', '.join(cm.PLANNERS)}, not {planner_name!r}")
    if link == "zenoh" and planner_name != "full":
        raise UsageError("--planner other than 'full' needs --link inprocess")
    if link == "zenoh" and any(s.perception == "oracle" for s in scns):
        raise UsageError("perception=oracle needs --link inprocess")
    if link == "zenoh" and any(s.link_fault in ("replayed", "forged") for s in scns):
        raise UsageError("link_fault replayed/forged is simulated on the in-process link only")
    junction = (case.junction if case is not None
                else _map_junction(map_file, route, origin, coordinates))  # fmt: skip
    if junction is not None and link == "zenoh":
        raise UsageError("--map needs --link inprocess")
    scns, names = _with_parallel_lanes(scns, junction, not scenario and case is None)
    scns = [cm.planner_scenario(s, planner_name) for s in scns]
    seed_list = list(range(seed, seed + seeds))
    anim = _parse_animate(animate, names, seed_list)
    if log is not None and anim is None:
        raise UsageError("--log needs an episode to log: --animate NAME[@SEED]")
    if log is not None and (log.is_dir() or not log.parent.is_dir()):
        raise UsageError(f"--log: {log} is not a file in an existing directory")
    if log is not None and (why := missing_extra("viz")) is not None:
        raise UsageError(f"--log {why}")
    if any(s.traffic == "sumo" for s in scns) and (why := missing_extra("sumo")) is not None:
        raise UsageError(f"traffic 'sumo' {why}")
    out_dir = out or Path("runs") / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out: {out_dir} is not a directory")
    make_out_dir(out_dir)

    err = Console(stderr=True)
    LOG.info("simulate: %d scenarios × %d seeds (%s), planner %s, link %s, %d workers, out %s",
             len(scns), seeds, ", ".join(names), planner_name, link, workers, out_dir)  # fmt: skip
    if case is not None:  # which traffic ran (stderr: --json keeps stdout to summary.json)
        err.print(_traffic_line(case, scns[0]), markup=False, highlight=False, soft_wrap=True)
    with progress_bar(err) as bar:
        # episodes, 4 figures, the animation, the timing on a user's map, the MEC process
        total = (len(scns) * seeds + 4 + (anim is not None) + (case is None and map_file
                 is not None) + (link == "zenoh"))  # fmt: skip
        task = bar.add_task("preparing the planner", total=total)
        planner = cm.make_planner(planner_name, junction)
        done = [0]

        def step(msg: str) -> None:
            done[0] += 1
            bar.update(task, advance=1, description=msg)

        if case is None and map_file is not None:  # a user's junction: its own timing
            from cavplan.planning.planner import Planner
            from cavplan.sim.timing import timed_to_junction

            step("timing the traffic to the junction")
            scns, shift = timed_to_junction(scns, Planner(junction))
            err.print(f"note: main-road traffic timed to this junction: {shift:+.1f} s against "
                      "the built-in junction (the CAV's free merge there less the built-in's, "
                      "cavplan.sim.timing)", markup=False, highlight=False)  # fmt: skip

        aborted = None  # a process died: what ran is written, then exit code 1
        if link == "zenoh":
            try:
                episodes, rows = _run_zenoh(scns, seed_list, planner, anim, step, endpoint,
                                            keys, asn1, out_dir, vehicle_process)  # fmt: skip
            except RunAborted as exc:
                episodes, rows, aborted = exc.episodes, exc.rows, exc.summary()
        else:
            episodes, rows = run_episodes(
                scns, seed_list, planner, anim, progress=step, workers=workers
            )
        files = write_results(out_dir, episodes, rows, planner, anim, progress=step,
                              aborted=aborted)  # fmt: skip
        bar.update(task, description="written", total=done[0], completed=done[0])
        LOG.info("simulate: %d episodes written to %s", len(rows), out_dir)
    if log is not None and aborted is None:
        _write_log(log, episodes, anim, planner)
    solution = None
    if case is not None and anim is not None:
        solution = _write_solution(out_dir / "commonroad", episodes, anim, case)
    if as_json:
        sys.stdout.write(files["summary"].read_text())
        _finish(rows, aborted, files["summary"])
        return
    table = Table(title=f"cavplan simulate — {len(rows)} episodes")
    cols = ("scenario", "n", "merged", "coll. CAV", "coll. rec. driver", "t_PGA [s]",
            "spread [s]", "d_Lane min [m]", "|jerk| max", "gap min [m]", "p99 [ms]")  # fmt: skip
    for c in cols:
        table.add_column(c, justify="right")
    for r in category_summary(rows):
        table.add_row(
            r["scenario"], str(r["episodes"]), str(r["merged"]), str(r["collisions_cav"]),
            str(r["collisions_recorded_driver"]),
            _fmt(r["t_pga_mean"]), _fmt(r["t_pga_spread"]), _fmt(r["min_d_lane"], 3),
            _fmt(r["max_abs_jerk"]), _fmt(r["min_gap"]), _fmt(r["plan_p99_ms"]),
        )  # fmt: skip
    console = Console()
    console.print(table)
    console.print(f"trajectories (CSV per episode): {files['trajectories']}")
    console.print(f"report: {files['report']}")
    if solution is not None:
        console.print(f"CommonRoad solution for planning problem {case.planning_problem_id}: "
                      f"{solution} (verdict: cavplan check {solution})")  # fmt: skip
    _finish(rows, aborted, files["summary"])


def _check_keys(keys: Path) -> None:
    """--keys DIR before any process starts: the MEC's private key (a regular file of mode
    0600, PEM, unencrypted, P-256) and the trust store holding its public half."""
    from cavplan.v2x.keys import MEC_SIGNER_ID, KeyFileError, check_key_dir

    try:
        check_key_dir(keys, MEC_SIGNER_ID)
    except KeyFileError as exc:
        raise UsageError(f"--keys: {exc}") from None


def _finish(rows: list[dict], aborted: dict | None, summary: Path) -> None:
    """A warning line (stderr) per link problem of the run (L_ext rejected, MEC lost); a run
    that a dying process aborted ends with one ``error:`` line and exit code 1."""
    from cavplan.studies.simulate import health_warnings, link_health

    sys.stdout.flush()
    for line in health_warnings(link_health(rows)):
        sys.stderr.write(f"warning: {' '.join(line.split())}\n")
    if aborted is not None:
        n, ep = len(aborted["not_run"]), aborted["episode"]
        where = "" if ep is None else f" in {ep['scenario']} seed {ep['seed']}"
        msg = (f"run aborted{where}: {aborted['reason']}; {n} episode{'s' if n != 1 else ''} "
               f"not run; the results so far are in {summary}")  # fmt: skip
        sys.stderr.write(f"error: {' '.join(msg.split())}\n")
        sys.stderr.flush()
        raise typer.Exit(1)
    sys.stderr.flush()


def _run_zenoh(scns, seed_list, planner, anim, step, endpoint, keys, asn1, out_dir, vehicle):
    """The episodes with the MEC (and the vehicle) as own processes (OUT/mec.log, vehicle.log)."""
    from cavplan.services.remote import zenoh_run
    from cavplan.studies.simulate import run_episodes
    from cavplan.v2x.codec import CodecError
    from cavplan.v2x.keys import KeyFileError
    from cavplan.v2x.link import LinkError

    try:
        with zenoh_run(endpoint, keys, asn1, log_dir=out_dir, vehicle_process=vehicle) as remote:
            step("MEC process connected")
            return run_episodes(scns, seed_list, planner, anim, progress=step,
                                transport_for=remote.transport,
                                cav_for=(lambda scn: remote.cav(scn, planner.config))
                                if vehicle else None)  # fmt: skip
    except (LinkError, CodecError, KeyFileError) as exc:
        raise UsageError(f"--link zenoh: {exc}") from None


def scenarios(
    as_json: Annotated[bool, typer.Option("--json", help="print the definitions as JSON")] = False,
) -> None:
    """List the built-in scenarios (use NAME or NAME:key=value,... with `cavplan simulate`)."""
    from cavplan.sim.scenario import BUILTIN

    if as_json:
        data = {k: v.model_dump() for k, v in BUILTIN.items()}
        sys.stdout.write(json.dumps(data, indent=1) + "\n")
        return
    table = Table(title="built-in scenarios")
    for c in ("name", "category", "main-road vehicles", "description"):
        table.add_column(c)
    for name, s in BUILTIN.items():
        vehicles = ", ".join(
            f"{v.lane} t_merge={v.t_merge:.1f} s" + (f" turns at x={v.turn_off_x:g} m"
                                                      if v.turn_off_x is not None else "")
            for v in s.vehicles
        )  # fmt: skip
        table.add_row(name, s.category, vehicles or "none", s.description)
    Console().print(table)
    Console().print(
        "parameters (NAME:key=value,...): "
        + ", ".join(k for k in ("duration", "ego_s0", "ego_v0", "jitter_t", "jitter_ego_v",
                                "p_rel", "external", "physics_dt", "plan_rate", "infra_rate"))
    )  # fmt: skip
