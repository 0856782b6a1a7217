"""The run metadata of every output (studies/metadata.py): its fields against what the run
knows, in summary.json and report.html of a real `cavplan simulate` run."""

from __future__ import annotations

import datetime as dt
import json
import os

from cavplan import __version__
from cavplan.cli import main
from cavplan.studies import campaign as cm
from cavplan.studies.metadata import as_strings, machine, run_metadata


def test_run_metadata_by_hand():
    m = run_metadata([3, 4], argv=["/usr/bin/cavplan", "simulate", "gap", "--out", "a b"])
    assert m["cavplan"] == __version__ and m["code"] == cm.code_fingerprint()
    assert m["command"] == "cavplan simulate gap --out 'a b'" and m["seeds"] == [3, 4]
    when = dt.datetime.fromisoformat(m["date"])
    assert when.tzinfo is not None and abs(dt.datetime.now(dt.UTC) - when).total_seconds() < 60
    assert m["machine"] == machine() and m["machine"]["cpus"] == os.cpu_count()
    flat = as_strings(m)
    assert flat["machine.cpus"] == str(os.cpu_count()) and flat["seeds"] == "[3, 4]"
    assert all(isinstance(v, str) for v in flat.values())


def test_simulate_writes_the_run_into_summary_and_report(tmp_path, capsys):
    out = tmp_path / "run"
    try:
        main(["-q", "simulate", "no_traffic:duration=6", "--seeds", "2", "--out", str(out),
              "--animate", "none"])  # fmt: skip
    except SystemExit as e:
        assert e.code == 0
    run = json.loads((out / "summary.json").read_text())["run"]
    assert run["seeds"] == [0, 1] and run["code"] == cm.code_fingerprint()
    assert "simulate no_traffic:duration=6" in run["command"]
    page = (out / "report.html").read_text()
    assert "<h2>Run</h2>" in page and run["date"] in page and run["code"] in page
