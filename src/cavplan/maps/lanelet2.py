"""Lanelet2 maps (OSM files) → the junction the planner plans on.

Needs the ``maps`` extra (package ``lanelet2``). Reading (:func:`read_lanelet2`) gives the map's
:class:`~cavplan.maps.lane_graph.LaneGraph`; :func:`load_lanelet2` finds the yield-then-merge
junction of a route in it (:mod:`cavplan.maps.yield_junctions`) and builds the Junction
(:mod:`cavplan.maps.build`); :func:`cavplan.maps.any_map.map_yield_routes` lists every yield
route of a map of either format.

* **coordinates** (``coordinates``): "latlon" — the nodes' lat/lon projected with lanelet2's
  local Cartesian projector around ``origin`` (default: the first node); "local" — the nodes'
  ``local_x`` / ``local_y`` tags as they are (Autoware's local projector, INTERACTION files);
  "auto" (default) — "latlon" when an origin is given, else "local" when every node has both
  tags, else "latlon". x east, y north [m] as everywhere in cavplan.
* **lanelets**: those a German vehicle may drive (lanelet2's traffic rules: roads, not
  crosswalks or bicycle lanes), with their successors and predecessors from lanelet2's routing
  graph (no lane changes), the ``turn_direction`` tag and the speed limit: a ``speed_limit``
  tag ("50", "50 km/h", "30 mph"), else a ``speed_limit`` regulatory element of the lanelet
  (its ``sign_type`` tag, or the sign it refers to: de274-50 / de274_50 / de274.1 = zone 30),
  else none (the reader's default, printed).
* **yield rules**: every ``right_of_way`` element of the map, found by its members (lanelets
  need not reference it; ``fallback=yes``: it holds when the traffic lights are off); every
  ``all_way_stop``; a ``traffic_sign`` element referring to a yield or stop sign
  (``YIELD_SIGNS``) makes the lanelets referencing it yield. Stop lines are the elements'
  ref_lines.
* **occluders**: polygons or areas tagged ``building`` (or ``type=building``).

Every problem with the file or the route raises :class:`MapError` with a one-line message.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import shapely
from shapely.geometry import Polygon

from cavplan.io.errors import first_line
from cavplan.maps.assemble import DEFAULT_SPEED_KMH
from cavplan.maps.build import BUILTIN_APPROACH, JunctionReport
from cavplan.maps.errors import MapError, read_map_file
from cavplan.maps.lane_graph import LaneGraph, LaneletGeom, YieldRule
from cavplan.maps.osm_check import check_osm
from cavplan.road.junction import Junction

MAX_MAP_BYTES = 128 << 20  # an OSM file (lanelet2 holds it whole, as the check does)
COORDINATES = ("auto", "latlon", "local")
# traffic sign subtypes that make a lanelet yield: Germany's 205 (yield) and 206 (stop), the
# US MUTCD R1-1 / R1-2, and the generic names Autoware and others use
YIELD_SIGNS = frozenset({"de205", "de206", "usr1-1", "usr1-2", "stop_sign", "yield_sign",
                         "stop", "yield"})  # fmt: skip
_SPEED_SIGN = re.compile(r"de274[-_.]?(\d+)$")
_SIGN_TYPE_SPEED = re.compile(r"[\d.]+\s*(km/h|kmh|kph|mph|mps|m/s)?$")
_ZONE_SIGNS = {"de274.1": 30.0, "de274_1": 30.0, "de274-1": 30.0, "de274.2": None}


def lanelet2_modules():
    """lanelet2's (core, io, projection, routing, traffic_rules), or MapError naming the extra."""
    try:
        import lanelet2  # noqa: F401
        from lanelet2 import core, io, projection, routing, traffic_rules
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MapError("Lanelet2 maps need the 'maps' extra: pip install 'cavplan[maps]'") from exc
    return core, io, projection, routing, traffic_rules


def _xy(linestring) -> np.ndarray:
    return np.array([[p.x, p.y] for p in linestring], dtype=float).reshape(-1, 2)


def parse_speed(text: str, what: str) -> float:
    """A speed limit ("50", "50 km/h", "30 mph", "13.9 mps") in km/h; MapError "``what``
    '…' is not a speed in km/h" if it is none (not finite, ≤ 0 or above 200 km/h)."""
    text = str(text).strip().lower()
    factor = 1.0
    for unit, f in (("mph", 1.609344), ("km/h", 1.0), ("kmh", 1.0), ("kph", 1.0),
                    ("mps", 3.6), ("m/s", 3.6)):  # fmt: skip
        if text.endswith(unit):
            text, factor = text.removesuffix(unit).strip(), f
            break
    try:
        v = float(text) * factor
    except ValueError:
        v = float("nan")
    if not (np.isfinite(v) and 0.0 < v <= 200.0):
        raise MapError(f"{what} {text!r} is not a speed in km/h")
    return v


def _speed(ll, rules) -> tuple[float | None, str]:
    """(limit [km/h], its source) of a lanelet (module docstring), (None, "") if none."""
    a = ll.attributes
    if "speed_limit" in a:
        return parse_speed(a["speed_limit"], f"lanelet {ll.id}: speed_limit"), "the speed_limit tag"
    for reg in ll.regulatoryElements:
        ra = reg.attributes
        if "subtype" not in ra or ra["subtype"] not in ("speed_limit", "traffic_sign"):
            continue
        # a speed_limit element's sign_type (lanelet2 writes its SpeedLimit with subtype
        # traffic_sign, so a traffic_sign element whose sign_type is a speed counts too)
        if "sign_type" in ra and _SIGN_TYPE_SPEED.match(str(ra["sign_type"]).strip().lower()):
            return parse_speed(ra["sign_type"], f"regulatory element {reg.id}: sign_type"), (
                f"speed_limit element {reg.id}"
            )
        for sign in _param(reg, "refers"):
            sa = getattr(sign, "attributes", {})
            sub = str(sa["subtype"]).lower() if "subtype" in sa else ""
            if sub in _ZONE_SIGNS and _ZONE_SIGNS[sub] is not None:
                return _ZONE_SIGNS[sub], f"the zone sign of element {reg.id}"
            if (m := _SPEED_SIGN.match(sub)) is not None:
                return parse_speed(
                    m.group(1), f"sign {sign.id}: speed"
                ), f"sign {sub} of element {reg.id}"
        if ra["subtype"] == "speed_limit":
            return float(rules.speedLimit(ll).speedLimit), f"speed_limit element {reg.id}"
    return None, ""


def _param(reg, role: str) -> list:
    """The parameters of regulatory element ``reg`` in ``role`` (none: [])."""
    params = reg.parameters
    return list(params[role]) if role in params else []


def _buildings(lanelet_map) -> list[Polygon]:
    out = []
    for is_area, layer in ((False, lanelet_map.polygonLayer), (True, lanelet_map.areaLayer)):
        for g in layer:
            a = g.attributes
            kind = a["type"] if "type" in a else ""
            if kind != "building" and "building" not in a:
                continue
            ring = _xy(g.outerBoundPolygon()) if is_area else _xy(g)
            if ring.shape[0] >= 3:
                poly = shapely.make_valid(Polygon(ring))
                if not poly.is_empty and poly.area > 0:
                    out.append(poly)
    return out


def _load_map(path: Path, origin, coordinates: str):
    """(lanelet map, notes): the file checked, projected per ``coordinates`` (module
    docstring)."""
    core, io, projection, _, _ = lanelet2_modules()
    if coordinates not in COORDINATES:
        raise MapError(f"coordinates {coordinates!r}: one of {', '.join(COORDINATES)}")
    data = read_map_file(path, "map", MAX_MAP_BYTES)
    summary = check_osm(data, str(path))
    first = summary.first_lat_lon
    if origin is None and first is None:
        raise MapError(f"{path}: no node with lat/lon (not a Lanelet2 OSM map)")
    root = ElementTree.fromstring(data)  # (checked: well-formed, no DTD, not too deep)
    nodes = list(root.iter("node"))
    tagged = [n for n in nodes if {"local_x", "local_y"} <= {t.get("k") for t in n.iter("tag")}]
    local = bool(nodes) and len(tagged) == len(nodes)
    if coordinates == "local" and not local:
        raise MapError(f"{path}: coordinates 'local', but not every node has local_x/local_y")
    use_local = coordinates == "local" or (coordinates == "auto" and origin is None and local)
    if use_local:
        # lanelet2 orients the bounds by their geometry while it reads the file, so the nodes
        # get lat/lon of their local x/y (reverse-projected around 0, 0) before it does
        lat, lon = 0.0, 0.0
        proj = projection.LocalCartesianProjector(io.Origin(lat, lon))
        exact: dict[int, tuple[float, float]] = {}
        for n in nodes:
            tags = {t.get("k"): t.get("v") for t in n.iter("tag")}
            x, y = float(tags["local_x"]), float(tags["local_y"])
            gps = proj.reverse(core.BasicPoint3d(x, y, 0.0))
            n.set("lat", repr(gps.lat))
            n.set("lon", repr(gps.lon))
            exact[int(n.get("id"))] = (x, y)
        data = ElementTree.tostring(root)
    else:
        lat, lon = origin if origin is not None else first
        proj = projection.LocalCartesianProjector(io.Origin(lat, lon))
    with tempfile.TemporaryDirectory(prefix="cavplan-map-") as tmp:  # lanelet2 reads the
        copy = Path(tmp) / "map.osm"  # bytes checked, whatever happens to the path meanwhile
        copy.write_bytes(data)
        try:
            lmap, errors = io.loadRobust(str(copy), proj)
        except Exception as exc:  # the C++ parser's errors
            why = str(exc).replace(str(copy), str(path))
            raise MapError(f"{path}: cannot load the Lanelet2 map ({why})") from exc
    if len(lmap.laneletLayer) == 0:
        first_error = next(
            (e.strip().lstrip("- ") for e in errors[1:]), errors[0] if errors else ""
        )
        detail = f" ({first_error})" if first_error else ""  # (errors[0]: a heading)
        raise MapError(f"{path}: no lanelets in the map{detail}")
    if use_local:  # the tags' values themselves, not their round trip through lat/lon
        for pt in lmap.pointLayer:
            if pt.id in exact:
                pt.x, pt.y = exact[pt.id]
        how = "coordinates: the nodes' local_x/local_y [m]"
    else:
        how = f"coordinates: lat/lon around the origin {lat:.7f}, {lon:.7f}"
    n_err = max(len(errors) - 1, 0)
    notes = [how] + ([f"lanelet2 reported {n_err} problem(s) reading the file"] if n_err else [])
    return lmap, notes


def _rules_of(core, lmap, ids: set[int]) -> list[YieldRule]:
    """The yield rules of the map (module docstring), restricted to lanelets in ``ids``."""
    out: list[YieldRule] = []
    for reg in lmap.regulatoryElementLayer:
        a = reg.attributes
        sub = a["subtype"] if "subtype" in a else ""
        lines = tuple(_xy(ln) for ln in _param(reg, "ref_line")
                      if hasattr(ln, "__iter__") and len(ln) >= 2)  # fmt: skip
        if isinstance(reg, core.RightOfWay) or sub == "right_of_way":
            ys = frozenset(ll.id for ll in _param(reg, "yield") if ll.id in ids)
            ps = frozenset(ll.id for ll in _param(reg, "right_of_way") if ll.id in ids)
            fallback = "fallback" in a and str(a["fallback"]).lower() == "yes"
            if ys:
                out.append(YieldRule("right_of_way", ys, ps, lines, reg.id, fallback))
        elif sub == "all_way_stop":
            ys = frozenset(ll.id for ll in _param(reg, "yield") if ll.id in ids)
            if ys:
                out.append(YieldRule("all_way_stop", ys, frozenset(), lines, reg.id))
        elif sub == "traffic_sign":
            signs = [getattr(s, "attributes", {}) for s in _param(reg, "refers")]
            kinds = {str(s["subtype"]).lower() for s in signs if "subtype" in s}
            if kinds & YIELD_SIGNS:
                ys = frozenset(ll.id for ll in lmap.laneletLayer.findUsages(reg) if ll.id in ids)
                if ys:
                    out.append(YieldRule("sign", ys, frozenset(), lines, reg.id))
    return out


def read_lanelet2(
    path: str | Path, origin: tuple[float, float] | None = None, coordinates: str = "auto"
) -> LaneGraph:
    """The :class:`LaneGraph` of the Lanelet2 map at ``path`` (module docstring)."""
    path = Path(path)
    try:
        return _read(path, origin, coordinates)
    except MapError:
        raise
    except Exception as exc:  # lanelet2's C++ errors, degenerate geometry, bad values
        raise MapError(f"{path}: cannot read the map: {first_line(exc)}") from exc


def _read(path: Path, origin, coordinates: str) -> LaneGraph:
    core, _, _, routing, traffic_rules = lanelet2_modules()
    lmap, notes = _load_map(path, origin, coordinates)
    rules = traffic_rules.create(
        traffic_rules.Locations.Germany, traffic_rules.Participants.Vehicle
    )
    graph = routing.RoutingGraph(lmap, rules)
    lanelets: dict[int, LaneletGeom] = {}
    for ll in lmap.laneletLayer:
        if not rules.canPass(ll):
            continue
        centre, left, right = _xy(ll.centerline), _xy(ll.leftBound), _xy(ll.rightBound)
        if min(centre.shape[0], left.shape[0], right.shape[0]) < 2:
            raise MapError(f"{path}: lanelet {ll.id} has a bound of fewer than two points")
        if not (np.isfinite(centre).all() and np.isfinite(left).all()
                and np.isfinite(right).all()):  # fmt: skip
            raise MapError(f"{path}: lanelet {ll.id} has non-finite coordinates")
        try:
            speed, source = _speed(ll, rules)
        except MapError as e:
            raise MapError(f"{path}: {e}") from None
        a = ll.attributes
        lanelets[ll.id] = LaneletGeom(
            id=ll.id, centre=centre, left=left, right=right,
            successors=tuple(n.id for n in graph.following(ll, False)),
            predecessors=tuple(n.id for n in graph.previous(ll, False)),
            speed_kmh=speed, speed_source=source,
            turn=str(a["turn_direction"]) if "turn_direction" in a else None,
            traffic_light=any(isinstance(r, core.TrafficLight) for r in ll.regulatoryElements),
        )  # fmt: skip
    rules_found = _rules_of(core, lmap, set(lanelets))
    return LaneGraph(lanelets, tuple(rules_found), tuple(_buildings(lmap)), str(path),
                     tuple(notes))  # fmt: skip


def load_lanelet2_report(
    path: str | Path, route_from: int, route_to: int, origin: tuple[float, float] | None = None,
    pga_after_exit: float = 10.0, infra_fov_length: float | None = None,
    target_upstream: float = 200.0, coordinates: str = "auto",
    default_speed_kmh: float = DEFAULT_SPEED_KMH, approach: float | None = BUILTIN_APPROACH,
    turning_radius: float | None = None,
) -> tuple[Junction, JunctionReport]:  # fmt: skip
    """The junction of the route ``route_from`` → ``route_to`` (lanelet ids) and the report of
    what was read (:class:`~cavplan.maps.build.JunctionReport`; ``approach``,
    ``turning_radius``: see :func:`~cavplan.maps.build.junction_of`); MapError otherwise."""
    from cavplan.maps.any_map import route_junction

    graph = read_lanelet2(path, origin, coordinates)
    return route_junction(graph, route_from, route_to, pga_after_exit, infra_fov_length,
                          target_upstream, default_speed_kmh, approach,
                          turning_radius)  # fmt: skip


def load_lanelet2(
    path: str | Path, route_from: int, route_to: int, origin: tuple[float, float] | None = None,
    pga_after_exit: float = 10.0, infra_fov_length: float | None = None,
    target_upstream: float = 200.0, coordinates: str = "auto",
    default_speed_kmh: float = DEFAULT_SPEED_KMH, approach: float | None = BUILTIN_APPROACH,
    turning_radius: float | None = None,
) -> Junction:  # fmt: skip
    """The junction of the route ``route_from`` → ``route_to`` (lanelet ids) in the Lanelet2
    map at ``path`` (module docstring). Raises :class:`MapError` — also for geometry the
    junction cannot be built from (a lane boundary that crosses itself, say)."""
    return load_lanelet2_report(path, route_from, route_to, origin, pga_after_exit,
                                infra_fov_length, target_upstream, coordinates,
                                default_speed_kmh, approach, turning_radius)[0]  # fmt: skip
