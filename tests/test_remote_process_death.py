"""A process that dies during `cavplan simulate --link zenoh` (issue 26 §5): the vehicle process
killed mid-episode ends that episode ``aborted`` with the reason, summary.json is written all the
same and the run exits with code 1 and one ``error:`` line; a MEC killed mid-episode is in the
summary as lost, with the simulated time, and the episodes after it are not run.

Loopback Zenoh on a free port, scouting off (as every cavplan session); each run is bounded by
the link's time-outs (5 s per step) and the test's own (a thread that kills, joined)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import threading
import time

import pytest

import cavplan.services.remote as remote
from cavplan.cli import main
from cavplan.services.vehicle_service import RemoteCav

SCENARIO = "no_traffic:duration=6"


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@pytest.fixture
def children(monkeypatch):
    """The child processes zenoh_run starts, by role ("mec", "vehicle")."""
    started: dict[str, subprocess.Popen] = {}

    class Recording(subprocess.Popen):
        def __init__(self, args, *a, **kw):
            super().__init__(args, *a, **kw)
            started["vehicle" if "vehicle" in args else "mec"] = self

    monkeypatch.setattr(remote.subprocess, "Popen", Recording)
    yield started
    for proc in started.values():  # never leave one behind, whatever happened
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def _count_calls(monkeypatch, cls, name: str) -> list[int]:
    """Count the calls of ``cls.name`` (the world's steps of the vehicle, batches to the MEC)."""
    calls = [0]
    original = getattr(cls, name)

    def counted(self, *args, **kwargs):
        calls[0] += 1
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cls, name, counted)
    return calls


def _kill_when(calls: list[int], n: int, children: dict, role: str) -> tuple:
    """A thread that SIGKILLs the ``role`` process once ``calls`` reaches ``n``."""
    stop, killed = threading.Event(), []

    def killer():
        deadline = time.monotonic() + 50
        while not stop.is_set() and time.monotonic() < deadline:
            if calls[0] >= n and role in children:
                os.kill(children[role].pid, signal.SIGKILL)
                killed.append(calls[0])
                return
            time.sleep(0.002)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    return th, stop, killed


def _simulate(tmp_path, capsys, *extra) -> tuple[int, dict, list[str]]:
    argv = ["simulate", SCENARIO, "--seeds", "2", "--link", "zenoh", "--endpoint",
            _free_endpoint(), "--out", str(tmp_path), "--animate", "none", "--json",
            *extra]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    summary = json.loads(out.out)  # --json: the summary on stdout, as written
    assert summary == json.loads((tmp_path / "summary.json").read_text())
    return exc.value.code, summary, out.err.splitlines()


def test_vehicle_process_killed_mid_episode(tmp_path, capsys, monkeypatch, children):
    steps = _count_calls(monkeypatch, RemoteCav, "step")
    th, stop, killed = _kill_when(steps, 150, children, "vehicle")  # 1.5 s into seed 0
    t0 = time.monotonic()
    try:
        code, summary, err = _simulate(tmp_path, capsys)
    finally:
        stop.set()
        th.join(timeout=5)
    wall = time.monotonic() - t0
    assert killed, "the vehicle process was not killed"
    assert children["vehicle"].wait(timeout=10) == -signal.SIGKILL
    assert code == 1
    errors = [line for line in err if line.startswith("error:")]
    assert len(errors) == 1 and err[-1] == errors[0], err
    assert "run aborted in no_traffic seed 0: the vehicle process died at t = " in errors[0]
    assert "killed by SIGKILL" in errors[0] and "vehicle.log" in errors[0]
    assert "1 episode not run" in errors[0] and "summary.json" in errors[0]
    (row,) = summary["episodes"]
    assert row["outcome"] == "aborted" and "killed by SIGKILL" in row["abort_reason"]
    t_died = float(row["abort_reason"].split("at t = ")[1].split(" s")[0])
    assert 1.45 <= t_died <= 3.0 and row["simulated_s"] == pytest.approx(t_died)
    assert summary["lext_verification"] is None  # the dead vehicle's counters are gone
    assert summary["aborted"] == {
        "reason": row["abort_reason"], "episode": {"scenario": "no_traffic", "seed": 0},
        "not_run": [{"scenario": "no_traffic", "seed": 1}],
    }  # fmt: skip
    assert (tmp_path / "report.html").exists()
    # the MEC was shut down as at the end of any run
    assert children["mec"].wait(timeout=10) == 0
    assert (tmp_path / "mec.log").read_text().strip().endswith("stopped (shutdown)")
    assert wall < 60, wall


def test_mec_process_killed_mid_episode(tmp_path, capsys, monkeypatch, children):
    batches = _count_calls(monkeypatch, remote.WatchedZenohLink, "publish")
    th, stop, killed = _kill_when(batches, 15, children, "mec")  # 1.5 s into seed 0 (10 Hz)
    t0 = time.monotonic()
    try:
        code, summary, err = _simulate(tmp_path, capsys)
    finally:
        stop.set()
        th.join(timeout=5)
    wall = time.monotonic() - t0
    assert killed, "the MEC process was not killed"
    assert children["mec"].wait(timeout=10) == -signal.SIGKILL
    # the episode runs on without the MEC (the CAV on its own perception) ...
    (row,) = summary["episodes"]
    assert row["outcome"] != "aborted" and row["link"]["mec_timeouts"] == 1
    lost = row["link"]["mec_lost"]
    assert 1.4 <= lost["t"] <= 3.0, lost
    assert "the MEC process exited (killed by SIGKILL" in lost["reason"]
    assert summary["mec_lost"] == [{"scenario": "no_traffic", "seed": 0, **lost}]
    warnings = [line for line in err if line.startswith("warning:")]
    assert any(f"the MEC was lost at t = {lost['t']:.2f} s in no_traffic seed 0" in w
               for w in warnings), err  # fmt: skip
    # ... and the next cannot start: the run stops, summary written, exit code 1
    assert code == 1
    assert err[-1].startswith("error: run aborted: the MEC process has exited (killed by SIGKILL")
    assert summary["aborted"]["episode"] is None
    assert summary["aborted"]["not_run"] == [{"scenario": "no_traffic", "seed": 1}]
    assert children["vehicle"].wait(timeout=10) == 0  # shut down as at the end of any run
    assert wall < 60, wall
