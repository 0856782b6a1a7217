"""Encoding of the external environment model L_ext (one :class:`ExternalMessage`) to bytes.

Two codecs share one small interface (:class:`Codec`: ``name``, ``encode``, ``decode``):

* :class:`NativeCodec` (the default): the project's own MessagePack encoding (msgspec). Every
  field round-trips exactly: floats as IEEE float64, predictions as little-endian float64 byte
  strings. Layout: a map ``{"fmt": "cavplan-lext/1", "stamp": float [s], "seq": int,
  "objects": [...]}``; each object is an array ``[id, x, y, yaw, v, source, timestamp, cls,
  length, width, sigma_pos, sigma_v, prediction, coast]`` (coast [s] since the track's last
  measurement; optional on decode, default 0) in the units of
  :class:`~cavplan.environment.objects.ObjectState` (map frame [m], yaw [rad] CCW from east,
  v [m/s] along the heading, timestamp [s] on the planner clock, length/width [m], σ [m], [m/s]);
  ``prediction`` is ``None`` or ``[lane, t, mu, sigma]`` with t [s from the object's timestamp],
  mu [m of lane arc length], sigma [m] as float64 bytes.
* :class:`cavplan.v2x.cpm.CpmCodec`: the ETSI Collective Perception Message (TS 103 324
  Release 2) in UPER, compiled from a user-supplied ASN.1 directory
  (:mod:`cavplan.v2x.cpm_asn1`); see :mod:`cavplan.v2x.cpm` for its mapping and units.

:func:`make_codec` picks one: no ASN.1 directory → native, a directory → CPM.

Errors: anything that cannot be decoded into a valid message (garbage, truncation, wrong format
tag, wrong types, non-finite numbers, prediction arrays of unequal length, values out of range)
raises :class:`CodecError` with a one-line message, as does a message that cannot be represented
on encode (non-finite values, too many objects, ...). No other exception type leaves
``encode``/``decode``. The codecs do not judge plausibility (e.g. σ > 0, increasing t); that is
:meth:`ObjectState.is_finite`'s job on the receiving side.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import msgspec
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.environment.external import ExternalMessage
from cavplan.environment.objects import LanePrediction, ObjectState

NATIVE_FORMAT = "cavplan-lext/1"
_SOURCES = ("ego", "external")


class CodecError(ValueError):
    """L_ext could not be encoded or decoded (one-line message says why)."""


@runtime_checkable
class Codec(Protocol):
    """Turns an L_ext message into bytes and back."""

    name: str

    def encode(self, msg: ExternalMessage) -> bytes:
        """The message as bytes; :class:`CodecError` if it cannot be represented."""

    def decode(self, data: bytes) -> ExternalMessage:
        """The message from bytes; :class:`CodecError` for any malformed input."""


def one_line(exc: BaseException, limit: int = 240) -> str:
    """The message of ``exc`` with whitespace collapsed to one line, at most ``limit`` chars."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"


def prediction_arrays(pred: LanePrediction, where: str) -> np.ndarray:
    """Rows (t [s], mu [m], sigma [m]) of ``pred`` as a finite float64 array of shape (3, P)."""
    if not isinstance(pred.lane, str):
        raise CodecError(f"{where}: prediction lane must be a str, got {type(pred.lane).__name__}")
    try:
        arrs = [np.asarray(a, dtype=np.float64) for a in (pred.t, pred.mu, pred.sigma)]
    except (TypeError, ValueError) as e:
        raise CodecError(f"{where}: prediction arrays are not numeric: {one_line(e)}") from e
    if any(a.ndim != 1 for a in arrs) or not arrs[0].size == arrs[1].size == arrs[2].size:
        shapes = [a.shape for a in arrs]
        raise CodecError(f"{where}: prediction t, mu, sigma must be 1-D of equal length: {shapes}")
    out = np.concatenate(arrs).reshape(3, -1)
    if not np.isfinite(out).all():
        raise CodecError(f"{where}: prediction contains non-finite values")
    return out


# ---------------------------------------------------------------------------- native codec


class NativeParams(BaseModel):
    """Limits of the native codec (guards against absurd or hostile messages)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_objects: int = Field(4096, ge=0, description="most objects in one message")
    max_prediction_points: int = Field(
        100_000, ge=0, description="most points (len t) of one object's prediction"
    )


class _Tag(msgspec.Struct):
    fmt: str


class _NativePrediction(msgspec.Struct, array_like=True):
    lane: str
    t: bytes
    mu: bytes
    sigma: bytes


class _NativeObject(msgspec.Struct, array_like=True):
    id: str
    x: float
    y: float
    yaw: float
    v: float
    source: Literal["ego", "external"]
    timestamp: float
    cls: str
    length: float
    width: float
    sigma_pos: float
    sigma_v: float
    prediction: _NativePrediction | None
    coast: float = 0.0  # trailing and optional: lists of cavplan-lext/1 without it decode


class _NativeMessage(msgspec.Struct):
    fmt: str
    stamp: float
    seq: int
    objects: list[_NativeObject]


_NATIVE_FLOATS = (
    "x", "y", "yaw", "v", "timestamp", "length", "width", "sigma_pos", "sigma_v", "coast"
)  # fmt: skip
_F8 = np.dtype("<f8")


def _native_object(o: ObjectState, p: NativeParams) -> _NativeObject:
    where = f"native encode: object {o.id!r}"
    if not isinstance(o.id, str) or not isinstance(o.cls, str) or o.source not in _SOURCES:
        raise CodecError(f"{where}: id and cls must be str and source one of {_SOURCES}")
    try:
        vals = [float(getattr(o, k)) for k in _NATIVE_FLOATS]
    except (TypeError, ValueError) as e:
        raise CodecError(f"{where}: non-numeric field: {one_line(e)}") from e
    if not np.isfinite(vals).all():
        bad = [k for k, x in zip(_NATIVE_FLOATS, vals, strict=True) if not np.isfinite(x)]
        raise CodecError(f"{where}: non-finite {', '.join(bad)}")
    pred = None
    if o.prediction is not None:
        arr = prediction_arrays(o.prediction, where).astype(_F8, copy=False)
        if arr.shape[1] > p.max_prediction_points:
            raise CodecError(f"{where}: more than {p.max_prediction_points} prediction points")
        pred = _NativePrediction(o.prediction.lane, *(row.tobytes() for row in arr))
    return _NativeObject(o.id, *vals[:4], o.source, vals[4], o.cls, *vals[5:9], pred, vals[9])


def _state_from_native(o: _NativeObject, where: str, p: NativeParams) -> ObjectState:
    vals = [getattr(o, k) for k in _NATIVE_FLOATS]
    if not np.isfinite(vals).all():
        bad = [k for k, x in zip(_NATIVE_FLOATS, vals, strict=True) if not np.isfinite(x)]
        raise CodecError(f"{where}: non-finite {', '.join(bad)}")
    pred = None
    if o.prediction is not None:
        q = o.prediction
        n = len(q.t)
        if len(q.mu) != n or len(q.sigma) != n or n % 8:
            sizes = [len(q.t), len(q.mu), len(q.sigma)]
            raise CodecError(f"{where}: prediction byte lengths {sizes} not equal multiples of 8")
        if n // 8 > p.max_prediction_points:
            raise CodecError(f"{where}: more than {p.max_prediction_points} prediction points")
        arr = np.frombuffer(q.t + q.mu + q.sigma, dtype=_F8).astype(np.float64)
        if not np.isfinite(arr).all():
            raise CodecError(f"{where}: prediction contains non-finite values")
        pred = LanePrediction(q.lane, *arr.reshape(3, -1))
    return ObjectState(
        id=o.id, x=o.x, y=o.y, yaw=o.yaw, v=o.v, source=o.source, timestamp=o.timestamp,
        cls=o.cls, length=o.length, width=o.width, sigma_pos=o.sigma_pos, sigma_v=o.sigma_v,
        prediction=pred, coast=o.coast,
    )  # fmt: skip


def check_format_tag(data: bytes, expected: str, what: str) -> None:
    """Raise :class:`CodecError` unless ``data`` is a MessagePack map with ``fmt == expected``."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise CodecError(f"{what}: expected bytes, got {type(data).__name__}")
    if len(data) == 0:
        raise CodecError(f"{what}: empty input")
    try:
        tag = msgspec.msgpack.decode(data, type=_Tag)
    except msgspec.MsgspecError as e:
        raise CodecError(f"{what}: not a valid {expected} message: {one_line(e)}") from e
    if tag.fmt != expected:
        raise CodecError(f"{what}: format tag {tag.fmt!r}, expected {expected!r}")


class NativeCodec:
    """Exact MessagePack encoding of L_ext (module docstring)."""

    name = "native"

    def __init__(self, params: NativeParams | None = None) -> None:
        self.params = params or NativeParams()
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder = msgspec.msgpack.Decoder(_NativeMessage)

    def encode(self, msg: ExternalMessage) -> bytes:
        """``msg`` as MessagePack bytes, every field exact (float64); :class:`CodecError` if not
        representable (non-finite value, too many objects or points, wrong field types)."""
        p = self.params
        if len(msg.objects) > p.max_objects:
            raise CodecError(f"native encode: {len(msg.objects)} objects > {p.max_objects}")
        try:
            stamp, seq = float(msg.stamp), int(msg.seq)
        except (TypeError, ValueError) as e:
            raise CodecError(f"native encode: stamp/seq not numeric: {one_line(e)}") from e
        if not np.isfinite(stamp):
            raise CodecError(f"native encode: non-finite stamp {stamp}")
        objs = [_native_object(o, p) for o in msg.objects]
        try:
            return self._encoder.encode(_NativeMessage(NATIVE_FORMAT, stamp, seq, objs))
        except (msgspec.MsgspecError, OverflowError, TypeError) as e:
            raise CodecError(f"native encode: {one_line(e)}") from e

    def decode(self, data: bytes) -> ExternalMessage:
        """The message encoded by :meth:`encode`; :class:`CodecError` for anything else."""
        check_format_tag(data, NATIVE_FORMAT, "native decode")
        try:
            m = self._decoder.decode(data)
        except msgspec.MsgspecError as e:
            raise CodecError(f"native decode: {one_line(e)}") from e
        if len(m.objects) > self.params.max_objects:
            raise CodecError(f"native decode: more than {self.params.max_objects} objects")
        if not np.isfinite(m.stamp):
            raise CodecError(f"native decode: non-finite stamp {m.stamp}")
        objs = tuple(
            _state_from_native(o, f"native decode: object {i} ({o.id!r})", self.params)
            for i, o in enumerate(m.objects)
        )
        return ExternalMessage(stamp=m.stamp, seq=m.seq, objects=objs)


def make_codec(asn1_dir: str | Path | None = None, **options: Any) -> Codec:
    """The L_ext codec: native MessagePack if ``asn1_dir`` is None, else the ETSI CPM (UPER)
    compiled from the ``*.asn`` modules under ``asn1_dir``.

    ``options`` are fields of :class:`NativeParams` or :class:`cavplan.v2x.cpm.CpmParams`
    (pydantic validation error for an unknown option or a bad value). The CPM specification is
    compiled once per directory; a missing or unusable directory raises :class:`CodecError`.
    """
    if asn1_dir is None:
        return NativeCodec(NativeParams(**options))
    from cavplan.v2x.cpm import CpmCodec, CpmParams  # asn1tools only when the CPM is used

    return CpmCodec(asn1_dir, CpmParams(**options))
