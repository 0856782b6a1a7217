"""Encoding of L_ext: the native MessagePack codec and the ETSI CPM (UPER) codec.

Independent truths: for the native codec, bit-exact equality of every float64 field and array
with the original (random objects over the whole finite float range); for the CPM codec, the
quanta of the CDD data elements (0.01 m, 0.01 m/s, 0.1 deg, 1 ms, 0.1 m, 95 % confidences
= 1.96 σ in 0.01 units rounded up) applied by hand to the original, float32 casting for the
predictions, the bit layout of UPER worked out by hand from the field widths (traps 1 and 2 of
/work/shared/asn1/README.md), and the asn1tools constraint checker on our own output. Units: SI.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import fields, replace
from pathlib import Path

import asn1tools
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from cavplan.environment.external import ExternalMessage
from cavplan.environment.objects import LanePrediction, ObjectState
from cavplan.v2x.codec import Codec, CodecError, NativeCodec, make_codec

ASN1_DIR = Path(__file__).resolve().parents[2] / "shared" / "asn1" / "etsi-cpm-ts103324" / "asn"
needs_asn1 = pytest.mark.skipif(
    not ASN1_DIR.is_dir(), reason=f"ETSI CPM ASN.1 modules not found at {ASN1_DIR}"
)
Z95 = 1.959963984540054
SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)  # fmt: skip


@pytest.fixture(scope="module")
def cpm():
    if not ASN1_DIR.is_dir():
        pytest.skip(f"ETSI CPM ASN.1 modules not found at {ASN1_DIR}")
    from cavplan.v2x.cpm import CpmCodec

    return CpmCodec(ASN1_DIR)


def _f(lo: float | None = None, hi: float | None = None):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _bits(data: bytes) -> str:
    return "".join(f"{b:08b}" for b in data)


def _msg(n: int, seed: int = 0, pred: bool = True, stamp: float = 12.345) -> ExternalMessage:
    rng = np.random.default_rng(seed)
    classes = ["car", "bus", "truck", "pedestrian", "cyclist", "tram"]
    objs = []
    for i in range(n):
        p = None
        if pred and i % 3 != 2:
            t = np.arange(1, 41) * 0.25
            p = LanePrediction(
                "target", t, rng.uniform(0, 200, t.size), rng.uniform(0.1, 4, t.size)
            )
        objs.append(
            ObjectState(
                id=f"mec{3 * i + 1}", x=rng.uniform(-1300, 1300), y=rng.uniform(-1300, 1300),
                yaw=rng.uniform(-np.pi, np.pi), v=rng.uniform(-5, 40), source="external",
                timestamp=stamp - rng.uniform(-0.5, 2.0), cls=classes[i % len(classes)],
                length=rng.uniform(0.5, 18), width=rng.uniform(0.4, 3), sigma_pos=rng.uniform(0, 3),
                sigma_v=rng.uniform(0, 1.2), prediction=p, coast=rng.uniform(0.0, 1.0),
            )
        )  # fmt: skip
    return ExternalMessage(stamp=stamp, seq=41 + n, objects=tuple(objs))


# ---------------------------------------------------------------------------- native codec


@st.composite
def native_messages(draw):
    objs = []
    for _ in range(draw(st.integers(0, 5))):
        pred = None
        if draw(st.booleans()):
            n = draw(st.integers(0, 12))
            arr = hnp.arrays(np.float64, n, elements=_f())
            pred = LanePrediction(draw(st.text(max_size=6)), draw(arr), draw(arr), draw(arr))
        vals = [draw(_f()) for _ in range(9)]
        objs.append(
            ObjectState(
                draw(st.text(max_size=8)), *vals[:4], draw(st.sampled_from(["ego", "external"])),
                vals[4], draw(st.text(max_size=8)), *vals[5:], prediction=pred,
                coast=draw(_f()),
            )
        )  # fmt: skip
    seq = draw(st.integers(-(2**63), 2**63 - 1))
    return ExternalMessage(stamp=draw(_f()), seq=seq, objects=tuple(objs))


def _same_bits(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)


def assert_exact(a: ExternalMessage, b: ExternalMessage) -> None:
    assert _same_bits(a.stamp, b.stamp) and a.seq == b.seq and len(a.objects) == len(b.objects)
    for oa, ob in zip(a.objects, b.objects, strict=True):
        for f in fields(ObjectState):
            va, vb = getattr(oa, f.name), getattr(ob, f.name)
            if f.name == "prediction":
                assert (va is None) == (vb is None)
                if va is not None:
                    assert va.lane == vb.lane
                    for k in ("t", "mu", "sigma"):
                        x, y = getattr(va, k), getattr(vb, k)
                        assert y.dtype == np.float64 and x.tobytes() == y.tobytes()
            elif isinstance(va, float):
                assert _same_bits(va, vb), f.name
            else:
                assert va == vb, f.name


@SETTINGS
@given(native_messages())
def test_native_round_trip_is_bit_exact(msg):
    c = NativeCodec()
    assert_exact(msg, c.decode(c.encode(msg)))


def test_native_round_trip_60_objects_with_and_without_predictions():
    c = make_codec()
    assert isinstance(c, Codec) and c.name == "native"
    for pred in (True, False):
        msg = _msg(60, seed=3, pred=pred)
        assert_exact(msg, c.decode(c.encode(msg)))


def test_native_lists_without_coast_decode_with_coast_zero():
    """An object array of the 13 fields before ``coast`` was added (cavplan-lext/1 as first
    written) decodes, with coast 0; the 14th element carries it."""
    raw = _native_raw(_msg(2))
    assert len(raw["objects"][0]) == 14 and raw["objects"][0][13] == _msg(2).objects[0].coast
    for o in raw["objects"]:
        del o[13]
    back = NativeCodec().decode(msgspec.msgpack.encode(raw))
    assert [o.coast for o in back.objects] == [0.0, 0.0]
    assert back.objects[0].x == _msg(2).objects[0].x


def _native_raw(msg: ExternalMessage) -> dict:
    return msgspec.msgpack.decode(NativeCodec().encode(msg))


@pytest.mark.parametrize(
    "mutate, text",
    [
        (lambda r: r["objects"][0].__setitem__(1, math.nan), "non-finite x"),
        (lambda r: r["objects"][0].__setitem__(10, math.inf), "non-finite sigma_pos"),
        (lambda r: r.__setitem__("stamp", math.nan), "non-finite stamp"),
        (lambda r: r["objects"][0][12].__setitem__(1, struct.pack("<d", math.nan) * 40), "finite"),
        (lambda r: r["objects"][0][12].__setitem__(2, b"\0" * 8), "byte lengths"),
        (lambda r: r.__setitem__("fmt", "cavplan-lext/2"), "format tag"),
        (lambda r: r.pop("fmt"), "not a valid"),
        (lambda r: r["objects"][0].__setitem__(5, "mec"), "Invalid enum value"),
        (lambda r: r["objects"][0].__setitem__(0, 7), "Expected `str`"),
        (lambda r: r.__setitem__("seq", 1.5), "seq"),
    ],
)
def test_native_decode_rejects_invalid_content(mutate, text):
    raw = _native_raw(_msg(2))
    mutate(raw)
    with pytest.raises(CodecError, match=text):
        NativeCodec().decode(msgspec.msgpack.encode(raw))


def test_native_encode_rejects_unrepresentable():
    c, base = NativeCodec(), _msg(2).objects[0]
    bad_pred = LanePrediction("l", np.array([0.0, 1.0]), np.array([1.0, np.nan]), np.ones(2))
    short = LanePrediction("l", np.array([0.0, 1.0]), np.ones(3), np.ones(2))
    for obj in (
        replace(base, x=math.nan), replace(base, v=math.inf), replace(base, prediction=bad_pred),
        replace(base, prediction=short), replace(base, source="other"),
    ):  # fmt: skip
        with pytest.raises(CodecError):
            c.encode(ExternalMessage(1.0, 1, (obj,)))
    with pytest.raises(CodecError, match="objects"):
        make_codec(max_objects=1).encode(_msg(2))
    with pytest.raises(CodecError, match="stamp"):
        c.encode(ExternalMessage(math.nan, 1, ()))


# ---------------------------------------------------------------------------- both codecs


@pytest.fixture(params=["native", "cpm", "cpm-bare"])
def decoder(request):
    if request.param == "native":
        c = NativeCodec()
        return c.encode, c.decode
    c = request.getfixturevalue("cpm")
    return (c.encode, c.decode) if request.param == "cpm" else (c.encode_cpm, c.decode_cpm)


def test_garbage_empty_and_truncated_input_raise_codec_error(decoder):
    encode, decode = decoder
    good = encode(_msg(3))
    for bad in [b"", b"\x00", b"\xff" * 7, bytearray(), 12, None]:
        with pytest.raises(CodecError):
            decode(bad)
    rng = np.random.default_rng(7)
    for _ in range(200):
        with pytest.raises(CodecError):
            decode(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
    step = max(1, len(good) // 150)
    for cut in range(0, len(good), step):
        with pytest.raises(CodecError):
            decode(good[:cut])
    with pytest.raises(CodecError):
        decode(good + b"\x00")


@SETTINGS
@given(st.binary(max_size=400), st.booleans())
def test_fuzzed_input_raises_only_codec_error(cpm, data, prefix):
    """Random bytes (optionally behind a valid CPM header): a message or CodecError, nothing
    else (asn1tools itself raises e.g. NotImplementedError or IndexError on such input)."""
    for decode in (NativeCodec().decode, cpm.decode, cpm.decode_cpm):
        try:
            out = decode(b"\x02\x0e" + data if prefix else data)
        except CodecError:
            continue
        assert isinstance(out, ExternalMessage)


# ---------------------------------------------------------------------------- CPM codec

CLASSES = [
    "car", "bus", "light_truck", "truck", "trailer", "special_vehicle", "tram", "agricultural",
    "pedestrian", "cyclist", "motorcycle", "unknown", "scooter",
]  # fmt: skip


@st.composite
def cpm_messages(draw, max_objects: int = 6):
    stamp = draw(_f(0, 1e5))
    n = draw(st.integers(0, max_objects))
    ids = draw(st.lists(st.integers(0, 65535), min_size=n, max_size=n, unique=True))
    objs = []
    for k in ids:
        pred = None
        if draw(st.booleans()):
            p = draw(st.integers(0, 10))
            arr = hnp.arrays(np.float64, p, elements=_f(-1e4, 1e4))
            pred = LanePrediction(draw(st.text(max_size=5)), draw(arr), draw(arr), draw(arr))
        objs.append(
            ObjectState(
                id=f"mec{k}", x=draw(_f(-1300, 1300)), y=draw(_f(-1300, 1300)),
                yaw=draw(_f(-10, 10)), v=draw(_f(-60, 60)), source="external",
                timestamp=stamp + draw(_f(-2.0, 2.0)), cls=draw(st.sampled_from(CLASSES)),
                length=draw(_f(0.1, 25.0)), width=draw(_f(0.1, 25.0)),
                sigma_pos=draw(_f(0, 22)), sigma_v=draw(_f(0, 1.5)), prediction=pred,
            )
        )  # fmt: skip
    return ExternalMessage(stamp=stamp, seq=draw(st.integers(0, 2**40)), objects=tuple(objs))


def assert_within_quanta(a: ExternalMessage, b: ExternalMessage, params, bare: bool) -> None:
    """Every decoded field of b within its CPM quantum of the original a (module docstring)."""
    assert abs(b.stamp - a.stamp) <= 5e-4 + 1e-9
    assert b.seq == (round(b.stamp * 1000) if bare else a.seq)
    assert len(a.objects) == len(b.objects)
    for oa, ob in zip(a.objects, b.objects, strict=True):
        assert ob.id == oa.id and ob.source == "external"
        assert ob.cls == (oa.cls if oa.cls in CLASSES[:-1] else "unknown")
        assert abs(ob.x - oa.x) <= 0.005 + 1e-9 and abs(ob.y - oa.y) <= 0.005 + 1e-9
        dyaw = (ob.yaw - oa.yaw + math.pi) % (2 * math.pi) - math.pi
        assert abs(dyaw) <= math.radians(0.05) + 1e-9 and -math.pi < ob.yaw <= math.pi
        # projection on the quantised heading: |Δ| ≤ 0.005 (|cos| + |sin|) + v (1 − cos Δyaw)
        assert abs(ob.v - oa.v) <= 0.005 * math.sqrt(2) + abs(oa.v) * 4e-7 + 1e-9
        assert abs(ob.timestamp - oa.timestamp) <= 5e-4 + 1e-9
        assert abs(ob.length - oa.length) <= 0.05 + 1e-9
        assert abs(ob.width - oa.width) <= 0.05 + 1e-9
        for s_a, s_b, top, unknown in (
            (oa.sigma_pos, ob.sigma_pos, 40.94, params.sigma_pos_unknown),
            (oa.sigma_v, ob.sigma_v, 1.25, params.sigma_v_unknown),
        ):
            assert s_b >= s_a - 1e-9  # conservative: never a smaller σ than sent
            if Z95 * s_a < top - 1e-6:
                assert s_b - s_a <= 0.01 / Z95 + 1e-9
            elif Z95 * s_a > top + 0.01 + 1e-6:
                assert s_b == unknown
        if bare or oa.prediction is None:
            assert ob.prediction is None
        else:
            pa, pb = oa.prediction, ob.prediction
            assert pb.lane == pa.lane
            for k in ("t", "mu", "sigma"):
                expect = np.asarray(getattr(pa, k)).astype(np.float32).astype(np.float64)
                assert np.array_equal(getattr(pb, k), expect)


@needs_asn1
@SETTINGS
@given(msg=cpm_messages())
def test_cpm_round_trip_within_quanta(cpm, msg):
    assert_within_quanta(msg, cpm.decode(cpm.encode(msg)), cpm.params, bare=False)
    bare = cpm.encode_cpm(msg)
    assert_within_quanta(msg, cpm.decode_cpm(bare), cpm.params, bare=True)
    # our output satisfies every constraint of the (patched) modules
    top = cpm.spec.decode("CollectivePerceptionMessage", bare, check_constraints=True)
    for c in top["payload"]["cpmContainers"]:
        name = {2: "OriginatingRsuContainer", 5: "PerceivedObjectContainer"}[c["containerId"]]
        cpm.spec.decode(name, c["containerData"], check_constraints=True)


@needs_asn1
@pytest.mark.parametrize("n", [5, 60])
def test_cpm_round_trip_5_and_60_objects(cpm, n):
    msg = _msg(n, seed=n)
    assert_within_quanta(msg, cpm.decode(cpm.encode(msg)), cpm.params, bare=False)
    assert_within_quanta(msg, cpm.decode_cpm(cpm.encode_cpm(msg)), cpm.params, bare=True)


@needs_asn1
def test_cpm_size_and_header(cpm):
    data = cpm.encode_cpm(_msg(3, pred=False))
    assert 60 <= len(data) <= 250  # README: ~120–130 bytes for 3 objects
    assert data[0] == 2 and data[1] == 14  # protocolVersion 2, messageId cpm, 8 bits each
    c = make_codec(ASN1_DIR, station_id=123456)
    assert c.name == "cpm" and isinstance(c, Codec)
    assert int(_bits(c.encode_cpm(_msg(1)))[16:48], 2) == 123456  # stationId, 32 bits


def _objects_with_classes(classes: list[str]) -> list[ExternalMessage]:
    m = _msg(1, pred=False)
    return [replace(m, objects=(replace(m.objects[0], cls=c),)) for c in classes]


@needs_asn1
def test_trap1_vehicle_subclass_is_a_4_bit_field(cpm):
    """Patched spec: CPMs that differ only in the vehicle class differ exactly in one 4-bit
    window that holds the class number in binary (found from unknown 0 vs truck 8, which differ
    in the window's top bit only). Unpatched spec (INTEGER(0..0)): passengerCar is a constraint
    violation, a class decodes as 0 or fails, and our bytes do not decode to passengerCar."""
    from cavplan.v2x.cpm_asn1 import compile_cpm_asn1

    vehicles = {"unknown": 0, "car": 5, "bus": 6, "light_truck": 7, "truck": 8, "trailer": 9,
                "special_vehicle": 10, "tram": 11, "agricultural": 14}  # fmt: skip
    msgs = _objects_with_classes(list(vehicles))
    bits = {c: _bits(cpm.encode_cpm(m)) for c, m in zip(vehicles, msgs, strict=True)}
    pairs = zip(bits["unknown"], bits["truck"], strict=True)
    diff = [i for i, (u, t) in enumerate(pairs) if u != t]
    assert len(diff) == 1
    p, b0 = diff[0], bits["unknown"]
    for c, k in vehicles.items():
        assert bits[c] == b0[:p] + f"{k:04b}" + b0[p + 4 :]
        assert cpm.decode_cpm(cpm.encode_cpm(msgs[list(vehicles).index(c)])).objects[0].cls == c

    raw = compile_cpm_asn1(ASN1_DIR, fix_vehicle_subclass=False)
    top = cpm.spec.decode("CollectivePerceptionMessage", cpm.encode_cpm(msgs[1]))
    poc_bytes = top["payload"]["cpmContainers"][1]["containerData"]
    poc = cpm.spec.decode("PerceivedObjectContainer", poc_bytes)
    cls_path = poc["perceivedObjects"][0]["classification"][0]
    assert cls_path["objectClass"] == ("vehicleSubClass", 5)
    with pytest.raises(asn1tools.ConstraintsError):
        raw.encode("PerceivedObjectContainer", poc, check_constraints=True)
    for k in (5, 6, 14):  # the unpatched decoder reads 0 bits: class 0 or an error comes back
        try:
            got = raw.decode("ObjectClass", raw.encode("ObjectClass", ("vehicleSubClass", k)))
        except (asn1tools.Error, NotImplementedError):
            got = None
        assert got in (None, ("vehicleSubClass", 0))
    try:
        got = raw.decode("PerceivedObjectContainer", poc_bytes)
    except (asn1tools.Error, NotImplementedError):  # the bits after the class are misread
        got = None
    if got is not None:
        assert got["perceivedObjects"][0].get("classification") != [cls_path]


@needs_asn1
def test_trap2_container_list_has_no_extension_bit(cpm):
    """The bit offset of cpmContainers, by hand: header 8+8+32; CpmPayload extension bit 1;
    ManagementContainer extension bit + 2 OPTIONAL bits 3, referenceTime 42 (0..2^42−1),
    latitude 31 (1 800 000 002 values), longitude 32 (3 600 000 002), PosConfidenceEllipse
    12+12+12, altitude 20 + 4: 217. There our bytes hold the count n−1 = 1 in 3 bits, then
    containerId 2 (as 2−1 in 4 bits) and the open type's 8-bit length 1. The unpatched module
    encodes the same value with exactly one extra 0 bit (the extension bit) at offset 217."""
    from cavplan.v2x.cpm_asn1 import compile_cpm_asn1

    ours = cpm.encode_cpm(_msg(3, pred=False))
    o = _bits(ours)
    assert o[217:220] == "001" and o[220:224] == "0001" and o[224:232] == "00000001"
    raw = compile_cpm_asn1(ASN1_DIR, fix_container_list=False)
    top = cpm.spec.decode("CollectivePerceptionMessage", ours)
    u = _bits(raw.encode("CollectivePerceptionMessage", top)) + "0" * 8
    assert u[:217] == o[:217] and u[217] == "0" and u[218 : 218 + len(o) - 217] == o[217:]


@needs_asn1
def test_cpm_encode_rejects_unrepresentable(cpm):
    base = _msg(1, pred=False).objects[0]
    nan_pred = LanePrediction("l", np.array([0.0, 1.0]), np.array([0.0, np.nan]), np.ones(2))
    cases = {
        "non-finite x": replace(base, x=math.nan),
        "non-finite sigma_v": replace(base, sigma_v=math.inf),
        "'car7'": replace(base, id="car7"),
        "'mec'": replace(base, id="mec"),
        "'mec70000'": replace(base, id="mec70000"),
        "'mec007'": replace(base, id="mec007"),
        "x = 1400": replace(base, x=1400.0),
        "v·cos": replace(base, v=200.0, yaw=0.0),
        "timestamp": replace(base, timestamp=base.timestamp + 3.0),
        "length": replace(base, length=30.0),
        "yaw = 1e+308": replace(base, yaw=1e308),
        "negative": replace(base, sigma_pos=-1.0),
        "prediction": replace(base, prediction=nan_pred),
    }
    for text, obj in cases.items():
        with pytest.raises(CodecError, match=re.escape(text)):
            cpm.encode(ExternalMessage(base.timestamp, 1, (obj,)))
    with pytest.raises(CodecError, match="duplicate"):
        cpm.encode_cpm(ExternalMessage(1.0, 1, (base, base)))
    many = tuple(replace(base, id=f"mec{i}") for i in range(256))
    with pytest.raises(CodecError, match="256 objects"):
        cpm.encode_cpm(ExternalMessage(base.timestamp, 1, many))


@needs_asn1
def test_cpm_decode_rejects_out_of_range_content(cpm):
    """CPMs built with asn1tools from our valid one, each with one defect."""
    spec, good = cpm.spec, cpm.encode_cpm(_msg(2, pred=False))
    top = spec.decode("CollectivePerceptionMessage", good)
    rsu, poc_data = (c["containerData"] for c in top["payload"]["cpmContainers"])
    po = spec.decode("PerceivedObjectContainer", poc_data)["perceivedObjects"]

    def cpm_with(objects=po, number=None, containers=None, header=None) -> bytes:
        poc = {"numberOfPerceivedObjects": len(objects) if number is None else number,
               "perceivedObjects": objects}  # fmt: skip
        data = spec.encode("PerceivedObjectContainer", poc)
        conts = containers or [{"containerId": 2, "containerData": rsu},
                               {"containerId": 5, "containerData": data}]  # fmt: skip
        value = {"header": header or top["header"],
                 "payload": {**top["payload"], "cpmContainers": conts}}  # fmt: skip
        return spec.encode("CollectivePerceptionMessage", value)

    def first(**changes) -> list[dict]:
        return [{k: v for k, v in {**po[0], **changes}.items() if v is not None}, po[1]]

    assert cpm.decode_cpm(cpm_with()) == cpm.decode_cpm(good)
    cls12 = [{"objectClass": ("vehicleSubClass", 12), "confidence": 101}]
    bad = {
        "vehicleSubClass 12": cpm_with(first(classification=cls12)),
        "zAngle = 3601": cpm_with(first(angles={"zAngle": {"value": 3601, "confidence": 127}})),
        "objectDimensionX = 256": cpm_with(first(objectDimensionX={"value": 256, "confidence": 1})),
        "'angles' missing": cpm_with(first(angles=None)),
        "'objectId' missing": cpm_with(first(objectId=None)),
        "duplicate objectId": cpm_with(first(objectId=po[1]["objectId"])),
        "numberOfPerceivedObjects": cpm_with(number=3),
        "both 1 and 2": cpm_with(containers=[{"containerId": 1, "containerData": b"\x00\x00"},
                                             *top["payload"]["cpmContainers"]]),
        "not a CPM v2": cpm_with(header={**top["header"], "protocolVersion": 1}),
    }  # fmt: skip
    for text, data in bad.items():
        with pytest.raises(CodecError, match=text):
            cpm.decode_cpm(data)
    from cavplan.v2x.cpm import CpmCodec, CpmParams

    with pytest.raises(CodecError, match="reference position"):
        CpmCodec(ASN1_DIR, CpmParams(origin_latitude=48.0)).decode_cpm(good)


@needs_asn1
def test_cpm_bundle_rejects_bad_companion(cpm):
    raw = msgspec.msgpack.decode(cpm.encode(_msg(2)))
    cases = {
        "format tag": {**raw, "fmt": "cpm+pred/2"},
        "non-finite": {**raw, "pred": [[raw["pred"][0][0], "l", *[struct.pack("<f", np.nan)] * 3]]},
        "not in the CPM": {**raw, "pred": [[65535, "l", b"", b"", b""]]},
        "unequal": {**raw, "pred": [[raw["pred"][0][0], "l", b"\0" * 4, b"", b""]]},
        "given twice": {**raw, "pred": [raw["pred"][0]] * 2},
        "Expected `bytes`": {**raw, "cpm": "text"},
    }
    for text, value in cases.items():
        with pytest.raises(CodecError, match=text):
            cpm.decode(msgspec.msgpack.encode(value))


# ---------------------------------------------------------------------------- ASN.1 directory


def test_missing_or_empty_asn1_directory(tmp_path):
    for d in (tmp_path / "nope", tmp_path):
        with pytest.raises(CodecError) as err:
            make_codec(d)
        assert "\n" not in str(err.value) and str(d) in str(err.value)


@needs_asn1
def test_rewrite_target_missing_is_reported(tmp_path):
    """Modules (copied to a temporary directory, outside the project) in which the text of trap
    1 or 2 is not found: CodecError naming the definition, no compile attempted."""
    from cavplan.v2x.cpm_asn1 import compile_cpm_asn1

    plain = "::= SEQUENCE (SIZE(1..8)) OF WrappedCpmContainer --"
    targets = {
        "vehicleSubClass": ("(unknown|passengerCar..tram|agricultural)", "(0..14)"),
        "ConstraintWrappedCpmContainers": ("::= WrappedCpmContainers", plain),
    }
    for name, (old, new) in targets.items():
        d = tmp_path / name
        for f in ASN1_DIR.rglob("*.asn"):
            out = d / f.relative_to(ASN1_DIR)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(f.read_text().replace(old, new))
        with pytest.raises(CodecError, match=f"expected definition of .*{name}.* not found"):
            compile_cpm_asn1(d)


@needs_asn1
def test_spec_compiled_once_per_directory(cpm):
    from cavplan.v2x.cpm_asn1 import compile_cpm_asn1

    assert compile_cpm_asn1(ASN1_DIR) is cpm.spec
    assert compile_cpm_asn1(str(ASN1_DIR) + "/") is cpm.spec
