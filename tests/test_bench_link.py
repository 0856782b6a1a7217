"""`cavplan bench link`: the JSON keys of the issue, sane figures, and bad arguments."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from cavplan.cli import main

ASN1 = Path(__file__).resolve().parents[2] / "shared" / "asn1" / "etsi-cpm-ts103324" / "asn"


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@pytest.mark.skipif(not ASN1.is_dir(), reason="ETSI CPM ASN.1 modules not beside the repo")
def test_bench_link_json_keys(capsys):
    argv = ["bench", "link", "--json", "--messages", "200", "--fault-seeds", "0",
            "--endpoint", _endpoint(), "--asn1", str(ASN1)]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("zenoh_p50_us", "zenoh_p99_us", "cpm_encode_decode_ms_60", "sign_us",
                "verify_us", "native_encode_decode_ms_60"):  # fmt: skip
        assert out[key] is not None and out[key] > 0, key
    z = out["zenoh_latency"]
    assert z["received"] == 200 and z["p50_us"] <= z["p99_us"] <= z["max_us"]
    assert z["p50_us"] < 50_000  # loopback: well below 50 ms
    assert out["encoding"]["cpm_bare"]["bytes"] < out["encoding"]["cpm"]["bytes"]


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["bench", "link", "--messages", "5"], "--messages"),
        (["bench", "link", "--endpoint", "tcp/10.1.2.3:7447"], "loopback"),
        (["bench", "link", "--asn1", "/nonexistent/asn1", "--fault-seeds", "0"], "--asn1"),
    ],
)
def test_bench_link_bad_arguments(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and err.count("\n") == 1
