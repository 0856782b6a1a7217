"""A SUMO road network built from a :class:`~cavplan.road.junction.Junction`.

The network is written as plain XML (nodes, edges, connections) and converted with
``netconvert`` (a subprocess with fixed options, so the result is deterministic; coordinates are
kept as they are, ``--offset.disable-normalization``). It is built from the junction object, never
from the built-in constants, so a junction loaded from a Lanelet2 map works too:

* ``main_w`` / ``main_e``: the target lane before and after the merge node ``M`` (one SUMO lane
  each, shape = the target-lane centre line);
* ``minor``: the ego route from its start up to the merge point (shape = the route);
* ``opp``: the opposite lane (shape = its centre line), not connected to ``M``;
* ``M``, a ``priority`` node at the merge point (s_exit), whose shape is the MERGE ZONE: the
  target lane from where the ego lane first overlaps it to ``JUNCTION_PAST`` [m] past the merge
  point (:func:`merge_zone`). netconvert cuts the edges there and joins them by internal lanes
  whose shapes are cavplan's geometry (the ego route into the target lane, the target centre
  straight on). ``main_*`` have the higher edge priority, so minor → main_e is a minor link
  (state ``m``: the minor road yields) and main_w → main_e a major one (``M``).

Since a SUMO lane covers only a part of a cavplan lane, :class:`SumoNet` maps SUMO lane positions
[m] (from the lane start; SUMO reports a vehicle's FRONT bumper) to cavplan arc lengths [m] and
back, through the SUMO lane shapes projected onto the cavplan centre lines (:class:`LaneMap`).

Networks are cached per junction geometry within a process (:func:`build_net`).
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from cavplan.road.junction import Junction
from cavplan.road.path import ReferencePath

MISSING = "SUMO co-simulation needs the 'sumo' extra: pip install 'cavplan[sumo]'"
SHAPE_TOL = 0.002  # [m] the edge shapes are the centre lines simplified within this distance
MERGE_NODE = "M"
JUNCTION_PAST = 1.0  # [m] the junction ends this far past the merge point
MAX_ZONE = 40.0  # [m] longest merge zone before the merge point
NETCONVERT_TIMEOUT = 60.0  # [s]

# SUMO edge → the cavplan lane it lies on ("minor": the ego route)
EDGE_LANES = {"main_w": "target", "main_e": "target", "minor": "minor", "opp": "opposite"}


class SumoMissing(RuntimeError):
    """SUMO (netconvert, libsumo) is not installed."""


def sumo_home() -> Path:
    """SUMO_HOME of the ``eclipse-sumo`` package (raises :class:`SumoMissing` without it)."""
    try:
        import sumo
    except ImportError as exc:
        raise SumoMissing(MISSING) from exc
    return Path(sumo.SUMO_HOME)


def _netconvert() -> str:
    exe = sumo_home() / "bin" / "netconvert"
    if exe.is_file():
        return str(exe)
    found = shutil.which("netconvert")
    if found is None:
        raise SumoMissing(MISSING)
    return found


@dataclass(frozen=True)
class LaneMap:
    """One SUMO lane on a cavplan lane: the lane position ``pos`` [m] at each shape vertex and
    the cavplan arc length ``s`` [m] there (both increasing)."""

    sumo_lane: str
    cav_lane: str
    pos: np.ndarray
    s: np.ndarray

    def to_s(self, pos: float) -> float:
        """cavplan arc length [m] of SUMO lane position ``pos`` [m] (linear in between)."""
        return float(np.interp(pos, self.pos, self.s))

    def to_pos(self, s: float) -> float:
        """SUMO lane position [m] of cavplan arc length ``s`` [m]."""
        return float(np.interp(s, self.s, self.pos))


@dataclass(frozen=True)
class SumoNet:
    """A converted network: the file and the lane mappings."""

    path: Path  # the .net.xml
    lanes: dict[str, LaneMap]  # SUMO lane id → mapping (the lanes on main_w, main_e, opp, minor)
    lane_length: dict[str, float]  # SUMO lane id → its length [m]
    junction_key: str

    def locate(self, cav_lane: str, s_front: float) -> tuple[str, float]:
        """(SUMO lane id, lane position [m]) of a FRONT bumper at cavplan arc length
        ``s_front`` [m] on ``cav_lane`` ("target", "opposite" or "minor"; clamped to the
        lanes' ends); internal lanes (``:M_…``) included."""
        cands = sorted((m for m in self.lanes.values() if m.cav_lane == cav_lane),
                       key=lambda m: m.s[0])  # fmt: skip
        if not cands:
            raise ValueError(f"no SUMO lane on the cavplan lane {cav_lane!r}")
        for m in cands:
            if s_front <= m.s[-1]:
                return m.sumo_lane, max(m.to_pos(s_front), 0.0)
        m = cands[-1]
        return m.sumo_lane, float(m.pos[-1])


def _coords(xy: np.ndarray) -> str:
    """Points as SUMO shape text "x,y x,y …" [m]."""
    return " ".join(f"{x:.4f},{y:.4f}" for x, y in np.asarray(xy))


def _shape(xy: np.ndarray) -> str:
    """A polyline as SUMO shape text, simplified within ``SHAPE_TOL``."""
    return _coords(np.asarray(shapely.simplify(LineString(xy), SHAPE_TOL).coords))


def _junction_key(j: Junction) -> str:
    """A digest of the geometry the network is built from (the cache key)."""
    h = hashlib.sha256()
    for arr in (j.target_lane.centre.xy, j.opposite_lane.centre.xy, j.ego_route.xy):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    h.update(np.array([j.s_exit, j.target_offset, j.v_sl, j.target_lane.width,
                       j.opposite_lane.width, j.ego_lane.width]).tobytes())  # fmt: skip
    return h.hexdigest()[:16]


def merge_zone(j: Junction) -> tuple[float, float]:
    """Target-lane arc lengths [m] of the SUMO junction ``M``: from where the ego lane (up to
    the merge point) first overlaps the target lane to ``JUNCTION_PAST`` past the merge point."""
    s_merge = float(j.s_exit + j.target_offset)
    route, w = j.ego_route, j.ego_lane.width
    s = route.s[route.s <= j.s_exit]
    ego = Polygon(np.vstack([route.from_frenet(s, np.full_like(s, 0.5 * w)),
                             route.from_frenet(s, np.full_like(s, -0.5 * w))[::-1]]))  # fmt: skip
    overlap = shapely.intersection(ego.buffer(0), j.target_lane.polygon)
    s_in = s_merge - 1.0
    if not overlap.is_empty:
        pts = shapely.get_coordinates(overlap)
        s_in = min(s_in, float(np.min(j.target_lane.centre.to_frenet(pts)[0])))
    return max(s_in, s_merge - MAX_ZONE, 1.0), s_merge + JUNCTION_PAST


def _strip(lane, s0: float, s1: float) -> np.ndarray:
    """Outline (closed ring, counter-clockwise) of ``lane`` between arc lengths s0 and s1 [m]."""
    c = lane.centre
    s = np.concatenate([[s0], c.s[(c.s > s0) & (c.s < s1)], [s1]])
    left = c.from_frenet(s, np.full_like(s, 0.5 * lane.width))
    right = c.from_frenet(s, np.full_like(s, -0.5 * lane.width))
    return np.vstack([right, left[::-1]])


def _between(path: ReferencePath, s0: float, s1: float) -> np.ndarray:
    """Samples of ``path`` from arc length s0 to s1 [m] (ends included)."""
    s = np.concatenate([[s0], path.s[(path.s > s0 + 1e-6) & (path.s < s1 - 1e-6)], [s1]])
    return path.point_at(s)


def _entry(route: ReferencePath, zone: Polygon, s_end: float) -> float:
    """Arc length [m] where ``route`` (up to ``s_end``) first enters ``zone``."""
    s = route.s[route.s <= s_end]
    inside = shapely.contains_xy(zone, *route.point_at(s).T)
    if not inside.any():
        return s_end - 1.0
    k = int(np.argmax(inside))
    if k == 0:
        return 0.0
    cross = shapely.intersection(LineString(route.point_at(s[k - 1 : k + 1])), zone.exterior)
    return float(route.to_frenet_near(shapely.get_coordinates(cross)[0], float(s[k]))[0])


def write_plain(j: Junction, directory: Path) -> Path:
    """Write the plain-XML network of ``j`` into ``directory``: ``cavplan.nod.xml``,
    ``.edg.xml``, ``.con.xml``; returns the nodes file path.

    The node ``M`` gets the outline of the merge zone (:func:`merge_zone`) as its shape, so
    netconvert cuts the edges there; the internal lanes get the cavplan geometry as their
    shapes (the ego route into the target lane, the target centre straight on).
    """
    tl, route = j.target_lane.centre, j.ego_route
    s_merge = float(j.s_exit + j.target_offset)
    s_in, s_out = merge_zone(j)
    zone = _strip(j.target_lane, s_in, s_out)
    s_cut = _entry(route, Polygon(zone), float(j.s_exit))
    merge = tl.point_at(np.array([s_merge]))[0]
    nodes = {
        "TW": tl.xy[0], MERGE_NODE: merge, "TE": tl.xy[-1], "MS": route.xy[0],
        "OE": j.opposite_lane.centre.xy[0], "OW": j.opposite_lane.centre.xy[-1],
    }  # fmt: skip
    root = ET.Element("nodes")
    for nid, (x, y) in nodes.items():
        attrib = {"id": nid, "x": f"{x:.4f}", "y": f"{y:.4f}", "type": "dead_end"}
        if nid == MERGE_NODE:
            attrib.update(type="priority", shape=_coords(zone))
        ET.SubElement(root, "node", attrib=attrib)
    stem = directory / "cavplan"
    ET.ElementTree(root).write(f"{stem}.nod.xml")
    edges = [
        ("main_w", "TW", MERGE_NODE, _between(tl, 0.0, s_merge), j.target_lane.width, 2),
        ("main_e", MERGE_NODE, "TE", _between(tl, s_merge, tl.length), j.target_lane.width, 2),
        ("minor", "MS", MERGE_NODE, np.vstack([_between(route, 0.0, s_cut), merge]),
         j.ego_lane.width, 1),
        ("opp", "OE", "OW", j.opposite_lane.centre.xy, j.opposite_lane.width, 2),
    ]  # fmt: skip
    root = ET.Element("edges")
    for eid, a, b, xy, width, prio in edges:
        ET.SubElement(root, "edge", id=eid, attrib={"from": a, "to": b}, priority=str(prio),
                      numLanes="1", speed=f"{j.v_sl:.4f}", width=f"{width:.4f}",
                      spreadType="center", shape=_shape(xy))  # fmt: skip
    ET.ElementTree(root).write(f"{stem}.edg.xml")
    root = ET.Element("connections")
    via = {
        "main_w": _between(tl, s_in, s_out),
        "minor": np.vstack([_between(route, s_cut, float(j.s_exit)),
                            _between(tl, s_merge, s_out)[1:]]),
    }  # fmt: skip
    for a, xy in via.items():
        ET.SubElement(root, "connection", attrib={"from": a, "to": "main_e", "fromLane": "0",
                                                  "toLane": "0", "shape": _shape(xy)})  # fmt: skip
    ET.ElementTree(root).write(f"{stem}.con.xml")
    return Path(f"{stem}.nod.xml")


def convert(j: Junction, directory: Path) -> Path:
    """Write and convert the network of ``j`` in ``directory``; returns the .net.xml path.
    Raises RuntimeError with netconvert's message if the conversion fails."""
    directory.mkdir(parents=True, exist_ok=True)
    write_plain(j, directory)
    stem = directory / "cavplan"
    out = Path(f"{stem}.net.xml")
    cmd = [
        _netconvert(),
        "--node-files", f"{stem}.nod.xml",
        "--edge-files", f"{stem}.edg.xml",
        "--connection-files", f"{stem}.con.xml",
        "--output-file", str(out),
        "--offset.disable-normalization", "true",
        "--no-turnarounds", "true",
        "--geometry.remove", "false",
        "--no-warnings", "true",
        "--seed", "0",
    ]  # fmt: skip
    env = {**os.environ, "SUMO_HOME": str(sumo_home())}
    res = subprocess.run(
        cmd, capture_output=True, text=True, timeout=NETCONVERT_TIMEOUT, env=env, check=False
    )
    if res.returncode != 0 or not out.is_file():
        msg = (res.stderr or res.stdout).strip().splitlines()
        raise RuntimeError(f"netconvert failed: {msg[-1] if msg else res.returncode}")
    return out


def _lane_maps(net_path: Path, j: Junction) -> tuple[dict[str, LaneMap], dict[str, float]]:
    """Mappings of every lane of the converted network onto the cavplan lanes."""
    centres = {"target": j.target_lane.centre, "opposite": j.opposite_lane.centre,
               "minor": j.ego_route}  # fmt: skip
    maps, lengths = {}, {}
    root = ET.parse(net_path).getroot()
    for edge in root.iter("edge"):
        eid = edge.get("id")
        for lane in edge.iter("lane"):
            lid, length = lane.get("id"), float(lane.get("length"))
            lengths[lid] = length
            if eid.startswith(":"):  # internal lane: on the lane its connection comes from
                name = _internal_lane(root, lid)
            else:
                name = EDGE_LANES.get(eid)
            if name is None:
                continue
            xy = np.array([[float(v) for v in p.split(",")[:2]] for p in lane.get("shape").split()])
            cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
            pos = cum * (length / cum[-1]) if cum[-1] > 0 else cum
            s = centres[name].to_frenet(xy)[0]
            maps[lid] = LaneMap(lid, name, pos, np.maximum.accumulate(s))
    return maps, lengths


def _internal_lane(root: ET.Element, lane_id: str) -> str | None:
    """The cavplan lane of an internal lane: the target lane (from main_w) or the ego route."""
    for c in root.iter("connection"):
        if c.get("via") == lane_id:
            if c.get("from") == "main_w":
                return "target"
            if c.get("from") == "minor":
                return "minor"
    return None


_CACHE: dict[str, SumoNet] = {}


def build_net(j: Junction, directory: Path | None = None) -> SumoNet:
    """The SUMO network of ``j``: converted into ``directory`` (default: a temporary one kept
    for the process), cached per junction geometry within the process."""
    key = _junction_key(j)
    if directory is None and key in _CACHE:
        return _CACHE[key]
    if directory is None:
        directory = Path(tempfile.mkdtemp(prefix=f"cavplan-sumo-{key}-"))
        atexit.register(shutil.rmtree, directory, ignore_errors=True)
    path = convert(j, Path(directory))
    lanes, lengths = _lane_maps(path, j)
    net = SumoNet(path, lanes, lengths, key)
    _CACHE.setdefault(key, net)
    return net
