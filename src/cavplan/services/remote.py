"""A run with the MEC as a separate process over Zenoh (``cavplan simulate --link zenoh``).

:func:`zenoh_run` starts ``cavplan mec`` as a child process that connects to the endpoint the
simulator listens on, signs with a key pair from ``keys_dir`` (``mec.key.pem``; the vehicle
trusts the ``*.pub.pem`` there) or with a fresh pair made for the run, and shuts it down at the
end (bounded waits; killed if it does not exit). :meth:`RemoteMec.transport` resets the MEC for
one episode and returns the factory :func:`cavplan.sim.episode.run_episode` takes.

The children connect to that endpoint and listen nowhere (``vehicle_listen``: the vehicle also
on that endpoint). The world signs its ``P/ping`` and ``P/control`` messages with a key pair of
its own, made for the run (signer :data:`cavplan.services.zenoh_link.CONTROL_SIGNER`); the children
get its public half (``--control-trust``) and obey nothing else. ``P/detections``, ``P/sync``,
``P/cav/in`` and ``P/cav/out`` are MAC'd (:class:`cavplan.services.zenoh_link.LinkSealer`) with a
secret made for the run (32 bytes of :func:`secrets.token_bytes`), handed to the children in a
file of mode 0600 in the run's private temporary directory (``--link-key FILE``; not on the
command line, which ``ps`` shows).

The keys are checked (:func:`cavplan.v2x.keys.check_key_dir`) before a process starts. A MEC
that stops answering during an episode is in the link's counters as ``mec_lost`` (simulated
time t [s] and why: whether its process has exited); a vehicle process that dies ends the
episode ``aborted`` with a :class:`LinkError` that says how it died.
"""

from __future__ import annotations

import contextlib
import secrets
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from cavplan.config import PlannerConfig
from cavplan.services.zenoh_link import (
    CONTROL_SIGNER,
    DEFAULT_ENDPOINT,
    ResetMessage,
    ZenohLink,
    ZenohParams,
    ZenohWorld,
)
from cavplan.sim.scenario import Scenario
from cavplan.v2x.codec import Codec, make_codec
from cavplan.v2x.keys import (
    LINK_KEY_BYTES,
    check_key_dir,
    generate_keys,
    key_paths,
    load_private_key,
    write_link_key,
)
from cavplan.v2x.link import LinkError, MecLink
from cavplan.v2x.radio import SimulatedLink
from cavplan.v2x.security import Signer, Verifier, VerifierParams

SIGNER_ID = "mec"


def process_status(proc: subprocess.Popen | None) -> str | None:
    """How a child process ended ("killed by SIGKILL", "exit code 2"), None while it runs."""
    rc = None if proc is None else proc.poll()
    if rc is None:
        return None
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


def _vehicle_error(exc: LinkError, process, log_path: Path, t: float | None = None) -> LinkError:
    """``exc`` of the vehicle's proxy, or, if its process has died, an error that says so."""
    status = process_status(process)
    if status is None:
        return exc
    at = "" if t is None else f" at t = {t:.2f} s"
    return LinkError(f"the vehicle process died{at} ({status}; see {log_path})")


@dataclass
class WatchedZenohLink(ZenohLink):
    """A :class:`ZenohLink` that records when (simulated t [s]) and why the MEC was lost."""

    process: subprocess.Popen | None = None
    log_path: Path | None = None
    lost_at: float | None = None

    def publish(self, detections) -> None:
        was_dead = self.dead
        super().publish(detections)
        if self.dead and not was_dead:
            self.lost_at = float(detections.t)

    def stats(self) -> dict:
        out = super().stats()
        if self.lost_at is not None:
            status = process_status(self.process)
            why = (f"the MEC process exited ({status}; see {self.log_path})" if status
                   else f"no answer within {self.world.params.step_timeout:g} s")  # fmt: skip
            out["mec_lost"] = {"t": self.lost_at, "reason": why}
        return out


class WatchedCav:
    """The vehicle process's proxy (:class:`cavplan.services.vehicle_service.RemoteCav`) whose
    :class:`LinkError` says whether, how and when (simulated t [s]) the process died."""

    wants_raw = True

    def __init__(self, cav, process: subprocess.Popen | None, log_path: Path) -> None:
        self._cav, self._process, self._log_path = cav, process, log_path

    def _error(self, exc: LinkError, t: float | None = None) -> LinkError:
        return _vehicle_error(exc, self._process, self._log_path, t)

    def step(self, t, *args):
        try:
            return self._cav.step(t, *args)
        except LinkError as exc:
            raise self._error(exc, float(t)) from None

    def finish(self) -> None:
        try:
            self._cav.finish()
        except LinkError as exc:
            raise self._error(exc) from None

    @property
    def control_log(self) -> list:
        try:
            return self._cav.control_log
        except LinkError as exc:
            raise self._error(exc) from None

    def stats(self) -> dict:
        try:
            return self._cav.stats()
        except LinkError as exc:
            raise self._error(exc) from None


@dataclass
class RemoteMec:
    """The running MEC process and the simulator's session."""

    world: ZenohWorld
    process: subprocess.Popen
    trust: dict
    codec: Codec
    verifier_params: VerifierParams
    log_path: Path
    trust_pem: dict[str, str]
    asn1_dir: Path | None = None
    vehicle: subprocess.Popen | None = None
    link_key_file: Path | None = None  # the run's link key (mode 0600), for a restarted MEC

    def cav(self, scn: Scenario, config: PlannerConfig | None = None):
        """The vehicle process's proxy for an episode of ``scn`` (needs ``vehicle_process``);
        the vehicle plans with ``config`` (default: PlannerConfig())."""
        from cavplan.services.vehicle_service import RemoteCav

        vehicle_log = self.log_path.with_name("vehicle.log")
        if self.vehicle is None:
            raise LinkError("no vehicle process is running (vehicle_process is off)")
        if (status := process_status(self.vehicle)) is not None:
            raise LinkError(f"the vehicle process has exited ({status}; see {vehicle_log})")
        try:
            cav = RemoteCav(self.world, scn, self.trust_pem, self.asn1_dir, config)
        except LinkError as exc:
            raise _vehicle_error(exc, self.vehicle, vehicle_log) from None
        return WatchedCav(cav, self.vehicle, vehicle_log)

    def transport(self, scn: Scenario) -> Callable[[SimulatedLink], MecLink]:
        """Reset the MEC for an episode of ``scn`` (fresh tracks, its fault) and return the
        link factory for :func:`cavplan.sim.episode.run_episode`."""
        if (status := process_status(self.process)) is not None:
            raise LinkError(f"the MEC process has exited ({status}; see {self.log_path})")
        self.world.reset(ResetMessage(scn.mec_fault, scn.fault_start, scn.fault_offset))

        def make(link: SimulatedLink) -> MecLink:
            return WatchedZenohLink(self.world, link, Verifier(self.trust, self.verifier_params),
                                    self.codec, process=self.process,
                                    log_path=self.log_path)  # fmt: skip

        return make


def mec_command(endpoint: str, key_file: Path, prefix: str, asn1_dir: Path | None,
                control_trust: Path | None = None,
                link_key: Path | None = None) -> list[str]:  # fmt: skip
    """The command line of the MEC child process (``control_trust``: the world's public key;
    ``link_key``: the file of the run's link key)."""
    cmd = [sys.executable, "-m", "cavplan.cli", "mec", "--connect", endpoint, "--prefix", prefix]
    cmd += ["--key-file", str(key_file), "--signer-id", SIGNER_ID, "--idle-timeout", "120"]
    if asn1_dir is not None:
        cmd += ["--asn1", str(asn1_dir)]
    if control_trust is not None:
        cmd += ["--control-trust", str(control_trust)]
    if link_key is not None:
        cmd += ["--link-key", str(link_key)]
    return cmd


@contextlib.contextmanager
def zenoh_run(
    endpoint: str = DEFAULT_ENDPOINT, keys_dir: Path | None = None, asn1_dir: Path | None = None,
    prefix: str = "cavplan", startup_timeout: float = 60.0, log_dir: Path | None = None,
    vehicle_process: bool = False, vehicle_listen: str | None = None,
) -> Iterator[RemoteMec]:  # fmt: skip
    """Start the MEC process (and with ``vehicle_process`` the vehicle process, ``cavplan
    vehicle``) and the simulator's session; stop them afterwards. The children listen nowhere
    (they connect to ``endpoint``), the vehicle on ``vehicle_listen`` if given."""
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cavplan-mec-")))
        if keys_dir is None:
            keys_dir = tmp / "keys"
            generate_keys(keys_dir, SIGNER_ID)
        key_file, _ = key_paths(keys_dir, SIGNER_ID)
        # before a process starts: the MEC's key and that the trust store holds its public half
        _, trust = check_key_dir(keys_dir, SIGNER_ID)
        codec = make_codec(asn1_dir)
        # the world's own key for P/ping and P/control, made for this run (the children trust
        # its public half only for those)
        control_key, control_pub = generate_keys(tmp / "control", CONTROL_SIGNER)
        control_signer = Signer(CONTROL_SIGNER, load_private_key(control_key))
        # the run's link key (P/detections, P/sync, P/cav/in, P/cav/out), in a file of mode
        # 0600 in the private temporary directory (mode 0700), not on the command line
        link_key = secrets.token_bytes(LINK_KEY_BYTES)
        link_key_file = write_link_key(tmp / "link.key", link_key)
        world = ZenohWorld(ZenohParams(listen=(endpoint,), prefix=prefix,
                                       startup_timeout=startup_timeout),
                           control_signer=control_signer, link_key=link_key)  # fmt: skip
        stack.callback(world.close)
        log_path = (log_dir or tmp) / "mec.log"
        log = stack.enter_context(open(log_path, "w"))  # noqa: SIM115
        proc = subprocess.Popen(mec_command(endpoint, key_file, prefix, asn1_dir, control_pub,
                                            link_key_file),
                                stdout=log, stderr=subprocess.STDOUT)  # fmt: skip

        def stop() -> None:
            if proc.poll() is None:
                world.shutdown_services()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)

        stack.callback(stop)
        vproc = None
        if vehicle_process:
            vlog = stack.enter_context(open(log_path.with_name("vehicle.log"), "w"))  # noqa: SIM115
            vcmd = [sys.executable, "-m", "cavplan.cli", "vehicle", "--connect", endpoint,
                    "--prefix", prefix, "--control-trust", str(control_pub),
                    "--link-key", str(link_key_file)]  # fmt: skip
            if vehicle_listen is not None:
                vcmd += ["--listen", vehicle_listen]
            vproc = subprocess.Popen(vcmd, stdout=vlog, stderr=subprocess.STDOUT)

            def stop_vehicle() -> None:
                if vproc.poll() is None:
                    world.shutdown_services()
                    try:
                        vproc.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        vproc.kill()
                        vproc.wait(timeout=10)

            stack.callback(stop_vehicle)
        pems = {p.name[: -len(".pub.pem")]: p.read_text() for p in keys_dir.glob("*.pub.pem")}
        yield RemoteMec(world, proc, trust, codec, VerifierParams(), log_path, pems, asn1_dir,
                        vproc, link_key_file)  # fmt: skip
