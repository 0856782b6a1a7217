"""L_ext as an ETSI Collective Perception Message (TS 103 324 Release 2, UPER via asn1tools).

The ASN.1 modules are not part of the project; :func:`cavplan.v2x.cpm_asn1.compile_cpm_asn1`
loads them from a directory the user names and rewrites the traps 1 and 2 of asn1tools in memory
(see there). The application side of the traps is here: (1) vehicleSubClass is compiled as the
range 0..14, so the value set {0, 5..11, 14} is checked on encode and decode; (2) the container
list has no extension bit, so the rule "not both originatingVehicleContainer (1) and
originatingRsuContainer (2)" is checked on decode; (3) open types (``containerData``) are
encoded separately by container type and carried as bytes, and decoded again by ``containerId``.

Mapping of an :class:`ExternalMessage` (SI units, map frame x east / y north, whose origin is
the CPM reference position; the CPM's local frame of an RSU is taken as that ENU frame):

* ItsPduHeader: protocolVersion 2, messageId cpm (14), stationId = ``CpmParams.station_id``.
* ManagementContainer: referenceTime TimestampIts [ms] = ``epoch_ms`` + round(stamp·1000);
  referencePosition = (``origin_latitude``, ``origin_longitude``) [1e-7 deg], confidence
  ellipse and altitude "unavailable". Decoding requires the same reference position (a CPM
  relative to another origin is rejected, not re-projected) and rejects segmented CPMs.
* Containers: originatingRsuContainer (id 2, empty) and perceivedObjectContainer (id 5) with
  one PerceivedObject per object (at most 255). Other container types are ignored on decode.
* PerceivedObject: objectId (Identifier2B) = n of an id ``f"{id_prefix}{n}"``, n in 0..65535
  (other ids → CodecError; decoded ids are ``f"{id_prefix}{n}"``); measurementDeltaTime [ms] =
  round(timestamp·1000) − round(stamp·1000) in −2048..2047; position x, y as
  CartesianCoordinateLarge [0.01 m] in ±1310.70 m; velocity as cartesianVelocity
  (v·cos yaw, v·sin yaw) [0.01 m/s] in −163.82..163.81 m/s, decoded as the projection on the
  heading, v = vx·cos yaw + vy·sin yaw (keeps the sign of v); angles.zAngle [0.1 deg] =
  round(deg(yaw)·10) mod 3600, decoded to (−π, π], confidence unavailable; objectDimensionX =
  length, objectDimensionY = width [0.1 m] in 0.1..25.4 m, confidence unavailable;
  classification (confidence ``classification_confidence``) from ``cls``: car 5 passengerCar,
  bus 6, light_truck 7, truck 8 heavyTruck, trailer 9, special_vehicle 10, tram 11,
  agricultural 14 (vehicleSubClass); pedestrian, cyclist, motorcycle (vruSubClass); any other
  cls is sent as vehicleSubClass 0 and decoded as "unknown".
* Confidences are 95 % half-widths (the CDD default level): CoordinateConfidence [0.01 m] =
  ceil(1.96·sigma_pos / 0.01), SpeedConfidence [0.01 m/s] = ceil(1.96·sigma_v / 0.01), at least
  1; decoded σ = conf·0.01/1.96, i.e. never smaller than the original and at most 0.0051 m
  (m/s) larger. Beyond the top of the range (1.96σ > 40.94 m, > 1.25 m/s) the code outOfRange
  is sent, decoded as ``sigma_pos_unknown`` / ``sigma_v_unknown`` (conservative). Decoded
  sigma_pos is the larger of the x and y confidences.

``ObjectState.coast`` (time since the track's last measurement) has no CPM field and is not
sent: a decoded object has coast 0 (reliability then treats a coasting MEC track as measured).

Values outside a field's range raise :class:`CodecError` on encode (no silent clipping).
Round trip is approximate within the quanta: 0.005 m, ≈0.0075 m/s, 0.05 deg, 0.5 ms, 0.05 m.

Predictions: the CPM has no field for them. :meth:`CpmCodec.encode` returns a bundle, a
MessagePack map ``{"fmt": "cpm+pred/1", "seq": int, "cpm": <UPER CPM bytes>, "pred":
[[objectId, lane, t, mu, sigma], ...]}`` with t [s], mu [m], sigma [m] as little-endian
float32 bytes, and the sender's ``seq``. A companion rather than an ASN.1 extension because a
standard receiver would not understand such an extension anyway, and the CPM bytes stay standard
(:meth:`CpmCodec.encode_cpm` / :meth:`CpmCodec.decode_cpm` give and take the bare,
interoperable CPM; it has no sequence number, so ``decode_cpm`` sets seq = round(stamp·1000)).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cavplan.environment.external import ExternalMessage
from cavplan.environment.objects import LanePrediction, ObjectState
from cavplan.v2x.codec import CodecError, check_format_tag, one_line, prediction_arrays
from cavplan.v2x.cpm_asn1 import compile_cpm_asn1

BUNDLE_FORMAT = "cpm+pred/1"
Z95 = 1.959963984540054  # two-sided 95 % quantile of the normal distribution (CDD default level)

# Ranges of the CDD data elements used, without their special values (outOfRange, unavailable).
_TIMESTAMP_MAX = 4398046511103  # TimestampIts [ms]
_COORD = (-131071, 131070)  # CartesianCoordinateLarge [0.01 m]
_COORD_CONF_MAX, _COORD_CONF_OOR = 4094, 4095  # CoordinateConfidence [0.01 m]
_VEL = (-16382, 16381)  # VelocityComponentValue [0.01 m/s]
_SPEED_MAX = 16381  # SpeedValue [0.01 m/s]
_SPEED_CONF_MAX, _SPEED_CONF_OOR = 125, 126  # SpeedConfidence [0.01 m/s]
_DT = (-2048, 2047)  # DeltaTimeMilliSecondSigned [ms]
_ANGLE_MAX, _ANGLE_CONF_UNAVAILABLE = 3599, 127  # CartesianAngleValue [0.1 deg], AngleConfidence
_DIM, _DIM_CONF_UNAVAILABLE = (1, 254), 32  # ObjectDimensionValue [0.1 m], its confidence
_ID_MAX = 65535  # Identifier2B
_VEHICLE_ALLOWED = frozenset({0, 5, 6, 7, 8, 9, 10, 11, 14})  # trap 1: the value set

_VEHICLE_CLASSES = {
    "unknown": 0, "car": 5, "bus": 6, "light_truck": 7, "truck": 8, "trailer": 9,
    "special_vehicle": 10, "tram": 11, "agricultural": 14,
}  # fmt: skip
_VRU_CLASSES = {
    "pedestrian": ("pedestrian", "ordinary-pedestrian"),
    "cyclist": ("bicyclistAndLightVruVehicle", "bicyclist"),
    "motorcycle": ("motorcyclist", "motorcycle"),
}
_VEHICLE_NAMES = {v: k for k, v in _VEHICLE_CLASSES.items()}
_VRU_NAMES = {prof: name for name, (prof, _) in _VRU_CLASSES.items()}
_FIELDS = ("x", "y", "yaw", "v", "timestamp", "length", "width", "sigma_pos", "sigma_v")


class CpmParams(BaseModel):
    """Station, time, map-origin and decode-policy settings of the CPM codec (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    station_id: int = Field(1000, ge=0, le=4294967295, description="ItsPduHeader.stationId")
    epoch_ms: int = Field(
        631_152_005_000, ge=0, le=_TIMESTAMP_MAX,
        description="TimestampIts [ms, TAI since 2004-01-01] of planner time 0; default "
        "2024-01-01T00:00:00 UTC (incl. 5 leap seconds)",
    )  # fmt: skip
    origin_latitude: float = Field(52.2689, ge=-90, le=90, description="map origin, WGS84 [deg]")
    origin_longitude: float = Field(10.5268, ge=-180, lt=180, description="map origin [deg]")
    id_prefix: str = Field("mec", description="object ids are f'{id_prefix}{objectId}'")
    max_objects: int = Field(255, ge=0, le=255, description="most objects in one CPM")
    max_prediction_points: int = Field(10_000, ge=0, description="most points of a prediction")
    classification_confidence: int = Field(
        101, ge=1, le=101, description="ConfidenceLevel sent with the class [%], 101 unavailable"
    )
    sigma_pos_unknown: float = Field(
        25.0, ge=40.94 / Z95, description="σ_pos [m] decoded from CoordinateConfidence "
        "outOfRange/unavailable",
    )  # fmt: skip
    sigma_v_unknown: float = Field(
        2.0, ge=1.25 / Z95, description="σ_v [m/s] decoded from SpeedConfidence "
        "outOfRange/unavailable",
    )  # fmt: skip


class _PredEntry(msgspec.Struct, array_like=True):
    object_id: int
    lane: str
    t: bytes
    mu: bytes
    sigma: bytes


class _Bundle(msgspec.Struct):
    fmt: str
    seq: int
    cpm: bytes
    pred: list[_PredEntry]


_F4 = np.dtype("<f4")


def _check_range(objs, name: str, q: np.ndarray, lo: int, hi: int, raw, scale: float, unit: str):
    bad = ~((q >= lo) & (q <= hi))
    if bad.any():
        i = int(np.argmax(bad))
        raise CodecError(
            f"CPM encode: object {objs[i].id!r}: {name} = {raw[i]:.6g} {unit} outside the CPM "
            f"range {lo * scale:g}..{hi * scale:g} {unit}"
        )


def _in(where: str, name: str, value: int, lo: int, hi: int) -> int:
    if not lo <= value <= hi:
        raise CodecError(f"{where}: {name} = {value} outside {lo}..{hi}")
    return value


def _confidence(sigma: np.ndarray, quantum: float, top: int, oor: int) -> np.ndarray:
    """95 % half-width 1.96σ in units of ``quantum``, rounded up, ≥ 1; ``oor`` above ``top``."""
    c = np.maximum(np.ceil(Z95 * sigma / quantum - 1e-9), 1)
    return np.where(c > top, oor, c).astype(np.int64)


class CpmCodec:
    """L_ext as CPM (UPER) plus a MessagePack prediction companion (module docstring)."""

    name = "cpm"

    def __init__(self, asn1_dir: str | Path, params: CpmParams | None = None) -> None:
        self.params = p = params or CpmParams()
        self.spec = compile_cpm_asn1(asn1_dir)
        self._lat = round(p.origin_latitude * 1e7)
        self._lon = round(p.origin_longitude * 1e7)
        self._ref_position = {
            "latitude": self._lat,
            "longitude": self._lon,
            "positionConfidenceEllipse": {
                "semiMajorConfidence": 4095,
                "semiMinorConfidence": 4095,
                "semiMajorOrientation": 3601,
            },  # fmt: skip
            "altitude": {"altitudeValue": 800001, "altitudeConfidence": "unavailable"},
        }
        self._rsu = self._encode("OriginatingRsuContainer", {})
        self._bundle_encoder = msgspec.msgpack.Encoder()
        self._bundle_decoder = msgspec.msgpack.Decoder(_Bundle)

    # -- asn1tools calls, every failure as CodecError
    def _encode(self, type_name: str, value: Any) -> bytes:
        try:
            return self.spec.encode(type_name, value, check_types=False)
        except Exception as e:  # asn1tools raises EncodeError and plain Python errors
            raise CodecError(f"CPM encode: {type_name}: {one_line(e)}") from e

    def _decode(self, type_name: str, data: bytes, check: bool = False) -> Any:
        try:
            return self.spec.decode(type_name, data, check_constraints=check)
        except Exception as e:  # asn1tools raises DecodeError and plain Python errors
            raise CodecError(f"CPM decode: {type_name}: {one_line(e)}") from e

    def _object_number(self, oid: object) -> int:
        m = re.fullmatch(r"(.*?)([0-9]+)", oid) if isinstance(oid, str) else None
        n = int(m.group(2)) if m else -1
        if not 0 <= n <= _ID_MAX or oid != f"{self.params.id_prefix}{n}":
            raise CodecError(
                f"CPM encode: object id {oid!r} is not '{self.params.id_prefix}<n>' with n in "
                f"0..{_ID_MAX} (the CPM carries only n)"
            )
        return n

    def _encode_cpm(self, msg: ExternalMessage) -> tuple[bytes, list[int]]:
        p, objs = self.params, msg.objects
        if len(objs) > p.max_objects:
            raise CodecError(f"CPM encode: {len(objs)} objects > {p.max_objects}")
        try:
            stamp = float(msg.stamp)
        except (TypeError, ValueError) as e:
            raise CodecError(f"CPM encode: stamp not numeric: {one_line(e)}") from e
        ref_rel = round(stamp * 1000) if math.isfinite(stamp) else -1 - _TIMESTAMP_MAX
        if not 0 <= p.epoch_ms + ref_rel <= _TIMESTAMP_MAX:
            raise CodecError(f"CPM encode: stamp {stamp} s outside the TimestampIts range")
        ids = [self._object_number(o.id) for o in objs]
        if len(set(ids)) != len(ids):
            raise CodecError("CPM encode: duplicate object ids")
        try:
            f = np.array([[getattr(o, k) for k in _FIELDS] for o in objs], dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise CodecError(f"CPM encode: non-numeric object field: {one_line(e)}") from e
        f = f.reshape(len(objs), len(_FIELDS))
        if not np.isfinite(f).all():
            i, j = np.argwhere(~np.isfinite(f))[0]
            raise CodecError(f"CPM encode: object {objs[i].id!r}: non-finite {_FIELDS[j]}")
        x, y, yaw, v, ts, length, width, s_pos, s_v = f.T
        if (s_pos < 0).any() or (s_v < 0).any():
            i = int(np.argmax((s_pos < 0) | (s_v < 0)))
            raise CodecError(f"CPM encode: object {objs[i].id!r}: negative sigma_pos or sigma_v")
        with np.errstate(over="ignore", invalid="ignore"):
            xq, yq = np.rint(x * 100), np.rint(y * 100)
            vxq, vyq = np.rint(v * np.cos(yaw) * 100), np.rint(v * np.sin(yaw) * 100)
            dtq = np.rint(ts * 1000) - ref_rel
            lq, wq = np.rint(length * 10), np.rint(width * 10)
            aq = np.mod(np.rint(np.degrees(yaw) * 10), 3600)
        _check_range(objs, "x", xq, *_COORD, x, 0.01, "m")
        _check_range(objs, "y", yq, *_COORD, y, 0.01, "m")
        _check_range(objs, "v·cos(yaw)", vxq, *_VEL, v * np.cos(yaw), 0.01, "m/s")
        _check_range(objs, "v·sin(yaw)", vyq, *_VEL, v * np.sin(yaw), 0.01, "m/s")
        _check_range(objs, "timestamp − stamp", dtq, *_DT, ts - stamp, 0.001, "s")
        if not np.isfinite(aq).all():
            i = int(np.argmax(~np.isfinite(aq)))
            raise CodecError(f"CPM encode: object {objs[i].id!r}: yaw = {yaw[i]:.6g} rad too large")
        _check_range(objs, "length", lq, *_DIM, length, 0.1, "m")
        _check_range(objs, "width", wq, *_DIM, width, 0.1, "m")
        cp = _confidence(s_pos, 0.01, _COORD_CONF_MAX, _COORD_CONF_OOR).tolist()
        cv = _confidence(s_v, 0.01, _SPEED_CONF_MAX, _SPEED_CONF_OOR).tolist()
        conf = p.classification_confidence
        pos = [
            {"objectId": n, "measurementDeltaTime": dt,
             "position": {"xCoordinate": {"value": xi, "confidence": c},
                          "yCoordinate": {"value": yi, "confidence": c}},
             "velocity": ("cartesianVelocity", {"xVelocity": {"value": vx, "confidence": cvi},
                                                "yVelocity": {"value": vy, "confidence": cvi}}),
             "angles": {"zAngle": {"value": a, "confidence": _ANGLE_CONF_UNAVAILABLE}},
             "objectDimensionY": {"value": wi, "confidence": _DIM_CONF_UNAVAILABLE},
             "objectDimensionX": {"value": li, "confidence": _DIM_CONF_UNAVAILABLE},
             "classification": [{"objectClass": _object_class(o.cls), "confidence": conf}]}
            for o, n, dt, xi, yi, c, vx, vy, cvi, a, li, wi in zip(
                objs, ids, *(q.astype(np.int64).tolist() for q in (dtq, xq, yq)), cp,
                *(q.astype(np.int64).tolist() for q in (vxq, vyq)), cv,
                *(q.astype(np.int64).tolist() for q in (aq, lq, wq)), strict=True,
            )
        ]  # fmt: skip
        poc = {"numberOfPerceivedObjects": len(pos), "perceivedObjects": pos}
        poc_bytes = self._encode("PerceivedObjectContainer", poc)
        cpm = {
            "header": {"protocolVersion": 2, "messageId": 14, "stationId": p.station_id},
            "payload": {
                "managementContainer": {
                    "referenceTime": p.epoch_ms + ref_rel,
                    "referencePosition": self._ref_position,
                },
                "cpmContainers": [
                    {"containerId": 2, "containerData": self._rsu},
                    {"containerId": 5, "containerData": poc_bytes},
                ],
            },
        }
        return self._encode("CollectivePerceptionMessage", cpm), ids

    def encode_cpm(self, msg: ExternalMessage) -> bytes:
        """``msg`` as a bare UPER CPM (interoperable; no predictions, no seq); quantised as in the
        module docstring. :class:`CodecError` for values out of range, non-finite values, ids not
        of the form ``f"{id_prefix}{n}"``, more than ``max_objects`` objects."""
        return self._encode_cpm(msg)[0]

    def _decode_cpm(
        self, data: bytes, preds: dict[int, LanePrediction] | None = None
    ) -> tuple[ExternalMessage, list[int]]:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise CodecError(f"CPM decode: expected bytes, got {type(data).__name__}")
        if len(data) == 0:
            raise CodecError("CPM decode: empty input")
        top = self._decode("CollectivePerceptionMessage", bytes(data), check=True)
        if len(self._encode("CollectivePerceptionMessage", top)) != len(data):
            raise CodecError("CPM decode: length mismatch (trailing bytes or unknown extensions)")
        hdr, pl = top["header"], top["payload"]
        if (hdr["protocolVersion"], hdr["messageId"]) != (2, 14):
            raise CodecError(f"CPM decode: not a CPM v2 (header {hdr})")
        mc = pl["managementContainer"]
        if mc.get("segmentationInfo", {}).get("totalMsgNo", 1) > 1:
            raise CodecError("CPM decode: segmented CPMs are not supported")
        ref = mc["referencePosition"]
        if (ref["latitude"], ref["longitude"]) != (self._lat, self._lon):
            raise CodecError(
                f"CPM decode: reference position ({ref['latitude']}, {ref['longitude']}) "
                f"[1e-7 deg] is not the map origin ({self._lat}, {self._lon})"
            )
        ref_rel = mc["referenceTime"] - self.params.epoch_ms
        cids = [c["containerId"] for c in pl["cpmContainers"]]
        if len(set(cids)) != len(cids) or {1, 2} <= set(cids):
            raise CodecError(f"CPM decode: container ids {cids} (duplicates or both 1 and 2)")
        kinds = {1: "OriginatingVehicleContainer", 2: "OriginatingRsuContainer"}
        objs, ids = [], []
        for c in pl["cpmContainers"]:
            if c["containerId"] in kinds:
                self._decode(kinds[c["containerId"]], c["containerData"])
            elif c["containerId"] == 5:
                poc = self._decode("PerceivedObjectContainer", c["containerData"])
                if poc["numberOfPerceivedObjects"] != len(poc["perceivedObjects"]):
                    raise CodecError("CPM decode: numberOfPerceivedObjects ≠ list length")
                for i, po in enumerate(poc["perceivedObjects"]):
                    try:
                        n, obj = self._object_from_asn(i, po, ref_rel, preds)
                    except (KeyError, TypeError, IndexError, ValueError) as e:  # not CodecError
                        if isinstance(e, CodecError):
                            raise
                        raise CodecError(f"CPM decode: perceived object {i}: {one_line(e)}") from e
                    ids.append(n)
                    objs.append(obj)
        if len(set(ids)) != len(ids):
            raise CodecError("CPM decode: duplicate objectId")
        return ExternalMessage(stamp=ref_rel / 1000, seq=ref_rel, objects=tuple(objs)), ids

    def _object_from_asn(
        self, i: int, po: dict, ref_rel: int, preds: dict[int, LanePrediction] | None
    ) -> tuple[int, ObjectState]:
        p, where = self.params, f"CPM decode: perceived object {i}"
        try:
            n, dt, pos, (vkind, vel) = (po[k] for k in ("objectId", "measurementDeltaTime",
                                                          "position", "velocity"))  # fmt: skip
            z, dim_x, dim_y = po["angles"]["zAngle"], po["objectDimensionX"], po["objectDimensionY"]
            px, py = pos["xCoordinate"], pos["yCoordinate"]
        except KeyError as e:
            raise CodecError(f"{where}: required field {e.args[0]!r} missing") from e
        _in(where, "objectId", n, 0, _ID_MAX)
        _in(where, "measurementDeltaTime", dt, *_DT)
        yaw_deg = _in(where, "zAngle", z["value"], 0, _ANGLE_MAX) / 10
        yaw = math.radians(yaw_deg - 360 if yaw_deg > 180 else yaw_deg)
        if vkind == "cartesianVelocity":
            vx = _in(where, "xVelocity", vel["xVelocity"]["value"], *_VEL) / 100
            vy = _in(where, "yVelocity", vel["yVelocity"]["value"], *_VEL) / 100
            cv = max(vel["xVelocity"]["confidence"], vel["yVelocity"]["confidence"])
        else:  # polarVelocity
            speed = _in(where, "speedValue", vel["velocityMagnitude"]["speedValue"], 0, _SPEED_MAX)
            heading = math.radians(
                _in(where, "velocityDirection", vel["velocityDirection"]["value"], 0, _ANGLE_MAX)
                / 10
            )
            vx, vy = speed / 100 * math.cos(heading), speed / 100 * math.sin(heading)
            cv = vel["velocityMagnitude"]["speedConfidence"]
        cv = _in(where, "SpeedConfidence", cv, 1, _SPEED_CONF_OOR + 1)
        cp = _in(where, "CoordinateConfidence", max(px["confidence"], py["confidence"]), 1, 4096)
        return n, ObjectState(
            id=f"{p.id_prefix}{n}",
            x=_in(where, "xCoordinate", px["value"], *_COORD) / 100,
            y=_in(where, "yCoordinate", py["value"], *_COORD) / 100,
            yaw=yaw,
            v=vx * math.cos(yaw) + vy * math.sin(yaw),
            source="external",
            timestamp=(ref_rel + dt) / 1000,
            cls=_class_name(where, po.get("classification")),
            length=_in(where, "objectDimensionX", dim_x["value"], *_DIM) / 10,
            width=_in(where, "objectDimensionY", dim_y["value"], *_DIM) / 10,
            sigma_pos=cp / 100 / Z95 if cp <= _COORD_CONF_MAX else p.sigma_pos_unknown,
            sigma_v=cv / 100 / Z95 if cv <= _SPEED_CONF_MAX else p.sigma_v_unknown,
            prediction=preds.get(n) if preds else None,
        )

    def decode_cpm(self, data: bytes) -> ExternalMessage:
        """The message from a bare UPER CPM (no predictions; seq = round(stamp·1000) [ms]).
        :class:`CodecError` for malformed input, values out of range, a reference position other
        than the map origin, segmented CPMs, missing required fields (objectId, velocity,
        angles, objectDimensionX/Y)."""
        return self._decode_cpm(data)[0]

    def encode(self, msg: ExternalMessage) -> bytes:
        """``msg`` as the bundle {CPM, seq, float32 predictions} (module docstring)."""
        cpm, ids = self._encode_cpm(msg)
        try:
            seq = int(msg.seq)
        except (TypeError, ValueError) as e:
            raise CodecError(f"CPM encode: seq not an integer: {one_line(e)}") from e
        pred = []
        for o, n in zip(msg.objects, ids, strict=True):
            if o.prediction is None:
                continue
            arr = prediction_arrays(o.prediction, f"CPM encode: object {o.id!r}")
            if arr.shape[1] > self.params.max_prediction_points:
                raise CodecError(f"CPM encode: object {o.id!r}: too many prediction points")
            with np.errstate(over="ignore"):
                f4 = arr.astype(_F4)
            if not np.isfinite(f4).all():
                raise CodecError(f"CPM encode: object {o.id!r}: prediction overflows float32")
            pred.append(_PredEntry(n, o.prediction.lane, *(row.tobytes() for row in f4)))
        try:
            return self._bundle_encoder.encode(_Bundle(BUNDLE_FORMAT, seq, cpm, pred))
        except (msgspec.MsgspecError, OverflowError, TypeError) as e:
            raise CodecError(f"CPM encode: {one_line(e)}") from e

    def decode(self, data: bytes) -> ExternalMessage:
        """The message from a bundle made by :meth:`encode`; :class:`CodecError` otherwise."""
        check_format_tag(data, BUNDLE_FORMAT, "CPM bundle decode")
        try:
            b = self._bundle_decoder.decode(data)
        except msgspec.MsgspecError as e:
            raise CodecError(f"CPM bundle decode: {one_line(e)}") from e
        preds: dict[int, LanePrediction] = {}
        for e in b.pred:
            n = len(e.t)
            if e.object_id in preds or len(e.mu) != n or len(e.sigma) != n or n % 4:
                raise CodecError(
                    f"CPM bundle decode: prediction of objectId {e.object_id}: given twice, or "
                    f"byte lengths {[len(e.t), len(e.mu), len(e.sigma)]} unequal or not ×4"
                )
            if n // 4 > self.params.max_prediction_points:
                raise CodecError(f"CPM bundle decode: objectId {e.object_id}: too many points")
            arr = np.frombuffer(e.t + e.mu + e.sigma, dtype=_F4).astype(np.float64)
            if not np.isfinite(arr).all():
                raise CodecError(f"CPM bundle decode: objectId {e.object_id}: non-finite values")
            preds[e.object_id] = LanePrediction(e.lane, *arr.reshape(3, -1))
        msg, ids = self._decode_cpm(b.cpm, preds)
        if not preds.keys() <= set(ids):
            extra = sorted(preds.keys() - set(ids))
            raise CodecError(f"CPM bundle decode: predictions for objectIds {extra} not in the CPM")
        return ExternalMessage(stamp=msg.stamp, seq=b.seq, objects=msg.objects)


def _object_class(cls: str) -> tuple:
    """asn1tools value of ObjectClass for ``cls`` (module docstring); unknown → vehicle 0."""
    if cls in _VRU_CLASSES:
        return ("vruSubClass", _VRU_CLASSES[cls])
    return ("vehicleSubClass", _VEHICLE_CLASSES.get(cls, 0))


def _class_name(where: str, classes: list | None) -> str:
    """cls of the most confident ObjectClassWithConfidence (101 = unavailable counts as 0)."""
    if not classes:
        return "unknown"
    for c in classes:
        kind, value = c["objectClass"]
        if kind == "vehicleSubClass" and value not in _VEHICLE_ALLOWED:
            raise CodecError(f"{where}: vehicleSubClass {value} not in {sorted(_VEHICLE_ALLOWED)}")
    best = max(classes, key=lambda c: c["confidence"] if c["confidence"] <= 100 else 0)
    kind, value = best["objectClass"]
    if kind == "vehicleSubClass":
        return _VEHICLE_NAMES.get(value, "unknown")
    if kind == "vruSubClass":
        return _VRU_NAMES.get(value[0], "unknown")
    return "unknown"
