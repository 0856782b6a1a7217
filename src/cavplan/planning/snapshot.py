"""Planning snapshot files: one planning cycle's input (map, ego, objects, config) as YAML/JSON.

The format is chosen by the extension (``.yaml``, ``.yml``, ``.json``). Every model is frozen and
forbids unknown keys; floats must be finite (NaN/inf are rejected), speeds v ≥ 0 [m/s], standard
deviations ≥ 0 [m, m/s], p_rel ∈ [0, 1]. Schema (SI units; ``s`` is an arc length [m])::

    name: merge_empty                 # optional (default: the file's stem)
    description: "..."                # optional
    map: {builtin: occluded_yield_junction, params: {}}   # params: JunctionParams overrides
    t_now: 0.0                        # planner clock [s]
    p_rel: 0.98                       # reliability of the external source [0, 1]
    external: {connected: true, timestamp: 0.0}   # timestamp [s] defaults to t_now;
                                      # {connected: false} (the default) ignores L_ext
    ego: {s: 130.0, v: 4.2, a: 0.0}   # s along the ego route, OR {x, y, yaw, v, a}
    objects:                          # on a lane ("target", "opposite", "ego") by s, OR a pose
      - {id: car1, source: external, lane: target, s: 60.0, v: 8.0}
      - {id: car2, source: ego, x: 0.0, y: 1.75, yaw: 3.1416, v: 8.0, timestamp: 0.0}
        # optional per object: timestamp (default t_now) [s], sigma_pos [m], sigma_v [m/s],
        # length, width [m], cls, prediction: {lane, t: [...], mu: [...], sigma: [...]}
    config: {}                        # PlannerConfig overrides (nested mappings)

Every problem raises :class:`SnapshotError` with a one-line message ``FILE: FIELD.PATH: what``.
The parse is bounded: a file of at most 256 KiB (:data:`MAX_BYTES`), read only if it is a
regular file; at most 10,000 values (:data:`MAX_VALUES`, counted after YAML aliases are
expanded, so an alias bomb is refused before it is built) nested at most 32 deep
(:data:`MAX_DEPTH`); integers within ±2^53 (:data:`MAX_INT`).
"""

from __future__ import annotations

import json
import math
from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from cavplan.config import PlannerConfig
from cavplan.environment.objects import EgoState, LanePrediction, ObjectState, PlanningInput
from cavplan.io.safe_open import read_text
from cavplan.road.junction import BUILTIN_MAPS, Junction, load_builtin
from cavplan.road.path import ReferencePath

SUFFIXES = (".yaml", ".yml", ".json")
LaneName = Literal["target", "opposite", "ego"]
_MAX_REPORTED_ERRORS = 3
MAX_BYTES = 256 * 1024  # a snapshot file (the shipped ones are below 1 KiB)
MAX_VALUES = 10_000  # mappings, lists and scalars, YAML aliases expanded
MAX_DEPTH = 32  # nesting of mappings and lists
MAX_INT = 2**53  # larger integers are no count, index or length of a snapshot


class SnapshotError(ValueError):
    """A snapshot file cannot be read, parsed or validated (one-line message: file and field)."""


# ---------------------------------------------------------------------------- schema


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False)


def _form_error(message: str) -> PydanticCustomError:
    return PydanticCustomError("snapshot_form", message)


class MapSpec(_Model):
    """Built-in map by name; ``params`` are overrides of its parameter model (JunctionParams)."""

    builtin: str = "occluded_yield_junction"
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _known(self) -> MapSpec:
        if self.builtin not in BUILTIN_MAPS:
            known = ", ".join(sorted(BUILTIN_MAPS))
            raise _form_error(f"unknown built-in map '{self.builtin}'; known: {known}")
        return self


class ExternalSpec(_Model):
    """The external source L_ext: connected or not, time of its last message [s]."""

    connected: bool = False
    timestamp: float | None = None

    @model_validator(mode="after")
    def _timestamp_needs_connection(self) -> ExternalSpec:
        if not self.connected and self.timestamp is not None:
            raise _form_error("timestamp is only allowed with connected: true")
        return self


def _check_pose_form(obj: BaseModel, extra: str = "") -> None:
    """Exactly one of: ``s`` (plus ``lane`` for objects) or a full map pose x, y, yaw."""
    pose = {k: getattr(obj, k) for k in ("x", "y", "yaw")}
    given = [k for k, v in pose.items() if v is not None]
    if obj.s is not None:
        if given:
            raise _form_error(
                f"give either s{extra} or x, y, yaw, not both (got {', '.join(given)})"
            )
        return
    if len(given) != 3:
        missing = ", ".join(k for k, v in pose.items() if v is None)
        raise _form_error(f"give either s{extra} or a full pose x, y, yaw (missing {missing})")


class EgoSpec(_Model):
    """Ego state: ``s`` along the ego route [m] or a map pose (x, y [m], yaw [rad]); v [m/s],
    a [m/s²]."""

    s: float | None = None
    x: float | None = None
    y: float | None = None
    yaw: float | None = None
    v: float = Field(ge=0)
    a: float = 0.0

    @model_validator(mode="after")
    def _one_form(self) -> EgoSpec:
        _check_pose_form(self)
        return self


class PredictionSpec(_Model):
    """Gaussian prediction along ``lane``: μ(t) [m of lane s], σ(t) > 0 [m] at t [s] from the
    object's timestamp (strictly increasing, ≥ 2 samples)."""

    lane: LaneName | None = None
    t: list[float]
    mu: list[float]
    sigma: list[float]

    @model_validator(mode="after")
    def _shape(self) -> PredictionSpec:
        n = len(self.t)
        if n < 2 or len(self.mu) != n or len(self.sigma) != n:
            raise _form_error("t, mu and sigma must have the same length ≥ 2")
        if any(b <= a for a, b in zip(self.t, self.t[1:], strict=False)):
            raise _form_error("t must be strictly increasing")
        if any(sg <= 0 for sg in self.sigma):
            raise _form_error("sigma must be > 0")
        return self


class ObjectSpec(_Model):
    """One object of L_ego/L_ext: ``lane`` + ``s`` [m] (pose from the lane centre, heading along
    the lane) or a map pose; v ≥ 0 [m/s] along the heading; timestamp [s] (default t_now)."""

    id: str = Field(min_length=1)
    source: Literal["ego", "external"]
    lane: LaneName | None = None
    s: float | None = None
    x: float | None = None
    y: float | None = None
    yaw: float | None = None
    v: float = Field(ge=0)
    timestamp: float | None = None
    cls: str = "car"
    length: float = Field(4.5, gt=0)
    width: float = Field(1.8, gt=0)
    sigma_pos: float = Field(0.5, ge=0)
    sigma_v: float = Field(0.5, ge=0)
    prediction: PredictionSpec | None = None

    @model_validator(mode="after")
    def _one_form(self) -> ObjectSpec:
        _check_pose_form(self, " (with lane)")
        if self.s is not None and self.lane is None:
            raise _form_error("s needs a lane (target, opposite or ego)")
        if self.s is None and self.lane is not None:
            raise _form_error("lane needs s (or drop lane and give x, y, yaw)")
        if self.prediction is not None and self.prediction.lane is None and self.lane is None:
            raise _form_error("prediction.lane is required for an object given by its pose")
        return self


class Snapshot(_Model):
    """A validated planning snapshot; see the module docstring for the schema."""

    name: str | None = None
    description: str | None = None
    map: MapSpec = Field(default_factory=MapSpec)
    t_now: float = 0.0
    p_rel: float = Field(1.0, ge=0, le=1)
    external: ExternalSpec = Field(default_factory=ExternalSpec)
    ego: EgoSpec
    objects: list[ObjectSpec] = Field(default_factory=list)
    config: PlannerConfig = Field(default_factory=PlannerConfig)

    _source: str = PrivateAttr(default="<snapshot>")

    @field_validator("objects")
    @classmethod
    def _unique_ids(cls, objects: list[ObjectSpec]) -> list[ObjectSpec]:
        seen: set[str] = set()
        for i, obj in enumerate(objects):
            if obj.id in seen:
                raise _form_error(f"duplicate object id '{obj.id}' (objects.{i})")
            seen.add(obj.id)
        return objects

    @property
    def source(self) -> str:
        """The file this snapshot was loaded from (for messages)."""
        return self._source

    def _error(self, field: str, message: str) -> SnapshotError:
        return SnapshotError(f"{self._source}: {field}: {message}")

    def build_junction(self) -> Junction:
        """Build the snapshot's map (JunctionParams overrides validated by pydantic)."""
        try:
            return load_builtin(self.map.builtin, **self.map.params)
        except ValidationError as exc:
            raise SnapshotError(_format_errors(self._source, exc, ("map", "params"))) from None
        except (ValueError, TypeError) as exc:
            raise self._error("map", _one_line(str(exc))) from None

    def planner_config(self) -> PlannerConfig:
        """The PlannerConfig with the snapshot's overrides (defaults where none are given)."""
        return self.config

    def to_planning_input(self, junction: Junction) -> PlanningInput:
        """PlanningInput on ``junction``: poses from lane s, timestamps defaulted to t_now."""
        x, y, yaw = self._pose(junction, self.ego, "ego", "ego")
        ego = EgoState(x=x, y=y, yaw=yaw, v=self.ego.v, a=self.ego.a, timestamp=self.t_now)
        objects = tuple(
            self._object(junction, o, f"objects.{i}") for i, o in enumerate(self.objects)
        )
        ext = self.external
        ext_ts = (self.t_now if ext.timestamp is None else ext.timestamp) if ext.connected else None
        return PlanningInput(
            ego=ego, objects=objects, p_rel=self.p_rel, t_now=self.t_now, external_timestamp=ext_ts
        )

    def _pose(
        self, junction: Junction, spec: EgoSpec | ObjectSpec, lane: str | None, field: str
    ) -> tuple[float, float, float]:
        """Map pose (x [m], y [m], yaw [rad]) of a spec given by s on ``lane`` or by its pose."""
        if spec.s is None:
            return float(spec.x), float(spec.y), float(spec.yaw)
        path = lane_path(junction, lane)
        if not 0.0 <= spec.s <= path.length:
            raise self._error(
                f"{field}.s",
                f"{spec.s:g} m is outside the '{lane}' lane [0, {path.length:.2f}] m",
            )
        xy = path.point_at(spec.s)[0]
        return float(xy[0]), float(xy[1]), float(path.heading_at(spec.s)[0])

    def _object(self, junction: Junction, o: ObjectSpec, field: str) -> ObjectState:
        x, y, yaw = self._pose(junction, o, o.lane, field)
        pred = None
        if o.prediction is not None:
            p = o.prediction
            t, mu, sigma = (np.asarray(a, dtype=float) for a in (p.t, p.mu, p.sigma))
            pred = LanePrediction(lane=p.lane or o.lane, t=t, mu=mu, sigma=sigma)
        same = o.model_dump(include={"id", "v", "source", "cls", "length", "width"})
        same |= o.model_dump(include={"sigma_pos", "sigma_v"})
        ts = self.t_now if o.timestamp is None else o.timestamp
        return ObjectState(**same, x=x, y=y, yaw=yaw, timestamp=ts, prediction=pred)


def lane_path(junction: Junction, lane: str) -> ReferencePath:
    """Centre line of the named lane: "target", "opposite" or "ego" (the ego route)."""
    if lane == "ego":
        return junction.ego_route
    return {"target": junction.target_lane, "opposite": junction.opposite_lane}[lane].centre


# ---------------------------------------------------------------------------- reading


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc)


def _format_errors(source: str, exc: ValidationError, prefix: tuple[Any, ...] = ()) -> str:
    """One line: ``source: loc: msg`` for the first errors, plus a count of the rest."""
    parts = []
    errors = exc.errors(include_url=False)
    for err in errors[:_MAX_REPORTED_ERRORS]:
        loc = _loc(prefix + tuple(err["loc"]))
        msg = _one_line(err["msg"])
        parts.append(f"{loc}: {msg}" if loc else msg)
    more = len(errors) - _MAX_REPORTED_ERRORS
    tail = f" (and {more} more errors)" if more > 0 else ""
    return f"{source}: " + "; ".join(parts) + tail


def _find_non_finite(data: Any, loc: tuple[Any, ...] = ()) -> tuple[tuple[Any, ...], float] | None:
    """Location and value of the first NaN/inf float (or integer beyond ±MAX_INT) in nested
    dicts/lists, or None."""
    if isinstance(data, float) and not math.isfinite(data):
        return loc, data
    if isinstance(data, int) and not isinstance(data, bool) and abs(data) > MAX_INT:
        return loc, data
    if isinstance(data, dict):
        items = data.items()
    elif isinstance(data, list | tuple):
        items = enumerate(data)
    else:
        return None
    for key, value in items:
        hit = _find_non_finite(value, loc + (key,))
        if hit is not None:
            return hit
    return None


def _extent_error(data: Any) -> str | None:
    """Why parsed ``data`` is too large (more than MAX_VALUES values, nested deeper than
    MAX_DEPTH; a structure that contains itself is too deep), or None. Iterative: any depth."""
    count, stack = 0, [(data, 1)]
    while stack:
        value, depth = stack.pop()
        count += 1
        if count > MAX_VALUES:
            return f"more than {MAX_VALUES:,} values"
        if isinstance(value, dict | list | tuple):
            if depth > MAX_DEPTH:
                return f"nested too deep (more than {MAX_DEPTH} levels)"
            items = value.values() if isinstance(value, dict) else value
            stack.extend((v, depth + 1) for v in items)
    return None


def _yaml_extent_error(root: yaml.Node) -> str | None:
    """:func:`_extent_error` of the composed YAML graph, before it is constructed: an alias
    counts its anchor's values again (memoised, so a billion-laughs file is refused in time
    linear in its size), an alias inside its own anchor is a recursive alias."""
    done: dict[int, tuple[int, int]] = {}  # id(node) -> (values, depth) with aliases expanded
    open_ = set()  # ids of the nodes whose children are being counted
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, leaving = stack.pop()
        kids = [] if isinstance(node, yaml.ScalarNode) else node.value
        if isinstance(node, yaml.MappingNode):
            kids = [n for pair in kids for n in pair]
        if leaving:
            open_.discard(id(node))
            count = 1 + sum(done[id(k)][0] for k in kids)
            depth = (1 + max(done[id(k)][1] for k in kids)) if kids else 0
            if count > MAX_VALUES:
                return f"more than {MAX_VALUES:,} values (YAML aliases expanded)"
            if depth > MAX_DEPTH:
                return f"nested too deep (more than {MAX_DEPTH} levels)"
            done[id(node)] = (count, depth)
        elif id(node) in open_:
            return "nested too deep (a recursive YAML alias)"
        elif id(node) not in done:
            open_.add(id(node))
            stack.append((node, True))
            stack.extend((k, False) for k in kids if id(k) not in done)
    return None


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate mapping keys (they would silently override) and
    stops composing after MAX_VALUES nodes (the pure-Python parser takes ~50 µs a node)."""

    _composed = 0

    def compose_node(self, parent, index):
        self._composed += 1
        if self._composed > MAX_VALUES:
            mark = self.peek_event().start_mark
            raise yaml.composer.ComposerError(None, None, f"more than {MAX_VALUES:,} values", mark)
        return super().compose_node(parent, index)


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False):
    keys = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if not isinstance(key, str | int | float | bool | None):
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(None, None, "a key must be a string", mark)
        if key in keys:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key '{key}' (line {mark.line + 1})", mark
            )
        keys.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _json_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key '{key}'")
        out[key] = value
    return out


def _parse(text: str, suffix: str, source: str) -> Any:
    if suffix == ".json":
        try:
            return json.loads(text, object_pairs_hook=_json_pairs)
        except json.JSONDecodeError as exc:
            raise SnapshotError(
                f"{source}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
            ) from None
        except ValueError as exc:
            raise SnapshotError(f"{source}: invalid JSON: {exc}") from None
    loader = _UniqueKeyLoader(text)  # (yaml.load, with the extent checked before construction)
    try:
        node = loader.get_single_node()
        if node is not None and (why := _yaml_extent_error(node)) is not None:
            raise SnapshotError(f"{source}: cannot parse: {why}")
        return None if node is None else loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        what = getattr(exc, "problem", None) or str(exc)
        raise SnapshotError(f"{source}: invalid YAML{where}: {_one_line(str(what))}") from None
    except SnapshotError:
        raise
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise SnapshotError(f"{source}: invalid YAML: {_one_line(str(exc))}") from None
    finally:
        loader.dispose()


def parse_snapshot(data: Any, source: str = "<snapshot>") -> Snapshot:
    """Validate already-parsed data (a mapping) into a Snapshot, checked against its map."""
    if not isinstance(data, dict):
        kind = "empty" if data is None else type(data).__name__
        raise SnapshotError(f"{source}: top level must be a mapping, got {kind}")
    if (why := _extent_error(data)) is not None:
        raise SnapshotError(f"{source}: cannot parse: {why}")
    bad = _find_non_finite(data)
    if bad is not None and isinstance(bad[1], int):
        digits = len(str(abs(bad[1])))
        raise SnapshotError(f"{source}: {_loc(bad[0])}: integer of {digits} digits is too large")
    if bad is not None:
        raise SnapshotError(
            f"{source}: {_loc(bad[0])}: Input should be a finite number, got {bad[1]}"
        )
    try:
        snap = Snapshot.model_validate(data)
    except ValidationError as exc:
        raise SnapshotError(_format_errors(source, exc)) from None
    snap._source = source
    if snap.name is None:
        snap = snap.model_copy(update={"name": Path(source).stem})
        snap._source = source
    snap.to_planning_input(snap.build_junction())  # lane ranges and map parameters
    return snap


def load_snapshot(path: str | Path) -> Snapshot:
    """Read, parse and validate a snapshot file (format by extension: .yaml, .yml or .json).

    A path that is no regular file (a FIFO would block the read), a file larger than
    MAX_BYTES and data larger or nested deeper than the bounds of the module docstring (a
    recursive YAML alias, an alias bomb) are :class:`SnapshotError` as well."""
    p = Path(path)
    source = str(path)
    suffix = p.suffix.lower()
    if suffix not in SUFFIXES:
        raise SnapshotError(
            f"{source}: unsupported extension '{p.suffix}' (use {', '.join(SUFFIXES)})"
        )
    try:
        text = read_text(p, MAX_BYTES)
    except FileNotFoundError:
        raise SnapshotError(f"{source}: file not found") from None
    except OSError as exc:
        raise SnapshotError(f"{source}: cannot read: {_one_line(exc.strerror or str(exc))}"
                            ) from None  # fmt: skip
    try:
        return parse_snapshot(_parse(text, suffix, source), source)
    except RecursionError:
        raise SnapshotError(f"{source}: cannot parse: nested too deep") from None


# ---------------------------------------------------------------------------- shipped files

SNAPSHOT_DIR = Path(str(files("cavplan").joinpath("data", "snapshots")))
BUILTIN_SNAPSHOTS: dict[str, Path] = {p.stem: p for p in sorted(SNAPSHOT_DIR.glob("*.yaml"))}
BUILTIN_PREFIX = "builtin:"


def resolve(arg: str) -> Path:
    """Path of a snapshot given as a file path or ``builtin:NAME`` (a shipped snapshot)."""
    if arg.startswith(BUILTIN_PREFIX):
        name = arg[len(BUILTIN_PREFIX) :]
        if name not in BUILTIN_SNAPSHOTS:
            known = ", ".join(sorted(BUILTIN_SNAPSHOTS)) or "none"
            raise SnapshotError(f"unknown built-in snapshot '{name}'; known: {known}")
        return BUILTIN_SNAPSHOTS[name]
    return Path(arg)
