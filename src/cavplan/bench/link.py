"""`cavplan bench link`: the V2X path in numbers.

- **Zenoh one-way latency on loopback**: a child process publishes signed L_ext envelopes
  (20 objects with predictions, native encoding) at ``rate`` [Hz]; this process subscribes and
  takes receive time − send time on the machine's monotonic clock (the same clock in both
  processes on Linux), after a warm-up: the publisher starts once the subscription has
  reached it, and the messages carry their index, so that "received" counts the measured
  messages that arrived. p50 / p99 / max [µs] and the message size.
- **Encoding**: encode + decode of an L_ext with 60 objects (predictions of 101 points), native
  MessagePack and, with an ASN.1 directory, the ETSI CPM (bundle with the prediction
  companion, and the bare UPER CPM); median over repetitions [ms].
- **Signatures**: ECDSA P-256 sign and verify of that 60-object message [µs].
- **Fall-back reaction**: closed-loop gap episodes (in-process link) with a MEC fault starting
  at 14 s (the CAV ~9 m before the stop line): time from the fault to the first cycle planned
  on L_ego alone [s], per fault class.
- **Flood absorption**: a three-process run (``zenoh_run``, the vehicle also listening on a
  loopback endpoint) and, per rate, a child process publishing 64 random bytes per message on
  the vehicle's ``P/cav/in`` during a whole gap episode (0: none; None: as fast as it can;
  ``seconds`` at most). Per planning cycle (1/plan_rate of simulated time) the vehicle's wall
  time: the sum of its steps' round trips from the world. A rate is *kept* if the episode's
  cycles have p99 ≤ 1/plan_rate and every step was answered; ``received_per_s`` counts the
  flood messages that reached the vehicle (refused as not the world's, or dropped by its full
  queue: all counted) over the episode's wall time; ``absorbed_per_s`` is the highest of those
  with the cycle kept.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cavplan.environment.external import ExternalMessage
from cavplan.environment.objects import LanePrediction, ObjectState

FAULTS = ("outage", "ghost", "offset", "missing")
FAULT_START = 14.0  # [s]


def sample_message(n_objects: int, stamp: float = 12.0, points: int = 101) -> ExternalMessage:
    """An L_ext like the MEC's: cars on the target lane with 10 s predictions."""
    rng = np.random.default_rng(n_objects)
    tau = np.linspace(0.0, 10.0, points)
    objs = []
    for i in range(n_objects):
        s0, v = float(rng.uniform(0, 200)), float(rng.uniform(3, 12))
        pred = LanePrediction("target", tau, s0 + v * tau, 0.3 + 0.2 * tau)
        objs.append(ObjectState(f"mec{i}", s0 - 200.0, -1.75, 0.0, v, "external", stamp,
                                sigma_pos=0.3, sigma_v=0.4, prediction=pred))  # fmt: skip
    return ExternalMessage(stamp, 7, tuple(objs))


def _median_ms(fn, reps: int) -> float:
    fn()
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        out.append(1e3 * (time.perf_counter() - t))
    return float(np.median(out))


def encoding_times(asn1_dir: Path | None, n_objects: int = 60, reps: int = 30) -> dict:
    from cavplan.v2x.codec import make_codec

    msg = sample_message(n_objects)
    out = {}
    codecs = {"native": make_codec(None)}
    if asn1_dir is not None:
        codecs["cpm"] = make_codec(asn1_dir)
    for name, c in codecs.items():
        data = c.encode(msg)
        out[name] = {
            "encode_ms": _median_ms(lambda c=c: c.encode(msg), reps),
            "decode_ms": _median_ms(lambda c=c, d=data: c.decode(d), reps),
            "bytes": len(data),
        }
        out[name]["encode_decode_ms"] = out[name]["encode_ms"] + out[name]["decode_ms"]
    if "cpm" in codecs:
        bare = codecs["cpm"].encode_cpm(msg)
        out["cpm_bare"] = {
            "encode_decode_ms": _median_ms(lambda: codecs["cpm"].encode_cpm(msg), reps)
            + _median_ms(lambda: codecs["cpm"].decode_cpm(bare), reps),
            "bytes": len(bare),
        }
    return out


def signature_times(reps: int = 300) -> dict:
    from cryptography.hazmat.primitives.asymmetric import ec

    from cavplan.v2x.codec import make_codec
    from cavplan.v2x.security import Signer, Verifier

    key = ec.generate_private_key(ec.SECP256R1())
    payload = make_codec(None).encode(sample_message(60))
    signer = Signer("mec", key)
    envs = [signer.sign(payload, 1.0 + 1e-3 * i) for i in range(reps + 1)]
    sign_ms = _median_ms(lambda: signer.sign(payload, 1.0), reps)
    verifier = Verifier({"mec": key.public_key()})
    times = []
    for i, env in enumerate(envs):
        t = time.perf_counter()
        ok = verifier.open(env, 1.0 + 1e-3 * i)
        times.append(1e3 * (time.perf_counter() - t))
        assert ok is not None
    return {"sign_us": 1e3 * sign_ms, "verify_us": 1e3 * float(np.median(times[1:])),
            "payload_bytes": len(payload)}  # fmt: skip


MATCH_WAIT_S = 15.0  # [s] the publisher waits at most this for the subscriber to match


def _publisher(endpoint: str, n: int, rate: float, warmup: int) -> None:
    """Child process: publish warm-up + n signed envelopes with the send time in front."""
    from cryptography.hazmat.primitives.asymmetric import ec

    from cavplan.services.zenoh_link import ZenohParams, open_session
    from cavplan.v2x.codec import make_codec
    from cavplan.v2x.security import Signer

    session = open_session(ZenohParams(connect=(endpoint,)))
    pub = session.declare_publisher("cavplan-bench/lext")
    payload = make_codec(None).encode(sample_message(20))
    signer = Signer("mec", ec.generate_private_key(ec.SECP256R1()))
    period = 1.0 / rate
    # the connection comes up and the subscription reaches this side (at most MATCH_WAIT_S)
    t_end = time.monotonic() + MATCH_WAIT_S
    while not pub.matching_status.matching and time.monotonic() < t_end:
        time.sleep(0.05)
    time.sleep(0.1)
    nxt = time.perf_counter()
    for i in range(warmup + n):
        env = signer.sign(payload, float(i))
        pub.put(time.perf_counter_ns().to_bytes(8, "little") + i.to_bytes(4, "little") + env)
        nxt += period
        time.sleep(max(nxt - time.perf_counter(), 0.0))
    time.sleep(0.5)
    session.close()


def zenoh_latency(endpoint: str, n: int = 2000, rate: float = 200.0, warmup: int = 200) -> dict:
    """One-way latency [µs] from a child process to this one (module docstring)."""
    import queue

    from cavplan.services.zenoh_link import ZenohParams, open_session

    session = open_session(ZenohParams(listen=(endpoint,)))
    q: queue.Queue = queue.Queue()

    def on(sample) -> None:
        q.put((time.perf_counter_ns(), bytes(sample.payload.to_bytes())))

    sub = session.declare_subscriber("cavplan-bench/lext", on)
    cmd = [sys.executable, "-m", "cavplan.bench.link", "publish", endpoint, str(n), str(rate),
           str(warmup)]  # fmt: skip
    proc = subprocess.Popen(cmd)
    lat, size, last = [], 0, -1
    deadline = time.monotonic() + 30.0 + MATCH_WAIT_S + (n + warmup) / rate
    try:
        while last < n + warmup - 1 and time.monotonic() < deadline:
            try:
                t_recv, data = q.get(timeout=1.0)
            except queue.Empty:
                if proc.poll() is not None:
                    break
                continue
            last = int.from_bytes(data[8:12], "little")  # the message's index
            if last >= warmup:
                lat.append((t_recv - int.from_bytes(data[:8], "little")) / 1e3)
            size = len(data) - 12
    finally:
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        sub.undeclare()
        session.close()
    got = np.array(lat)
    if got.size == 0:
        return {"received": 0}
    return {"p50_us": float(np.percentile(got, 50)), "p99_us": float(np.percentile(got, 99)),
            "max_us": float(got.max()), "received": int(got.size), "sent": n,
            "message_bytes": size, "rate_hz": rate}  # fmt: skip


def fallback_reaction(seeds=range(3), progress=None) -> dict:
    """Per fault class: reaction time [s] (mean, max over seeds) and collisions."""
    from cavplan.metrics.episode import episode_metrics
    from cavplan.planning.planner import Planner
    from cavplan.road.junction import load_builtin
    from cavplan.sim.episode import run_episode
    from cavplan.sim.scenario import parse_scenario

    planner = Planner(load_builtin("occluded_yield_junction"))
    out = {}
    for fault in FAULTS:
        scn = parse_scenario(f"gap:duration=35,mec_fault={fault},fault_start={FAULT_START}")
        rows = []
        for seed in seeds:
            rows.append(episode_metrics(run_episode(scn, seed, planner, record_frames=False),
                                        planner))  # fmt: skip
            if progress:
                progress()
        react = [r["fallback_reaction_s"] for r in rows if r["fallback_reaction_s"] is not None]
        out[fault] = {
            "reaction_s_mean": float(np.mean(react)) if react else None,
            "reaction_s_max": float(np.max(react)) if react else None,
            "engaged": len(react),
            "episodes": len(rows),
            "collisions": int(sum(r["collision"] for r in rows)),
            "committed_on_external": int(sum(bool(r["decision_external"]) for r in rows)),
        }
    return out


FLOOD_SCENARIO = "gap:duration=8"
FLOOD_RATES: tuple[float | None, ...] = (0.0, 5_000.0, 20_000.0, None)  # [1/s], None: max


def _flooder(endpoint: str, prefix: str, rate: float, seconds: float) -> None:
    """Child process: from "go" on stdin, random bytes on P/cav/in at ``rate`` [1/s] (0: as
    fast as it can) until a line on stdin or for ``seconds`` at most; prints the messages sent
    and the seconds it took."""
    import select

    from cavplan.services.zenoh_link import ZenohParams, open_session

    session = open_session(ZenohParams(connect=(endpoint,)))
    pub = session.declare_publisher(f"{prefix}/cav/in")
    junk = [os.urandom(64) for _ in range(256)]
    time.sleep(0.5)  # the connection and the vehicle's subscription come up
    print("ready", flush=True)
    sys.stdin.readline()
    t0 = time.perf_counter()
    t_end, n = t0 + seconds, 0
    while (now := time.perf_counter()) < t_end:
        if select.select([sys.stdin], [], [], 0)[0]:  # stop
            break
        due = 256 if rate <= 0 else min(int((now - t0) * rate) - n, 256)
        if due <= 0:
            time.sleep(0.0005)
            continue
        for i in range(due):
            pub.put(junk[(n + i) % 256])
        n += due
    print(json.dumps({"sent": n, "seconds": time.perf_counter() - t0}), flush=True)
    session.close()


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class _TimedCav:
    """The vehicle proxy, recording per step (simulated t [s], wall start, round trip [s])."""

    wants_raw = True

    def __init__(self, cav) -> None:
        self._cav, self.steps = cav, []

    def step(self, t, *args):
        t0 = time.perf_counter()
        out = self._cav.step(t, *args)
        self.steps.append((float(t), t0, time.perf_counter() - t0))
        return out

    def __getattr__(self, name):
        return getattr(self._cav, name)


def flood_absorption(endpoint: str, rates=FLOOD_RATES, seconds: float = 120.0,
                     progress=None) -> dict:  # fmt: skip
    """Per flood rate the vehicle's planning-cycle times and what it dropped (module
    docstring); ``endpoint`` is the world's, the vehicle listens on a free loopback port."""
    from cavplan.planning.planner import Planner
    from cavplan.road.junction import load_builtin
    from cavplan.services.remote import zenoh_run
    from cavplan.sim.episode import run_episode
    from cavplan.sim.scenario import parse_scenario
    from cavplan.v2x.link import LinkError

    scn = parse_scenario(FLOOD_SCENARIO)
    planner = Planner(load_builtin("occluded_yield_junction"))
    deadline = 1.0 / scn.plan_rate
    vehicle_ep, prefix = _free_endpoint(), "cavplan-bench-flood"
    rows, before = [], {"bad_input": 0, "not_a_request": 0, "cav_in_dropped": 0, "repeated": 0,
                        "bad_mac": 0}  # fmt: skip
    with zenoh_run(endpoint, prefix=prefix, vehicle_process=True,
                   vehicle_listen=vehicle_ep) as r:  # fmt: skip
        for rate in rates:
            cmd = [sys.executable, "-m", "cavplan.bench.link", "flood", vehicle_ep, prefix,
                   str(rate or 0.0), str(seconds)]  # fmt: skip
            flooder = None
            if rate != 0.0:
                flooder = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                           text=True)  # fmt: skip
                if flooder.stdout.readline().strip() != "ready":
                    flooder.kill()
                    raise LinkError("the flood process did not start")
            cav = _TimedCav(r.cav(scn))
            transport = r.transport(scn)
            sent, error = None, None
            try:
                if flooder is not None:
                    flooder.stdin.write("go\n")
                    flooder.stdin.flush()
                t_go = time.perf_counter()
                try:
                    ep = run_episode(scn, 0, planner, record_frames=False, transport=transport,
                                     cav=cav)  # fmt: skip
                except LinkError as exc:
                    ep, error = None, str(exc)
                window = (t_go, time.perf_counter())
                if flooder is not None:
                    out = flooder.communicate("stop\n", timeout=seconds + 60)[0]
                    sent = json.loads(out.splitlines()[-1])
            finally:
                if flooder is not None and flooder.poll() is None:
                    flooder.kill()
                    flooder.wait(timeout=10)
            rows.append(_flood_row(rate, sent, window, cav.steps, scn.plan_rate, deadline, ep,
                                   error, before))  # fmt: skip
            if progress:
                progress()
    kept = [row["received_per_s"] for row in rows if row["kept"] and row["rate"] != 0.0]
    return {"scenario": FLOOD_SCENARIO, "deadline_ms": 1e3 * deadline, "seconds": seconds,
            "rates": rows, "baseline_kept": bool(rows and rows[0]["kept"]),
            "absorbed_per_s": max(kept, default=None)}  # fmt: skip


def _flood_row(rate, sent, window, steps, plan_rate, deadline, ep, error, before) -> dict:
    """One rate of :func:`flood_absorption`: the episode's cycle times and the vehicle's
    counters since the previous rate (``window``: the episode's wall clock)."""
    cycles: dict[int, float] = {}
    for t, _, dt in steps:
        k = int(t * plan_rate + 1e-9)
        cycles[k] = cycles.get(k, 0.0) + dt
    times = np.array(list(cycles.values())[1:-1] or [np.nan])  # whole cycles only
    inputs = {} if ep is None else ep.link_stats.get("vehicle_inputs", {})
    got = {k: inputs.get(k, before[k]) - before[k] for k in before}
    before.update({k: inputs.get(k, before[k]) for k in before})
    span = window[1] - window[0]
    # (with the run's link key, what is not the world's fails its MAC: bad_mac)
    received = got["bad_input"] + got["not_a_request"] + got["bad_mac"] + got["cav_in_dropped"]
    p99 = float(np.percentile(times, 99))
    return {
        "rate": rate, "sent": None if sent is None else sent["sent"],
        "sent_per_s": None if sent is None else sent["sent"] / sent["seconds"],
        "received": received, "received_per_s": received / span if span else 0.0,
        "bad_input": got["bad_input"] + got["not_a_request"], "bad_mac": got["bad_mac"],
        "queue_dropped": got["cav_in_dropped"],
        "repeated_requests": got["repeated"],
        "cycles": int(times.size), "cycle_p50_ms": 1e3 * float(np.percentile(times, 50)),
        "cycle_p99_ms": 1e3 * p99, "cycle_max_ms": 1e3 * float(np.max(times)),
        "completed": ep is not None, "error": error,
        "kept": ep is not None and bool(p99 <= deadline),
    }  # fmt: skip


if __name__ == "__main__":  # the publisher child of zenoh_latency, the flood of the absorption
    if len(sys.argv) == 6 and sys.argv[1] == "publish":
        _publisher(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]))
    elif len(sys.argv) == 6 and sys.argv[1] == "flood":
        _flooder(sys.argv[2], sys.argv[3], float(sys.argv[4]), float(sys.argv[5]))
    else:
        sys.exit("usage: python -m cavplan.bench.link publish ENDPOINT N RATE WARMUP | "
                 "flood ENDPOINT PREFIX RATE SECONDS")  # fmt: skip
