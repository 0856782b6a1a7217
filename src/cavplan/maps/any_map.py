"""A map file of either format → its :class:`~cavplan.maps.lane_graph.LaneGraph`, its yield
routes, or the junction of one route: what ``cavplan junctions`` and ``cavplan map show`` read.

The format is the file's: Lanelet2 OSM (``.osm``, or a file whose root element is ``<osm>``)
or CommonRoad XML (``.xml`` whose root is ``<commonRoad>``).
"""

from __future__ import annotations

from pathlib import Path

from cavplan.maps.assemble import DEFAULT_SPEED_KMH
from cavplan.maps.build import BUILTIN_APPROACH, JunctionReport, junction_of
from cavplan.maps.errors import MapError
from cavplan.maps.lane_graph import LaneGraph
from cavplan.maps.yield_junctions import YieldRoute, find_merge, yield_routes
from cavplan.road.junction import Junction

SNIFF_BYTES = 4096


def map_format(path: Path) -> str:
    """ "lanelet2" or "commonroad" (module docstring); MapError if neither."""
    if not path.exists():
        raise MapError(f"{path}: no such map file")
    from cavplan.io.safe_open import check_regular

    try:
        check_regular(path, 1 << 40)  # a directory, a FIFO or a device: not a map file
        if path.suffix.lower() == ".osm":
            return "lanelet2"
        with open(path, "rb") as fh:
            head = fh.read(SNIFF_BYTES)
    except OSError as exc:
        raise MapError(f"{path}: cannot read the map ({exc.strerror or exc})") from None
    text = head.decode("utf-8", "replace")
    if "<osm" in text:
        return "lanelet2"
    if "<commonRoad" in text:
        return "commonroad"
    raise MapError(f"{path}: neither a Lanelet2 OSM map nor a CommonRoad scenario")


def read_lane_graph(
    path: str | Path, origin: tuple[float, float] | None = None, coordinates: str = "auto"
) -> LaneGraph:
    """The LaneGraph of the map at ``path``; ``origin`` / ``coordinates`` apply to Lanelet2
    (:func:`cavplan.maps.lanelet2.read_lanelet2`)."""
    path = Path(path)
    if map_format(path) == "lanelet2":
        from cavplan.maps.lanelet2 import read_lanelet2

        return read_lanelet2(path, origin, coordinates)
    from cavplan.maps.commonroad import read_scenario
    from cavplan.maps.commonroad_graph import commonroad_lane_graph

    scenario, _ = read_scenario(path)
    return commonroad_lane_graph(scenario, str(path))


def map_yield_routes(
    path: str | Path, origin=None, coordinates: str = "auto", target_upstream: float = 200.0
) -> tuple[LaneGraph, list[YieldRoute]]:
    """The map's LaneGraph and all its yield routes (qualifying or not)."""
    graph = read_lane_graph(path, origin, coordinates)
    return graph, yield_routes(graph, target_upstream)


def route_junction(
    graph: LaneGraph, route_from: int, route_to: int, pga_after_exit: float = 10.0,
    infra_fov_length: float | None = None, target_upstream: float = 200.0,
    default_speed_kmh: float = DEFAULT_SPEED_KMH, approach: float | None = BUILTIN_APPROACH,
    turning_radius: float | None = None,
) -> tuple[Junction, JunctionReport]:  # fmt: skip
    """The junction of the route ``route_from`` → ``route_to`` in ``graph`` and its report;
    MapError (naming the lanelet and the reason) otherwise (``approach``, ``turning_radius``:
    see :func:`~cavplan.maps.build.junction_of`)."""
    from cavplan.io.errors import first_line

    for lid in (route_from, route_to):
        if lid not in graph.lanelets:
            raise MapError(f"{graph.source}: no lanelet with id {lid} a vehicle may drive")
    route = graph.route(route_from, route_to)
    if route is None:
        raise MapError(f"{graph.source}: no route from lanelet {route_from} to {route_to}")
    merge = find_merge(graph, route, target_upstream)
    try:
        return junction_of(graph, merge, pga_after_exit, infra_fov_length, default_speed_kmh,
                           approach, turning_radius)  # fmt: skip
    except MapError:
        raise
    except Exception as exc:  # degenerate geometry
        raise MapError(f"{graph.source}: cannot build the junction: {first_line(exc)}") from exc
