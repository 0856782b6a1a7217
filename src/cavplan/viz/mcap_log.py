"""MCAP logs of one closed-loop episode, to open in Foxglove (3D, Plot and Raw Messages panels).

Writing (:func:`write_episode_mcap`) and reading (:func:`read_mcap_summary`,
:func:`read_mcap_messages`) need the ``viz`` extra (packages ``foxglove-sdk`` and ``mcap``;
decoding the protobuf messages back also needs ``protobuf``). The episode must have been run
with its frames recorded (``run_episode(..., record_frames=True)``, the default): one planning
cycle is one :class:`cavplan.sim.episode.Frame` with its :class:`cavplan.sim.cav.PlanInfo`.

Time base: a message about simulation time t [s] has the log time, publish time and (scene)
timestamp round(t · 1e9) [ns], counted from the start of the episode as if it were the Unix
epoch (Foxglove shows 1970-01-01 00:00:00 + t). Geometry is in the world frame ``map`` of
:mod:`cavplan.road.junction` (x east, y north, z up [m]; yaw [rad] counter-clockwise from east);
the ground is z = 0, and the layers are lifted by a few cm so that they do not flicker.

Topics (all ``foxglove.SceneUpdate``, protobuf, unless said otherwise):

* ``/lanes`` (once, t = 0): per lane (ego route, target, opposite; entity id = the lane's name)
  the filled lane polygon, its left and right boundaries and its centre line;
* ``/buildings`` (once, t = 0): every occluding building (``junction.house``: one Polygon on the
  built-in junction, a MultiPolygon, possibly empty, on a loaded Lanelet2 map), filled, outlined;
* ``/fov`` (every cycle): the infrastructure's field of view ``junction.infra_fov`` (entity
  ``infra``) and the ego sensor's (``ego``: range disc or sector around the CAV from
  :class:`cavplan.sim.perception.SensorParams`, default the ego's 80 m 360° set);
* ``/occlusion``: the region of the ego's field of view hidden behind the buildings from the
  CAV's position (:func:`cavplan.viz.occlusion.occlusion_shadow`; vehicles, which also occlude
  the ego's sensors, are not part of it);
* ``/scene``: ground truth, the CAV (entity ``cav``, size from ``PlannerConfig.vehicle``) and the
  other vehicles (entity id = their episode id) as cubes 1.5 m high, with speed metadata;
* ``/objects/ego``, ``/objects/ext``: the positions of the objects the planner used from L_ego
  and from L_ext (as delivered, own echo removed) as spheres; the frame keeps positions only;
* ``/plan``: the chosen trajectory's positions along the route (``Frame.plan_xy``) as a line;
* ``/candidates``: Algorithm 1's candidates of the cycle (``Frame.candidates_xy``, every 0.5 s
  of the grid) as lines: green feasible, red rejected by the risk model, grey rejected by a
  constraint or pruned; the entity's metadata counts them by status;
* ``/plan/profile`` (JSON, schema ``cavplan.PlanProfile``): t, the plan's grid times t_rel [s]
  after t (null if the grid of ``planner_config`` does not match), s [m] and v [m/s];
* ``/decision`` (JSON, ``cavplan.Decision``): behaviour, feasible, p_risk, p_rel, context,
  t_pga and the other scalars of the cycle's :class:`~cavplan.sim.cav.PlanInfo`;
* ``/tf`` (``foxglove.FrameTransform``): the CAV's pose, frame ``cav`` in ``map`` (to follow it).

Every per-cycle SceneUpdate first deletes the topic's older entities (vanished vehicles do not
linger). Not logged, as the episode record does not keep them: the ids, speeds and σ of the
L_ego/L_ext objects (frames keep x, y), the plan's a and j. Every problem (extra missing, bad
path, episode without frames) raises :class:`LogError`, one line.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from shapely.geometry import LineString

from cavplan.config import PlannerConfig
from cavplan.io.errors import first_line
from cavplan.longitudinal.candidates import time_grid
from cavplan.road.junction import Junction
from cavplan.sim.perception import SensorParams
from cavplan.sim.sensing import EgoPerceptionParams
from cavplan.viz.occlusion import building_parts, occlusion_shadow, sensor_fov, triangulate

if TYPE_CHECKING:  # pragma: no cover
    from cavplan.sim.episode import Episode

NS_PER_S = 1_000_000_000
FRAME_ID = "map"
CAV_FRAME = "cav"
VEHICLE_HEIGHT = 1.5  # [m] height of the vehicle cubes
SIMPLIFY = 0.01  # [m] tolerance of the drawn lane lines
_VIZ_MISSING = "MCAP logs need the 'viz' extra: pip install 'cavplan[viz]'"

SCENE = "foxglove.SceneUpdate"
TOPICS: dict[str, str] = {  # topic → schema name (module docstring), in the order of writing
    "/lanes": SCENE, "/buildings": SCENE, "/fov": SCENE, "/occlusion": SCENE, "/scene": SCENE,
    "/objects/ego": SCENE, "/objects/ext": SCENE, "/plan": SCENE, "/candidates": SCENE,
    "/plan/profile": "cavplan.PlanProfile", "/decision": "cavplan.Decision",
    "/tf": "foxglove.FrameTransform",
}  # fmt: skip
STATIC_TOPICS = ("/lanes", "/buildings")  # logged once, at t = 0

RGBA: dict[str, tuple[float, float, float, float]] = {
    "lane": (0.3, 0.3, 0.33, 0.6), "boundary": (0.92, 0.92, 0.92, 1.0),
    "centre": (0.8, 0.75, 0.3, 0.7), "building": (0.6, 0.38, 0.25, 0.95),
    "infra_fov": (1.0, 0.8, 0.2, 0.15), "infra_edge": (1.0, 0.8, 0.2, 0.7),
    "ego_fov": (0.2, 0.6, 1.0, 0.8), "shadow": (0.05, 0.05, 0.12, 0.55),
    "cav": (0.1, 0.75, 0.25, 1.0), "other": (0.6, 0.6, 0.65, 1.0),
    "ego": (0.15, 0.45, 0.95, 0.95), "ext": (1.0, 0.55, 0.1, 0.95),
    "plan": (0.1, 0.95, 0.35, 1.0), "feasible": (0.2, 0.8, 0.3, 0.35),
    "risk": (0.95, 0.2, 0.2, 0.35), "rejected": (0.6, 0.6, 0.6, 0.2),
}  # fmt: skip

_DECISION_FIELDS = {  # PlanInfo field → JSON type ("number?": number or null for NaN, ±inf)
    "t": "number", "s": "number", "behavior": "string", "feasible": "boolean",
    "p_risk": "number?", "p_rel": "number?", "context": "string", "t_pga": "number?",
    "use_external": "boolean", "past_pnr": "boolean", "risk_relaxed": "boolean",
    "jerk_relaxed": "boolean", "n_ego": "integer", "n_ext": "integer", "total_ms": "number?",
    "jerk_next": "number?", "pass_name": "string",
}  # fmt: skip
_OPT = {"type": ["number", "null"]}
_JSON_SCHEMAS = {
    "/decision": {"title": "cavplan.Decision", "type": "object", "properties": {
        **{k: _OPT if v == "number?" else {"type": v} for k, v in _DECISION_FIELDS.items()},
        "evidence": {"type": ["object", "null"]}}},
    "/plan/profile": {"title": "cavplan.PlanProfile", "type": "object", "properties": {
        "t": {"type": "number"}, "t_rel": {"type": ["array", "null"], "items": {"type": "number"}},
        "s": {"type": "array", "items": _OPT}, "v": {"type": "array", "items": _OPT}}},
}  # fmt: skip


LAYOUT = Path(__file__).resolve().parents[1] / "data" / "foxglove_layout.json"  # Foxglove layout


def layout_path(log: str | os.PathLike) -> Path:
    """Where the Foxglove layout goes beside the log ``log``: ``NAME.layout.json``."""
    p = Path(log)
    return p.with_name(p.name.removesuffix(".mcap") + ".layout.json")


class LogError(ValueError):
    """An MCAP log that cannot be written or read (one-line message)."""


def _import(what: str):
    """The modules of the ``viz`` extra: "writer" (foxglove) or "reader" (mcap)."""
    try:
        if what == "writer":
            import foxglove
            import foxglove.channels
            import foxglove.messages

            return foxglove
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        return make_reader, McapError
    except ImportError as exc:
        raise LogError(_VIZ_MISSING) from exc


def log_time_ns(t: float) -> int:
    """Log time [ns] of simulation time ``t`` [s]: round(t · 1e9) (module docstring)."""
    if not (math.isfinite(t) and t >= 0.0):
        raise LogError(f"simulation times must be finite and ≥ 0 s, got {t}")
    return int(round(t * NS_PER_S))


def _num(x) -> float | None:
    """A JSON number (None for None, NaN and ±inf)."""
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _target_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.is_dir():
        raise LogError(f"cannot write the MCAP log {p}: it is a directory")
    if not p.parent.is_dir():
        raise LogError(f"cannot write the MCAP log {p}: directory {p.parent} does not exist")
    if not os.access(p.parent, os.W_OK):
        raise LogError(f"cannot write the MCAP log {p}: directory {p.parent} is not writable")
    return p


class _Draw:
    """Builders of the Foxglove messages (``foxglove.messages`` bound once); z [m]."""

    def __init__(self, fm):
        self.m = fm

    def stamp(self, ns: int):
        return self.m.Timestamp(sec=ns // NS_PER_S, nsec=ns % NS_PER_S)

    def color(self, key: str):
        r, g, b, a = RGBA[key]
        return self.m.Color(r=r, g=g, b=b, a=a)

    def quat(self, yaw: float):
        return self.m.Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))

    def pose(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0):
        pos = self.m.Vector3(x=float(x), y=float(y), z=float(z))
        return self.m.Pose(position=pos, orientation=self.quat(yaw))

    def points(self, xy, z: float) -> list:
        return [self.m.Point3(x=float(a), y=float(b), z=z) for a, b in np.reshape(xy, (-1, 2))]

    def line(self, xy, key: str, z: float, thickness: float = 0.15, loop: bool = False):
        kind = getattr(self.m.LinePrimitiveLineType, "LineLoop" if loop else "LineStrip")
        return self.m.LinePrimitive(type=kind, pose=self.pose(), thickness=thickness,
                                    scale_invariant=False, points=self.points(xy, z),
                                    color=self.color(key))  # fmt: skip

    def outlines(self, geom, key: str, z: float, thickness: float = 0.15) -> list:
        rings = [r for p in building_parts(geom) for r in (p.exterior, *p.interiors)]
        return [self.line(np.asarray(r.coords)[:-1, :2], key, z, thickness, True) for r in rings]

    def fill(self, geom, key: str, z: float) -> list:
        tri = triangulate(geom)
        if tri.shape[0] == 0:
            return []
        pts = self.points(tri, z)
        return [self.m.TriangleListPrimitive(pose=self.pose(), points=pts, color=self.color(key))]

    def cube(self, x, y, yaw, length, width, key: str):
        size = self.m.Vector3(x=float(length), y=float(width), z=VEHICLE_HEIGHT)
        pose = self.pose(x, y, 0.5 * VEHICLE_HEIGHT, float(yaw))
        return self.m.CubePrimitive(pose=pose, size=size, color=self.color(key))

    def spheres(self, xy, key: str, z: float, d: float = 1.0) -> list:
        size, c = self.m.Vector3(x=d, y=d, z=d), self.color(key)
        return [self.m.SpherePrimitive(pose=self.pose(a, b, z), size=size, color=c)
                for a, b in np.reshape(np.asarray(xy, dtype=float), (-1, 2))]  # fmt: skip

    def entity(self, ns: int, eid: str, meta: dict[str, str] | None = None, **primitives):
        kv = [self.m.KeyValuePair(key=k, value=v) for k, v in (meta or {}).items()]
        return self.m.SceneEntity(
            timestamp=self.stamp(ns), frame_id=FRAME_ID, id=eid, metadata=kv, **primitives
        )

    def update(self, ns: int, entities: list, clear: bool = True):
        """SceneUpdate of ``entities``; ``clear``: first delete the topic's older entities."""
        m = self.m
        kind = m.SceneEntityDeletionType.All
        dels = [m.SceneEntityDeletion(timestamp=self.stamp(ns), type=kind, id="")] if clear else []
        return m.SceneUpdate(deletions=dels, entities=entities)


def _static(d: _Draw, junction: Junction) -> list[tuple[str, object]]:
    """The /lanes and /buildings messages (at t = 0)."""
    lanes = []
    for lane in (junction.ego_lane, junction.target_lane, junction.opposite_lane):
        lines = [
            d.line(np.asarray(LineString(ref.xy).simplify(SIMPLIFY).coords), key, z, th)
            for ref, key, z, th in ((lane.left, "boundary", 0.02, 0.15),
                                    (lane.right, "boundary", 0.02, 0.15),
                                    (lane.centre, "centre", 0.015, 0.08))
        ]  # fmt: skip
        lanes.append(d.entity(0, lane.name, {"width_m": f"{lane.width:.3f}"}, lines=lines,
                              triangles=d.fill(lane.polygon, "lane", 0.0)))  # fmt: skip
    houses = [
        d.entity(0, f"building{i}", {"area_m2": f"{p.area:.1f}"},
                 triangles=d.fill(p, "building", 0.04), lines=d.outlines(p, "building", 0.05))
        for i, p in enumerate(building_parts(junction.house))
    ]  # fmt: skip
    return [("/lanes", d.update(0, lanes, False)), ("/buildings", d.update(0, houses, False))]


def _decision(p) -> dict:
    """The /decision message of PlanInfo ``p`` (JSON; NaN and ±inf as null)."""
    cast = {"number": _num, "number?": _num, "boolean": bool, "integer": int, "string": str}
    out = {k: cast[kind](getattr(p, k)) for k, kind in _DECISION_FIELDS.items()}
    ev = p.evidence
    out["evidence"] = dataclasses.asdict(ev) if dataclasses.is_dataclass(ev) else None
    return out


def _cycle(d: _Draw, ns: int, f, p, ctx: dict) -> list[tuple[str, object]]:
    """The messages of one planning cycle: Frame ``f`` and PlanInfo ``p`` at log time ``ns``."""
    ex, ey, eyaw, ev = (float(v) for v in f.ego[:4])
    sensor, junction = ctx["sensor"], ctx["junction"]
    fov = sensor_fov((ex, ey), eyaw, sensor.max_range, sensor.fov_half_angle)
    shadow = occlusion_shadow((ex, ey), ctx["buildings"], fov)
    infra = d.entity(ns, "infra", triangles=ctx["infra_fill"],
                     lines=d.outlines(junction.infra_fov, "infra_edge", 0.012))  # fmt: skip
    ego_fov = d.entity(ns, "ego", {"max_range_m": f"{sensor.max_range:g}"},
                       lines=d.outlines(fov, "ego_fov", 0.013, 0.2))  # fmt: skip
    hidden = d.entity(ns, "ego", {"area_m2": f"{shadow.area:.1f}"},
                      triangles=d.fill(shadow, "shadow", 0.03))  # fmt: skip
    length, width = ctx["size"]
    cav = d.cube(ex, ey, eyaw, length, width, "cav")
    vehicles = [d.entity(ns, "cav", {"v_mps": f"{ev:.3f}"}, cubes=[cav])]
    others = np.asarray(f.others, dtype=float).reshape(-1, 6)
    for vid, (x, y, yaw, v, ln, wd) in zip(f.other_ids, others, strict=True):
        box = d.cube(x, y, yaw, ln, wd, "other")
        vehicles.append(d.entity(ns, str(vid), {"v_mps": f"{v:.3f}"}, cubes=[box]))
    objects = {
        src: d.entity(ns, f"L_{src}", spheres=d.spheres(xy, src, z))
        for src, xy, z in (("ego", f.ego_objects, 1.9), ("ext", f.ext_objects, 2.6))
    }
    plan = d.entity(ns, "plan", {"behavior": str(p.behavior)},
                    lines=[d.line(f.plan_xy, "plan", 0.06, 0.3)])  # fmt: skip
    status = list(f.candidates_status)
    counts = {k: str(status.count(k)) for k in sorted(set(status))}
    cands = d.entity(ns, "candidates", counts, lines=[
        d.line(xy, st if st in ("feasible", "risk") else "rejected", 0.04, 0.08)
        for xy, st in zip(f.candidates_xy, status, strict=True)])  # fmt: skip
    s, v, grid = np.ravel(p.plan_s), np.ravel(p.plan_v), ctx["grid"]
    profile = {"t": float(f.t), "t_rel": grid.tolist() if grid.size == s.size else None,
               "s": [_num(x) for x in s], "v": [_num(x) for x in v]}  # fmt: skip
    tf = d.m.FrameTransform(
        timestamp=d.stamp(ns), parent_frame_id=FRAME_ID, child_frame_id=CAV_FRAME,
        translation=d.m.Vector3(x=ex, y=ey, z=0.0), rotation=d.quat(eyaw),
    )  # fmt: skip
    return [
        ("/fov", d.update(ns, [infra, ego_fov])),
        ("/occlusion", d.update(ns, [hidden])),
        ("/scene", d.update(ns, vehicles)),
        ("/objects/ego", d.update(ns, [objects["ego"]])),
        ("/objects/ext", d.update(ns, [objects["ext"]])),
        ("/plan", d.update(ns, [plan])),
        ("/candidates", d.update(ns, [cands])),
        ("/plan/profile", profile),
        ("/decision", _decision(p)),
        ("/tf", tf),
    ]


def _messages(d: _Draw, cycles, ctx: dict):
    """(log time [ns], [(topic, message), ...]) in the order of writing."""
    yield 0, _static(d, ctx["junction"])
    for f, p in cycles:
        ns = log_time_ns(f.t)
        yield ns, _cycle(d, ns, f, p, ctx)


def _frames_and_plans(episode) -> list[tuple[Any, Any]]:
    frames, plans = list(getattr(episode, "frames", None) or []), list(episode.plans)
    if not frames:
        raise LogError("the episode has no frames: run it with record_frames=True to log it")
    if len(frames) != len(plans) or any(abs(f.t - p.t) > 1e-9
                                        for f, p in zip(frames, plans, strict=True)):  # fmt: skip
        raise LogError("the episode's frames and plans do not match cycle by cycle")
    return list(zip(frames, plans, strict=True))


def write_episode_mcap(
    episode: Episode,
    junction: Junction,
    path: str | os.PathLike,
    planner_config: PlannerConfig | None = None,
    ego_sensor: SensorParams | None = None,
    metadata: dict[str, str] | None = None,
) -> dict:
    """Write ``episode`` (run on ``junction``, with frames) as an MCAP file at ``path``.

    ``planner_config`` gives the CAV's size [m] and the plan's time grid (default
    ``PlannerConfig()``, as in ``run_episode``); ``ego_sensor`` the ego's field of view
    (default ``EgoPerceptionParams().sensor``, as in the simulation). An existing file is
    replaced; the log is written to a temporary file beside it first, so a failed write leaves
    no partial log. ``metadata`` (text values) goes into the log as its metadata record
    ``cavplan.run``. Returns {"path", "frames", "t_end" [s], "channels": {topic: {"schema",
    "messages"}}}. Raises :class:`LogError` (module docstring)."""
    cycles = _frames_and_plans(episode)
    target = _target_path(path)
    foxglove = _import("writer")
    cfg = planner_config or PlannerConfig()
    d = _Draw(foxglove.messages)
    ctx = {
        "junction": junction,
        "sensor": ego_sensor or EgoPerceptionParams().sensor,
        "buildings": building_parts(junction.house),
        "infra_fill": d.fill(junction.infra_fov, "infra_fov", 0.01),
        "size": (cfg.vehicle.length, cfg.vehicle.width),
        "grid": time_grid(cfg.sampling.T_pred, cfg.sampling.dt),
    }
    counts = dict.fromkeys(TOPICS, 0)
    try:
        fd, tmp = tempfile.mkstemp(suffix=".mcap.part", dir=target.parent)
        os.close(fd)
    except OSError as exc:
        raise LogError(f"cannot write the MCAP log {target}: {exc.strerror or exc}") from exc
    context, writer, channels = foxglove.Context(), None, {}
    try:
        options = foxglove.mcap.MCAPWriteOptions(compression_threads=0)
        writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=context,
                                    writer_options=options)  # fmt: skip
        for topic, schema in TOPICS.items():
            if schema.startswith("foxglove."):  # the typed channel, e.g. SceneUpdateChannel
                typed = getattr(foxglove.channels, schema.split(".")[1] + "Channel")
                channels[topic] = typed(topic, context=context)
            else:
                js = _JSON_SCHEMAS[topic]
                channels[topic] = foxglove.Channel(topic, schema=js, context=context)
        if metadata:
            writer.write_metadata("cavplan.run", {str(k): str(v) for k, v in metadata.items()})
        for ns, batch in _messages(d, cycles, ctx):
            for topic, msg in batch:
                channels[topic].log(msg, log_time=ns)
                counts[topic] += 1
        writer.close()
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as a plain open() would create it (mkstemp: 0600)
        os.replace(tmp, target)
    except Exception as exc:
        with contextlib.suppress(Exception):
            if writer is not None:
                writer.close()
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, LogError):
            raise
        raise LogError(f"cannot write the MCAP log {target}: {first_line(exc)}") from exc
    finally:
        for ch in channels.values():
            ch.close()
    summary = {t: {"schema": TOPICS[t], "messages": n} for t, n in counts.items()}
    return {"path": str(target), "frames": len(cycles), "t_end": float(cycles[-1][0].t),
            "channels": summary}  # fmt: skip


def _iter_log(path: str | os.PathLike, topics: list[str] | None = None):
    """(schema, channel, message) of the MCAP file at ``path`` in file order."""
    make_reader, McapError = _import("reader")
    if not Path(path).is_file():
        raise LogError(f"no MCAP log at {path}")
    with Path(path).open("rb") as fh:
        try:
            yield from make_reader(fh).iter_messages(topics=topics, log_time_order=False)
        except (McapError, ValueError, EOFError, OSError) as exc:
            raise LogError(f"cannot read the MCAP log {path}: {first_line(exc)}") from exc


def read_mcap_summary(path: str | os.PathLike) -> dict[str, int]:
    """Number of messages per topic of the MCAP file at ``path`` (counted by reading them)."""
    counts: dict[str, int] = {}
    for _, channel, _ in _iter_log(path):
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def _protobuf_class(schema):
    """The protobuf message class of an MCAP schema record (a FileDescriptorSet)."""
    try:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    except ImportError as exc:
        raise LogError("decoding protobuf messages needs the 'protobuf' package") from exc
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    desc = pool.FindMessageTypeByName(schema.name)
    if hasattr(message_factory, "GetMessageClass"):  # protobuf ≥ 4.21
        return message_factory.GetMessageClass(desc)
    return message_factory.MessageFactory(pool).GetPrototype(desc)


def read_mcap_messages(path: str | os.PathLike, topic: str) -> list[tuple[int, Any]]:
    """The messages of ``topic`` in file order: (log time [ns], message), the message a dict for
    JSON channels and a protobuf message (decoded with the schema the file carries) for
    protobuf channels."""
    out: list[tuple[int, Any]] = []
    classes: dict[int, Any] = {}
    for schema, channel, msg in _iter_log(path, [topic]):
        if channel.message_encoding == "json":
            out.append((msg.log_time, json.loads(msg.data)))
            continue
        if channel.message_encoding != "protobuf" or schema is None:
            raise LogError(f"cannot decode {topic}: encoding {channel.message_encoding!r}")
        if schema.id not in classes:
            classes[schema.id] = _protobuf_class(schema)
        out.append((msg.log_time, classes[schema.id].FromString(msg.data)))
    return out
