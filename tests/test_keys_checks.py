"""Bad signing keys are refused before any process starts (issue 26 §3): `cavplan simulate
--link zenoh --keys DIR` and `cavplan mec --key-file F` print one ``error:`` line and exit with
code 2 for each class of bad key — missing or unreadable, not a regular file, a public key
where the private one belongs, garbage, encrypted, readable by group or others (like ssh), not
P-256, and (--keys) a pair whose public half is not in the trust store."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import ec, rsa

from cavplan.v2x.keys import KeyFileError, check_key_dir, check_private_key_file, generate_keys
from test_cli import assert_one_line_error, run

needs_fifo = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
DEAD_ENDPOINT = "tcp/127.0.0.1:9"  # nothing listens (discard port); never reached by the checks


def _pem(key, encryption=None, fmt=serialization.PrivateFormat.PKCS8) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, fmt,
                             encryption or serialization.NoEncryption())  # fmt: skip


def _write(path: Path, data: bytes | str, mode: int = 0o600) -> Path:
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    os.chmod(path, mode)
    return path


def _encrypted_pkcs8(path: Path) -> None:
    key = ec.generate_private_key(ec.SECP256R1())
    _write(path, _pem(key, serialization.BestAvailableEncryption(b"secret")))


def _encrypted_traditional(path: Path) -> None:  # "Proc-Type: 4,ENCRYPTED" (openssl ec -aes256)
    key = ec.generate_private_key(ec.SECP256R1())
    _write(path, _pem(key, serialization.BestAvailableEncryption(b"secret"),
                      serialization.PrivateFormat.TraditionalOpenSSL))  # fmt: skip


def _public(path: Path) -> None:
    shutil.copy(path.with_name("mec.pub.pem"), path)  # the pair's public key under the name
    os.chmod(path, 0o600)


def _garbage_pem(path: Path) -> None:
    _write(path, "-----BEGIN PRIVATE KEY-----\nnot base64 at all!\n-----END PRIVATE KEY-----\n")


def _truncated(path: Path) -> None:
    lines = path.read_text().splitlines()
    _write(path, "\n".join(lines[:2] + lines[-1:]) + "\n")


def _not_pem(path: Path) -> None:
    _write(path, "hello, I am not a key\n")


def _empty(path: Path) -> None:
    _write(path, b"")


def _p384(path: Path) -> None:
    _write(path, _pem(ec.generate_private_key(ec.SECP384R1())))


def _rsa(path: Path) -> None:
    _write(path, _pem(rsa.generate_private_key(65537, 1024)))


def _mode(mode: int):
    def make(path: Path) -> None:
        os.chmod(path, mode)

    return make


def _missing(path: Path) -> None:
    path.unlink()


def _directory(path: Path) -> None:
    path.unlink()
    path.mkdir()


def _fifo(path: Path) -> None:
    path.unlink()
    os.mkfifo(path, 0o600)


def _dev_null(path: Path) -> None:
    path.unlink()
    path.symlink_to("/dev/null")


def _dangling(path: Path) -> None:
    path.unlink()
    path.symlink_to(path.with_name("nowhere.pem"))


# class name -> (how to spoil the good mec.key.pem, what the error says)
BAD_PRIVATE_KEYS = {
    "missing": (_missing, "not found"),
    "dangling symlink": (_dangling, "does not exist"),
    "directory": (_directory, "is a directory"),
    "fifo": (_fifo, "not a regular file"),
    "/dev/null": (_dev_null, "not a regular file"),
    "public key": (_public, "is a public key"),
    "garbage PEM": (_garbage_pem, "garbled"),
    "truncated PEM": (_truncated, "garbled"),
    "not PEM": (_not_pem, "not a PEM key file"),
    "empty": (_empty, "not a PEM key file"),
    "encrypted PKCS#8": (_encrypted_pkcs8, "is encrypted"),
    "encrypted traditional": (_encrypted_traditional, "is encrypted"),
    "mode 0644": (_mode(0o644), "chmod 600"),
    "mode 0640": (_mode(0o640), "chmod 600"),
    "mode 0604": (_mode(0o604), "chmod 600"),
    "mode 0660": (_mode(0o660), "chmod 600"),
    "P-384": (_p384, "P-256"),
    "RSA": (_rsa, "P-256"),
}
FIFO_CLASSES = {"fifo"}


def _keys(tmp_path: Path) -> Path:
    keys = tmp_path / "keys"
    generate_keys(keys, "mec")
    return keys


def _simulate(keys: Path | str, tmp_path: Path) -> list[str]:
    return ["simulate", "no_traffic:duration=3", "--seeds", "1", "--link", "zenoh",
            "--endpoint", DEAD_ENDPOINT, "--keys", str(keys), "--out", str(tmp_path / "out"),
            "--animate", "none"]  # fmt: skip


def _mec(key_file: Path) -> list[str]:
    # if a check let the key through, the MEC would stop after 1 s (nothing to connect to)
    return ["mec", "--key-file", str(key_file), "--connect", DEAD_ENDPOINT, "--idle-timeout",
            "1", "--max-runtime", "1"]  # fmt: skip


def _spoiled(tmp_path: Path, name: str) -> Path:
    if name in FIFO_CLASSES and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    keys = _keys(tmp_path)
    BAD_PRIVATE_KEYS[name][0](keys / "mec.key.pem")
    return keys


@pytest.mark.parametrize("name", list(BAD_PRIVATE_KEYS))
def test_simulate_refuses_a_bad_private_key(name, tmp_path, capsys):
    keys = _spoiled(tmp_path, name)
    t0 = time.monotonic()
    code, out, err = run(_simulate(keys, tmp_path), capsys)
    assert_one_line_error(code, out, err)
    assert err.startswith("error: --keys: ") and BAD_PRIVATE_KEYS[name][1] in err, err
    assert time.monotonic() - t0 < 5.0
    assert not (tmp_path / "out").exists()  # refused before the run set anything up


@pytest.mark.parametrize("name", list(BAD_PRIVATE_KEYS))
def test_mec_refuses_a_bad_key_file(name, tmp_path, capsys):
    keys = _spoiled(tmp_path, name)
    t0 = time.monotonic()
    code, out, err = run(_mec(keys / "mec.key.pem"), capsys)
    assert_one_line_error(code, out, err)
    needle = "does not exist" if name == "missing" else BAD_PRIVATE_KEYS[name][1]
    assert "--key-file" in err and needle in err, err
    assert time.monotonic() - t0 < 5.0


def test_an_unreadable_private_key(tmp_path, capsys, monkeypatch):
    """EACCES on open (as root, mode 000 does not stop a read: the refusal is simulated)."""
    keys = _keys(tmp_path)
    key = keys / "mec.key.pem"
    if os.geteuid() != 0:
        os.chmod(key, 0o000)
    else:
        real_open = os.open

        def refuse(path, *args, **kwargs):
            if Path(path) == key:
                raise PermissionError(13, "Permission denied", str(path))
            return real_open(path, *args, **kwargs)

        monkeypatch.setattr(os, "open", refuse)
    for argv in (_simulate(keys, tmp_path), _mec(key)):
        code, out, err = run(argv, capsys)
        assert_one_line_error(code, out, err)
        assert "cannot read private key" in err and "Permission denied" in err, err


# trust store (--keys only): the key's public half must be there, as <signer>.pub.pem
def _mismatched(keys: Path) -> None:
    generate_keys(keys.parent / "other", "mec")
    shutil.copy(keys.parent / "other" / "mec.pub.pem", keys / "mec.pub.pem")


def _no_public(keys: Path) -> None:
    (keys / "mec.pub.pem").unlink()


def _public_under_another_name(keys: Path) -> None:
    (keys / "mec.pub.pem").rename(keys / "mec2.pub.pem")


def _other_public_only(keys: Path) -> None:
    (keys / "mec.pub.pem").unlink()
    generate_keys(keys.parent / "other", "rsu7")
    shutil.copy(keys.parent / "other" / "rsu7.pub.pem", keys / "rsu7.pub.pem")


def _trusted_fifo(keys: Path) -> None:
    os.mkfifo(keys / "rsu7.pub.pem")


def _trusted_garbage(keys: Path) -> None:
    (keys / "rsu7.pub.pem").write_text("-----BEGIN PUBLIC KEY-----\nxx\n-----END PUBLIC KEY-----\n")


def _public_is_private(keys: Path) -> None:
    shutil.copy(keys / "mec.key.pem", keys / "mec.pub.pem")


BAD_TRUST = {
    "mismatched pair": (_mismatched, "belongs to another key pair"),
    "public half missing": (_no_public, "mec.pub.pem is missing"),
    "public half under another name": (_public_under_another_name, "has it as mec2.pub.pem"),
    "only other trusted keys": (_other_public_only, "mec.pub.pem is missing"),
    "trusted key is a fifo": (_trusted_fifo, "not a regular file"),
    "trusted key is garbage": (_trusted_garbage, "not a PEM public key"),
    "private key as the trusted key": (_public_is_private, "not a PEM public key"),
}


@pytest.mark.parametrize("name", list(BAD_TRUST))
def test_simulate_refuses_a_pair_whose_public_half_is_not_trusted(name, tmp_path, capsys):
    if name == "trusted key is a fifo" and not hasattr(os, "mkfifo"):
        pytest.skip("needs FIFOs")
    keys = _keys(tmp_path)
    BAD_TRUST[name][0](keys)
    t0 = time.monotonic()
    code, out, err = run(_simulate(keys, tmp_path), capsys)
    assert_one_line_error(code, out, err)
    assert err.startswith("error: --keys: ") and BAD_TRUST[name][1] in err, err
    assert time.monotonic() - t0 < 5.0


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_simulate_keys_that_is_no_directory(kind, tmp_path, capsys):
    keys = tmp_path / "keys"
    if kind == "file":
        keys.write_text("x")
    code, out, err = run(_simulate(keys, tmp_path), capsys)
    assert_one_line_error(code, out, err)
    assert ("does not exist" if kind == "missing" else "is not a directory") in err, err


def test_the_checked_signer_id_is_the_one_the_mec_signs_with():
    import cavplan.services.remote as remote
    from cavplan.v2x.keys import MEC_SIGNER_ID

    assert remote.SIGNER_ID == MEC_SIGNER_ID


def test_good_keys_pass_the_checks(tmp_path):
    keys = _keys(tmp_path)
    key, trust = check_key_dir(keys, "mec")
    assert trust["mec"].public_numbers() == key.public_key().public_numbers()
    assert check_private_key_file(keys / "mec.key.pem").private_numbers() == key.private_numbers()
    # a traditional (SEC1) unencrypted key is a private key too
    _write(tmp_path / "sec1.key.pem", _pem(key, fmt=serialization.PrivateFormat.TraditionalOpenSSL))
    assert check_private_key_file(tmp_path / "sec1.key.pem").private_numbers() == (
        key.private_numbers()
    )


def test_a_key_file_too_large_to_be_a_key(tmp_path):
    big = _write(tmp_path / "big.key.pem", b"x" * (1 << 20))
    with pytest.raises(KeyFileError, match="larger than"):
        check_private_key_file(big)


@pytest.mark.parametrize(
    "argv_of",
    [lambda k, tmp: _simulate(k, tmp), lambda k, tmp: _mec(k / "mec.key.pem")],
    ids=["simulate", "mec"],
)
def test_the_refusal_from_a_fresh_interpreter(argv_of, tmp_path):
    """The same through the installed entry point's module (interpreter start included)."""
    keys = _keys(tmp_path)
    os.chmod(keys / "mec.key.pem", 0o644)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "cavplan.cli", *argv_of(keys, tmp_path)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    wall = time.monotonic() - t0
    assert_one_line_error(proc.returncode, proc.stdout, proc.stderr)
    assert f"chmod 600 {keys / 'mec.key.pem'}" in proc.stderr
    print(f"wall {wall:.2f} s")  # for the record (-s); the bound allows a loaded machine
    assert wall < 15.0


# ---------------------------------------------------------------------------- rejected L_ext


def _rows(accepted: int, **rejected: int) -> list[dict]:
    counts = {"accepted": accepted, "malformed": 0, "bad_signature": 0, **rejected}
    return [{"scenario": "gap", "seed": 0, "outcome": "merged",
             "link": {"transport": "zenoh", "verifier": counts}}]  # fmt: skip


def test_link_health_flags_more_than_a_few_per_cent_rejected():
    from cavplan.studies.simulate import LEXT_REJECTED_WARN, health_warnings, link_health

    assert LEXT_REJECTED_WARN == 0.05
    h = link_health(_rows(0, bad_signature=341))
    v = h["lext_verification"]
    assert v["rejected"] == 341 and v["rejected_fraction"] == 1.0 and v["warning"]
    assert v["rejected_by_kind"] == {"bad_signature": 341} and "trust store" in v["likely_cause"]
    (line,) = health_warnings(h)
    assert line.startswith("341 of 341 L_ext rejected") and "bad_signature 341" in line
    assert not link_health(_rows(95, stale=5))["lext_verification"]["warning"]  # 5 %: not more
    h = link_health(_rows(94, stale=6))
    assert h["lext_verification"]["warning"] and h["lext_verification"]["likely_cause"] is None
    assert link_health([{"scenario": "a", "seed": 0, "outcome": "merged", "link": {}}]) == {
        "lext_verification": None, "mec_lost": []}  # fmt: skip


@pytest.mark.parametrize("fault", ["none", "forged"])
def test_simulate_says_when_many_lext_were_rejected(fault, tmp_path, capsys):
    """In-process with signed envelopes: an attacker's forgeries are rejected, and the run says
    so in summary.json and in a warning line; without one, neither."""
    scn = f"no_traffic:duration=4,link_security=true,link_fault={fault}"
    code, out, err = run(["simulate", scn, "--seeds", "1", "--out", str(tmp_path), "--animate",
                          "none", "--json"], capsys)  # fmt: skip
    assert code == 0, err
    v = json.loads(out)["lext_verification"]
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    if fault == "none":
        assert v["rejected"] == 0 and not v["warning"] and not warnings
    else:
        assert v["warning"] and v["rejected_by_kind"].get("bad_signature", 0) > 0, v
        assert len(warnings) == 1 and "L_ext rejected by the vehicle's verifier" in warnings[0]


def test_a_mismatched_pair_that_got_past_the_checks_is_reported(tmp_path, capsys, monkeypatch):
    """The run of issue 26 (a MEC key whose public half is not trusted) with the checks off:
    it runs to its end, but summary.json and a warning line say that every L_ext was
    rejected, and why that is likely."""
    import cavplan.cli.simulate as cli_sim
    import cavplan.services.remote as remote
    from cavplan.v2x.keys import load_private_key, load_trust_store

    keys = _keys(tmp_path)
    _mismatched(keys)
    monkeypatch.setattr(cli_sim, "_check_keys", lambda keys: None)
    monkeypatch.setattr(remote, "check_key_dir", lambda d, s: (
        load_private_key(d / f"{s}.key.pem"), load_trust_store(d)))  # fmt: skip
    from test_remote_process_death import _free_endpoint

    code, out, err = run(["simulate", "no_traffic:duration=4", "--seeds", "1", "--link",
                          "zenoh", "--endpoint", _free_endpoint(), "--keys", str(keys),
                          "--out", str(tmp_path / "out"), "--animate", "none", "--json"],
                         capsys)  # fmt: skip
    assert code == 0, err
    v = json.loads(out)["lext_verification"]
    assert v["accepted"] == 0 and v["rejected"] == v["rejected_by_kind"]["bad_signature"] > 30
    assert v["warning"] and "trust store" in v["likely_cause"]
    (line,) = [line for line in err.splitlines() if line.startswith("warning:")]
    assert f"{v['rejected']} of {v['rejected']} L_ext rejected" in line and "trust store" in line
