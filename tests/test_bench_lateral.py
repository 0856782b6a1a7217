"""`cavplan bench lateral`: the JSON keys the issue asks for, and bad arguments."""

from __future__ import annotations

import json

import pytest

from cavplan.cli import main


def test_bench_lateral_json_keys(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "lateral", "--json", "--every", "40"])
    assert exc.value.code == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("p50_ms", "p99_ms", "ipopt_ratio", "cost_rel_diff", "iterations_mean"):
        assert key in out
    assert out["problems"] >= 20 and out["compared"] >= 0.9 * out["problems"]
    assert out["p50_ms"] > 0 and out["ipopt_ratio"] > 1.0  # IPOPT at 1e-8 is slower
    assert abs(out["cost_rel_diff"]) < 0.01  # median within 1 % of IPOPT's optimum


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["bench", "lateralx"], "unknown bench target"),
        (["bench", "lateral", "--every", "0"], "--every"),
    ],
)
def test_bench_bad_arguments(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and err.count("\n") == 1
