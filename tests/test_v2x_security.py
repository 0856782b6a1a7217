"""Properties of the signed V2X envelope (:mod:`cavplan.v2x.security`) and `cavplan keys`.

Each rejection test checks that the message is refused, that it is counted under exactly the
expected kind and that nothing else changed (no exception, no acceptance).
"""

from __future__ import annotations

import os
import stat

import msgspec
import pytest
from cryptography.hazmat.primitives.asymmetric import ec
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from typer.testing import CliRunner

from cavplan.cli.keys import keys_app
from cavplan.v2x.keys import (
    KeyFileError,
    generate_keys,
    load_private_key,
    load_public_key,
    load_trust_store,
)
from cavplan.v2x.security import (
    Envelope,
    Rejection,
    Signer,
    Verified,
    Verifier,
    VerifierParams,
    to_be_signed,
    wrap_unsigned,
)

KEY = ec.generate_private_key(ec.SECP256R1())
OTHER_KEY = ec.generate_private_key(ec.SECP256R1())
PAYLOAD = bytes(range(256)) * 4  # 1 kB
T0 = 100.0  # [s]
PARAMS = VerifierParams()


def verifier(**params) -> Verifier:
    return Verifier({"mec1": KEY.public_key()}, VerifierParams(**params))


def only(kind: str) -> dict[str, int]:
    """Counter values with one message counted under ``kind``."""
    counts = dict.fromkeys(verifier().counts.as_dict(), 0)
    counts[kind] = 1
    return counts


def assert_rejected(v: Verifier, data: bytes, kind: str, t_now: float = T0) -> None:
    before = v.counts.as_dict()
    assert v.open(data, t_now) is None
    after = v.counts.as_dict()
    assert {k: after[k] - before[k] for k in after} == only(kind)


def envelope(data: bytes) -> Envelope:
    return msgspec.msgpack.decode(data, type=Envelope)


def reencode(data: bytes, **changes) -> bytes:
    return msgspec.msgpack.encode(msgspec.structs.replace(envelope(data), **changes))


# ---------------------------------------------------------------------------- acceptance


def test_signed_message_round_trips_payload_and_header():
    signer = Signer("mec1", KEY, first_seq=7)
    v = verifier()
    got = v.open(signer.sign(PAYLOAD, T0 - 0.1), T0)
    assert got == Verified(PAYLOAD, "mec1", T0 - 0.1, 7, authenticated=True)
    got = v.open(signer.sign(b"", T0), T0)
    assert got == Verified(b"", "mec1", T0, 8, authenticated=True)
    assert v.counts.as_dict() == {**only("accepted"), "accepted": 2}
    assert v.counts.rejected == 0


def test_envelope_fields_and_signature_over_canonical_bytes():
    data = Signer("mec1", KEY).sign(PAYLOAD, T0)
    env = envelope(data)
    assert (env.version, env.signer, env.t_gen, env.seq) == (2, "mec1", T0, 0)
    assert len(env.signature) == 64 and len(data) - len(PAYLOAD) < 140
    tbs = to_be_signed(env.version, env.signer, env.t_gen, env.seq, env.digest, env.session)
    assert tbs != to_be_signed(env.version, env.signer, env.t_gen, env.seq + 1, env.digest,
                               env.session)  # fmt: skip
    assert tbs != to_be_signed(env.version, "mec", env.t_gen, env.seq, env.digest, env.session)
    assert tbs != to_be_signed(env.version, env.signer, env.t_gen, env.seq, env.digest,
                               env.session + 1)  # fmt: skip


def test_sequence_numbers_strictly_increase_per_signer():
    signer = Signer("mec1", KEY)
    seqs = [envelope(signer.sign(b"x", T0)).seq for _ in range(5)]
    assert seqs == [0, 1, 2, 3, 4] and signer.next_seq == 5


# ---------------------------------------------------------------------------- rejections


SIGNED = Signer("mec1", KEY).sign(PAYLOAD, T0)


@pytest.mark.parametrize(
    ("changes", "kind"),
    [
        ({"payload": PAYLOAD[:-1] + b"\x00"}, "bad_signature"),  # digest mismatch
        ({"t_gen": T0 - 0.01}, "bad_signature"),
        ({"seq": 1}, "bad_signature"),
        ({"signer": "mec2"}, "unknown_signer"),
        ({"signature": b"\x01" * 64}, "bad_signature"),
        ({"signature": b"\x00" * 64}, "bad_signature"),  # r = s = 0
        ({"signature": b"\x01" * 63}, "bad_signature"),
        ({"signature": None}, "unsigned"),
        ({"version": 1}, "malformed"),  # the format without session
        ({"version": 3}, "malformed"),
        ({"session": 1}, "bad_signature"),
        ({"digest": b"\x00" * 31}, "malformed"),
        ({"t_gen": float("nan")}, "malformed"),
    ],
)
def test_tampered_envelope_is_rejected_under_its_kind(changes, kind):
    assert_rejected(verifier(), reencode(SIGNED, **changes), kind)


def test_tampered_payload_with_matching_digest_breaks_signature():
    import hashlib

    fake = b"other payload"
    data = reencode(SIGNED, payload=fake, digest=hashlib.sha256(fake).digest())
    assert_rejected(verifier(), data, "bad_signature")


def test_signature_by_another_key_is_rejected():
    assert_rejected(verifier(), Signer("mec1", OTHER_KEY).sign(PAYLOAD, T0), "bad_signature")


def test_signer_known_under_another_id_is_rejected():
    v = Verifier({"mec1": KEY.public_key(), "mec2": OTHER_KEY.public_key()}, PARAMS)
    assert_rejected(v, Signer("mec2", KEY).sign(PAYLOAD, T0), "bad_signature")


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",
        SIGNED[:-1],
        SIGNED[: len(SIGNED) // 2],
        SIGNED + b"\x00",
        PAYLOAD,  # a plain payload without envelope
        os.urandom(300),
        msgspec.msgpack.encode([1, "mec1", T0, 0]),
        msgspec.msgpack.encode({"payload": PAYLOAD}),
        msgspec.msgpack.encode(list(envelope(SIGNED).__struct_fields__)),
    ],
    ids=["empty", "bad-opcode", "minus-1", "half", "trailing", "plain", "random", "short", "map",
         "names"],
)  # fmt: skip
def test_non_envelopes_are_malformed(data):
    assert_rejected(verifier(), data, "malformed")


def test_unsigned_envelope_rejected_unless_no_security_mode():
    data = wrap_unsigned(PAYLOAD, T0, "mec1", seq=3)
    assert_rejected(verifier(), data, "unsigned")
    got = verifier(require_signature=False).open(data, T0)
    assert got == Verified(PAYLOAD, "mec1", T0, 3, authenticated=False)
    corrupted = reencode(data, payload=b"x" + PAYLOAD[1:])
    assert_rejected(verifier(require_signature=False), corrupted, "bad_signature")


def test_no_security_mode_still_verifies_signed_messages():
    v = verifier(require_signature=False)
    assert v.open(SIGNED, T0) is not None
    assert_rejected(v, Signer("mec1", OTHER_KEY, first_seq=1).sign(PAYLOAD, T0), "bad_signature")
    assert_rejected(v, Signer("mec9", KEY).sign(PAYLOAD, T0), "unknown_signer")
    unsigned = Signer("x", None)
    assert v.open(unsigned.sign(b"a", T0), T0).seq == 0
    assert_rejected(v, wrap_unsigned(b"b", T0, "x", seq=0), "replayed")


def test_program_errors_raise():
    v = verifier()
    with pytest.raises(TypeError):
        v.open("not bytes", T0)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        v.open(SIGNED, float("nan"))
    with pytest.raises(ValueError):
        Signer("mec1", KEY).sign(b"x", float("inf"))
    with pytest.raises(ValueError):
        Signer("bad id", KEY)
    with pytest.raises(TypeError):
        Signer("mec1", ec.generate_private_key(ec.SECP384R1()))
    with pytest.raises(ValidationError):
        VerifierParams(max_age=0.5, typo=1)
    assert v.counts.as_dict() == dict.fromkeys(v.counts.as_dict(), 0)


# ---------------------------------------------------------------------------- replay, freshness


def test_same_bytes_twice_is_a_replay():
    v = verifier()
    assert v.open(SIGNED, T0) is not None
    assert_rejected(v, SIGNED, "replayed")
    assert v.counts.accepted == 1


def test_older_sequence_after_newer_is_a_replay():
    signer = Signer("mec1", KEY)
    first, second = signer.sign(b"1", T0), signer.sign(b"2", T0)
    v = verifier()
    assert v.open(second, T0).seq == 1
    assert_rejected(v, first, "replayed")
    assert v.open(signer.sign(b"3", T0), T0).seq == 2  # a gap (lost message) is fine


def test_rejected_forgery_does_not_advance_the_sequence():
    v = verifier()
    forged = Signer("mec1", OTHER_KEY, first_seq=10**6).sign(PAYLOAD, T0)
    assert_rejected(v, forged, "bad_signature")
    assert v.open(Signer("mec1", KEY).sign(PAYLOAD, T0), T0) is not None


def test_a_restarted_sender_is_accepted_and_its_old_session_stays_refused():
    """A sender restarts (a newer session, at sequence number 0 again): its first message is
    accepted; a recorded message of its old session — even a fresh one with a higher number —
    is refused as a replay, and so is the old session as a whole."""
    old = Signer("mec1", KEY, session=1_000)
    v = verifier()
    for _ in range(50):
        assert v.open(old.sign(b"o", T0), T0) is not None
    recorded = [old.sign(b"late", T0) for _ in range(3)]  # not seen by the receiver yet
    new = Signer("mec1", KEY, session=2_000)
    assert v.open(new.sign(b"n", T0), T0).seq == 0
    for data in recorded:
        assert_rejected(v, data, "replayed")
    assert v.open(new.sign(b"n", T0), T0).seq == 1
    # a forged newer session under the signer's name fails its signature, changing nothing
    assert_rejected(v, Signer("mec1", OTHER_KEY, session=10**18).sign(b"f", T0), "bad_signature")
    assert v.open(new.sign(b"n", T0), T0).seq == 2
    assert v.counts.accepted == 53


def test_sessions_default_to_the_start_time():
    import time

    before = time.time_ns()
    first = Signer("mec1", KEY)
    second = Signer("mec1", KEY)
    assert before <= first.session <= second.session <= time.time_ns()
    assert envelope(first.sign(b"x", T0)).session == first.session
    with pytest.raises(ValueError):
        Signer("mec1", KEY, session=-1)
    with pytest.raises(ValueError):
        Signer("mec1", KEY, session=2**63)


def test_sequence_state_is_per_signer():
    v = Verifier({"a": KEY.public_key(), "b": OTHER_KEY.public_key()}, PARAMS)
    assert v.open(Signer("a", KEY, first_seq=5).sign(b"x", T0), T0) is not None
    assert v.open(Signer("b", OTHER_KEY).sign(b"x", T0), T0) is not None


@pytest.mark.parametrize(
    ("dt", "kind"),
    [
        (PARAMS.future_tolerance + 1e-6, "future"),
        (PARAMS.future_tolerance - 1e-6, None),
        (0.0, None),
        (-(PARAMS.max_age - 1e-6), None),
        (-(PARAMS.max_age + 1e-6), "stale"),
        (-1e3, "stale"),
        (1e3, "future"),
    ],
)
def test_freshness_window(dt, kind):
    """Accepted iff −max_age ≤ t_gen − t_now ≤ future_tolerance."""
    v = verifier()
    data = Signer("mec1", KEY).sign(PAYLOAD, T0 + dt)
    if kind is None:
        assert v.open(data, T0) is not None and v.counts.accepted == 1
    else:
        assert_rejected(v, data, kind)


def test_freshness_follows_params():
    data = Signer("mec1", KEY).sign(PAYLOAD, T0 - 1.5)
    assert_rejected(verifier(), data, "stale")
    assert verifier(max_age=2.0).open(data, T0) is not None
    ahead = Signer("mec1", KEY).sign(PAYLOAD, T0 + 0.2)
    assert verifier(future_tolerance=0.3).open(ahead, T0) is not None


def test_check_reports_the_kind():
    v = verifier()
    assert v.check(b"", T0) is Rejection.MALFORMED
    assert isinstance(v.check(SIGNED, T0), Verified)
    assert v.check(SIGNED, T0) is Rejection.REPLAYED


# ---------------------------------------------------------------------------- hypothesis


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(payload=st.binary(max_size=2048), t_gen=st.floats(-1e6, 1e6), seq=st.integers(0, 2**63 - 1))
def test_any_payload_round_trips(payload, t_gen, seq):
    data = Signer("mec1", KEY, first_seq=seq).sign(payload, t_gen)
    assert verifier().open(data, t_gen) == Verified(payload, "mec1", t_gen, seq, True)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(payload=st.binary(max_size=256), where=st.floats(0, 1, exclude_max=True),
       mask=st.integers(1, 255))  # fmt: skip
def test_any_single_byte_corruption_is_rejected(payload, where, mask):
    data = bytearray(Signer("mec1", KEY).sign(payload, T0))
    data[int(where * len(data))] ^= mask
    v = verifier()
    result = v.check(bytes(data), T0)
    assert isinstance(result, Rejection)
    assert v.counts.accepted == 0 and v.counts.rejected == 1


# ---------------------------------------------------------------------------- key files


def test_generated_keys_load_sign_and_verify(tmp_path):
    private_path, public_path = generate_keys(tmp_path / "keys", "mec1")
    assert (private_path.name, public_path.name) == ("mec1.key.pem", "mec1.pub.pem")
    assert stat.S_IMODE(private_path.stat().st_mode) == 0o600
    assert b"BEGIN PRIVATE KEY" in private_path.read_bytes()  # PKCS#8, unencrypted
    assert b"BEGIN PUBLIC KEY" in public_path.read_bytes()  # SubjectPublicKeyInfo
    generate_keys(tmp_path / "keys", "rsu.2")
    trust = load_trust_store(tmp_path / "keys")
    assert sorted(trust) == ["mec1", "rsu.2"]
    v = Verifier(trust, PARAMS)
    signer = Signer("mec1", load_private_key(private_path))
    assert v.open(signer.sign(PAYLOAD, T0), T0).payload == PAYLOAD
    assert_rejected(v, Signer("rsu.2", load_private_key(private_path)).sign(b"x", T0),
                    "bad_signature")  # fmt: skip
    assert load_trust_store([public_path]).keys() == {"mec1"}


def test_generate_refuses_to_overwrite(tmp_path):
    private_path, _ = generate_keys(tmp_path, "mec1")
    before = private_path.read_bytes()
    with pytest.raises(KeyFileError, match="already exist"):
        generate_keys(tmp_path, "mec1")
    assert private_path.read_bytes() == before
    generate_keys(tmp_path, "mec1", overwrite=True)
    assert private_path.read_bytes() != before
    assert stat.S_IMODE(private_path.stat().st_mode) == 0o600


@pytest.mark.parametrize(
    "content",
    [b"", b"not a key", b"-----BEGIN PRIVATE KEY-----\nAAAA\n-----END PRIVATE KEY-----\n"],
)
def test_malformed_pem_is_a_key_file_error(tmp_path, content):
    path = tmp_path / "bad.pub.pem"
    path.write_bytes(content)
    for load in (load_private_key, load_public_key, load_trust_store):
        with pytest.raises(KeyFileError) as info:
            load(path)
        assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_key_file_errors(tmp_path):
    private_path, public_path = generate_keys(tmp_path, "mec1")
    with pytest.raises(KeyFileError, match="cannot read"):
        load_private_key(tmp_path / "missing.key.pem")
    with pytest.raises(KeyFileError):
        load_private_key(public_path)  # a public key where a private one is expected
    with pytest.raises(KeyFileError):
        load_public_key(private_path)
    with pytest.raises(KeyFileError, match="does not exist"):
        load_trust_store(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(KeyFileError, match="no \\*.pub.pem files"):
        load_trust_store(tmp_path / "empty")
    with pytest.raises(KeyFileError, match="must end in"):
        load_trust_store([private_path])
    with pytest.raises(KeyFileError, match="twice"):
        load_trust_store([public_path, public_path])


# ---------------------------------------------------------------------------- CLI


def _main(argv: list[str], capsys) -> tuple[int, str]:
    """`cavplan ARGV` through the entry point: (exit code, stdout + stderr)."""
    from cavplan.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    return int(exc.value.code or 0), out.out + out.err


def test_cli_generates_keys_and_refuses_to_overwrite(tmp_path, capsys):
    runner = CliRunner()
    out = tmp_path / "k"
    result = runner.invoke(keys_app, ["generate", "--id", "mec1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "mec1.key.pem" in result.output and "mec1.pub.pem" in result.output
    assert load_trust_store(out).keys() == {"mec1"}
    key_before = (out / "mec1.key.pem").read_bytes()

    code, output = _main(["keys", "generate", "--id", "mec1", "--out", str(out)], capsys)
    assert code == 2 and output.startswith("error: --out:")
    assert "already exist" in output and "--force" in output
    assert (out / "mec1.key.pem").read_bytes() == key_before

    forced = runner.invoke(keys_app, ["generate", "--id", "mec1", "--out", str(out), "--force"])
    assert forced.exit_code == 0 and (out / "mec1.key.pem").read_bytes() != key_before


def test_cli_rejects_bad_signer_id(tmp_path, capsys):
    code, output = _main(["keys", "generate", "--id", "../x", "--out", str(tmp_path)], capsys)
    assert code == 2 and output.startswith("error: --id: bad signer id")
    assert list(tmp_path.iterdir()) == []
