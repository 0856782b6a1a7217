"""A run with the MEC as a separate process over Zenoh (``cavplan simulate --link zenoh``).

:func:`zenoh_run` starts ``cavplan mec`` as a child process that connects to the endpoint the
simulator listens on, signs with a key pair from ``keys_dir`` (``mec.key.pem``; the vehicle
trusts the ``*.pub.pem`` there) or with a fresh pair made for the run, and shuts it down at the
end (bounded waits; killed if it does not exit). :meth:`RemoteMec.transport` resets the MEC for
one episode and returns the factory :func:`cavplan.sim.episode.run_episode` takes.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from cavplan.config import PlannerConfig
from cavplan.sim.mec import SimulatedLink
from cavplan.sim.scenario import Scenario
from cavplan.v2x.codec import Codec, make_codec
from cavplan.v2x.keys import generate_keys, key_paths, load_trust_store
from cavplan.v2x.link import LinkError, MecLink
from cavplan.v2x.security import Verifier, VerifierParams
from cavplan.v2x.zenoh_link import (
    DEFAULT_ENDPOINT,
    ResetMessage,
    ZenohLink,
    ZenohParams,
    ZenohWorld,
)

SIGNER_ID = "mec"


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

    def cav(self, scn: Scenario, config: PlannerConfig | None = None):
        """The vehicle process's proxy for an episode of ``scn`` (needs ``vehicle_process``);
        the vehicle plans with ``config`` (default: PlannerConfig())."""
        from cavplan.v2x.vehicle_service import RemoteCav

        if self.vehicle is None or self.vehicle.poll() is not None:
            raise LinkError(f"no vehicle process is running (see {self.log_path.parent})")
        return RemoteCav(self.world, scn, self.trust_pem, self.asn1_dir, config)

    def transport(self, scn: Scenario) -> Callable[[SimulatedLink], MecLink]:
        """Reset the MEC for an episode of ``scn`` (fresh tracks, its fault) and return the
        link factory for :func:`cavplan.sim.episode.run_episode`."""
        if self.process.poll() is not None:
            raise LinkError(f"the MEC process has exited (see {self.log_path})")
        self.world.reset(ResetMessage(scn.mec_fault, scn.fault_start, scn.fault_offset))

        def make(link: SimulatedLink) -> MecLink:
            return ZenohLink(self.world, link, Verifier(self.trust, self.verifier_params),
                             self.codec)  # fmt: skip

        return make


def mec_command(endpoint: str, key_file: Path, prefix: str, asn1_dir: Path | None) -> list[str]:
    """The command line of the MEC child process."""
    cmd = [sys.executable, "-m", "cavplan.cli", "mec", "--connect", endpoint, "--prefix", prefix]
    cmd += ["--key-file", str(key_file), "--signer-id", SIGNER_ID, "--idle-timeout", "120"]
    if asn1_dir is not None:
        cmd += ["--asn1", str(asn1_dir)]
    return cmd


@contextlib.contextmanager
def zenoh_run(
    endpoint: str = DEFAULT_ENDPOINT, keys_dir: Path | None = None, asn1_dir: Path | None = None,
    prefix: str = "cavplan", startup_timeout: float = 60.0, log_dir: Path | None = None,
    vehicle_process: bool = False,
) -> Iterator[RemoteMec]:  # fmt: skip
    """Start the MEC process (and with ``vehicle_process`` the vehicle process, ``cavplan
    vehicle``) and the simulator's session; stop them afterwards."""
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cavplan-mec-")))
        if keys_dir is None:
            keys_dir = tmp / "keys"
            generate_keys(keys_dir, SIGNER_ID)
        key_file, _ = key_paths(keys_dir, SIGNER_ID)
        if not key_file.exists():
            raise LinkError(f"--keys: {key_file} not found (make it with `cavplan keys generate "
                            f"--id {SIGNER_ID} --out {keys_dir}`)")  # fmt: skip
        trust = load_trust_store(keys_dir)
        codec = make_codec(asn1_dir)
        world = ZenohWorld(ZenohParams(listen=(endpoint,), prefix=prefix,
                                       startup_timeout=startup_timeout))  # fmt: skip
        stack.callback(world.close)
        log_path = (log_dir or tmp) / "mec.log"
        log = stack.enter_context(open(log_path, "w"))  # noqa: SIM115
        proc = subprocess.Popen(mec_command(endpoint, key_file, prefix, asn1_dir), stdout=log,
                                stderr=subprocess.STDOUT)  # fmt: skip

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
                    "--prefix", prefix]  # fmt: skip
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
                        vproc)  # fmt: skip
