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
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cavplan.environment.objects import LanePrediction, ObjectState
from cavplan.sim.mec import ExternalMessage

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

    from cavplan.v2x.codec import make_codec
    from cavplan.v2x.security import Signer
    from cavplan.v2x.zenoh_link import ZenohParams, open_session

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

    from cavplan.v2x.zenoh_link import ZenohParams, open_session

    session = open_session(ZenohParams(listen=(endpoint,)))
    q: queue.Queue = queue.Queue()

    def on(sample) -> None:
        q.put((time.perf_counter_ns(), bytes(sample.payload.to_bytes())))

    sub = session.declare_subscriber("cavplan-bench/lext", on)
    cmd = [sys.executable, "-m", "cavplan.bench_link", "publish", endpoint, str(n), str(rate),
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


if __name__ == "__main__":  # the publisher child of zenoh_latency
    if len(sys.argv) == 6 and sys.argv[1] == "publish":
        _publisher(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]))
    else:
        sys.exit("usage: python -m cavplan.bench_link publish ENDPOINT N RATE WARMUP")
