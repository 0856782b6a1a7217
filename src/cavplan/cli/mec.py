"""`cavplan mec` and `cavplan vehicle`: the MEC server and the CAV's software as processes.

`cavplan mec` (:mod:`cavplan.services.mec_service`):

It connects to (or listens on) Zenoh endpoints, takes infrastructure detections, tracks and
predicts them, and publishes the signed environment model L_ext. ``cavplan simulate --link
zenoh`` starts it by itself; run it by hand to serve a simulator elsewhere on loopback. User
errors raise :class:`cavplan.cli.util.UsageError` (one ``error:`` line, exit code 2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cavplan.cli.util import UsageError, endpoint_error, positive_seconds_error, prefix_error


def _check_link(endpoints: dict[str, list[str]], prefix: str, times: dict[str, tuple]) -> None:
    """The endpoints (per option), the key prefix and the times [s] (per option: value, and
    whether 0 is allowed) of `cavplan mec` / `cavplan vehicle`: a
    :class:`~cavplan.cli.util.UsageError` for the first bad one, before a Zenoh session opens."""
    for option, values in endpoints.items():
        for endpoint in values:
            if (why := endpoint_error(endpoint)) is not None:
                raise UsageError(f"{option}: {why}")
    if (why := prefix_error(prefix)) is not None:
        raise UsageError(f"--prefix: {why}")
    for option, (value, zero) in times.items():
        if (why := positive_seconds_error(value, zero)) is not None:
            raise UsageError(f"{option}: {why}")


def _check_control_trust(path: Path | None) -> dict:
    """The trust store of ``--control-trust`` ({} without), or a
    :class:`~cavplan.cli.util.UsageError`."""
    from cavplan.v2x.keys import KeyFileError, load_trust_store

    if path is None:
        return {}
    try:
        return load_trust_store(path)
    except KeyFileError as exc:
        raise UsageError(f"--control-trust: {exc}") from None


def _check_link_key(path: Path | None) -> bytes | None:
    """The secret of ``--link-key`` (None without), or a :class:`~cavplan.cli.util.UsageError` for
    a file that is missing, unreadable, not regular, readable by group or others, or no key."""
    from cavplan.v2x.keys import KeyFileError, check_link_key_file

    if path is None:
        return None
    try:
        return check_link_key_file(path)
    except KeyFileError as exc:
        raise UsageError(f"--link-key: {exc}") from None


LINK_KEY_HELP = (
    "the run's link key (a file of 64 hex digits, mode 0600; `cavplan simulate --link zenoh` "
    "makes one per run): P/detections, P/sync, P/cav/in and P/cav/out are HMAC'd, and what "
    "fails the MAC is dropped and counted; none: those wires are plain"
)


def _echo_refused(who: str, stats: dict) -> None:
    """One line: the control messages refused by kind, and the subscriber queues' drops."""
    refused = {k: v for k, v in stats["control"].items() if k != "accepted" and v}
    typer.echo(f"{who}: control accepted {stats['control']['accepted']}, refused {refused}; "
               f"queue drops {stats['queue_dropped']}")  # fmt: skip


def mec(
    connect: Annotated[
        list[str] | None, typer.Option(help="Zenoh endpoint to connect to (repeatable)")
    ] = None,
    listen: Annotated[
        list[str] | None, typer.Option(help="Zenoh endpoint to listen on (repeatable)")
    ] = None,
    prefix: Annotated[str, typer.Option(help="key-expression prefix")] = "cavplan",
    key_file: Annotated[
        Path | None, typer.Option(help="PEM private key (cavplan keys generate); none: unsigned")
    ] = None,
    signer_id: Annotated[str, typer.Option(help="signer id written into the envelopes")] = "mec",
    control_trust: Annotated[
        Path | None,
        typer.Option(
            help="the world's public key (.pub.pem, or a directory of them): only "
            "P/control and P/ping messages it signed are obeyed; none: no such message"
        ),
    ] = None,
    link_key: Annotated[Path | None, typer.Option(help=LINK_KEY_HELP)] = None,
    asn1: Annotated[
        Path | None, typer.Option(help="ASN.1 directory of the ETSI CPM: encode L_ext as CPM")
    ] = None,
    fault: Annotated[
        str, typer.Option(help="inject a fault: none, outage, offset, ghost, missing")
    ] = "none",
    fault_start: Annotated[
        float | None, typer.Option(help="time the fault starts [s] (with --fault; default 0)")
    ] = None,
    idle_timeout: Annotated[
        float, typer.Option(help="exit after this long without detections [s]")
    ] = 30.0,
    max_runtime: Annotated[float, typer.Option(help="exit after this long in any case [s]")] = 3600,
) -> None:
    """MEC server: detections in over Zenoh, signed L_ext out (default endpoint: connect to
    tcp/127.0.0.1:7447, where `cavplan simulate --link zenoh` listens)."""
    from pydantic import ValidationError

    from cavplan.road.junction import load_builtin
    from cavplan.services.mec_service import MecServiceParams, serve
    from cavplan.services.zenoh_link import DEFAULT_ENDPOINT, ZenohParams
    from cavplan.v2x.codec import CodecError
    from cavplan.v2x.keys import KeyFileError, check_private_key_file
    from cavplan.v2x.link import LinkError
    from cavplan.v2x.security import check_signer_id

    if fault not in ("none", "outage", "offset", "ghost", "missing"):
        raise UsageError(f"--fault: unknown fault {fault!r}")
    if fault == "none" and fault_start is not None:
        raise UsageError("--fault-start goes with --fault (no fault is injected)")
    fault_start = 0.0 if fault_start is None else fault_start
    _check_link({"--connect": connect or [], "--listen": listen or []}, prefix,
                {"--fault-start": (fault_start, True), "--idle-timeout": (idle_timeout, False),
                 "--max-runtime": (max_runtime, False)})  # fmt: skip
    try:
        check_signer_id(signer_id)
    except ValueError as exc:
        raise UsageError(f"--signer-id: {exc}") from None
    if not connect and not listen:
        connect = [DEFAULT_ENDPOINT]
    try:
        params = MecServiceParams(
            zenoh=ZenohParams(connect=tuple(connect or ()), listen=tuple(listen or ()),
                              prefix=prefix),  # fmt: skip
            key_file=key_file, signer_id=signer_id, asn1_dir=asn1, fault=fault,
            fault_start=fault_start, idle_timeout=idle_timeout, max_runtime=max_runtime,
            control_trust=control_trust, link_key=link_key,
        )  # fmt: skip
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        raise UsageError(f"{where}: {err['msg']}") from None
    if key_file is not None:  # missing, not a regular file, mode & 0o077, public, encrypted…
        try:
            check_private_key_file(key_file)
        except KeyFileError as exc:
            raise UsageError(f"--key-file: {exc}") from None
    _check_control_trust(control_trust)
    _check_link_key(link_key)
    try:
        stats = serve(params, load_builtin("occluded_yield_junction"), log=typer.echo)
    except (LinkError, CodecError) as exc:
        raise UsageError(str(exc)) from None
    _echo_refused("mec", stats)
    typer.echo(
        f"mec: {stats['batches']} batches, {stats['published']} messages published, "
        f"{stats['bad_input']} bad inputs, {stats['bad_mac']} bad MACs, "
        f"{stats['mac_replayed']} replayed; stopped ({stats['reason']})"
    )


def vehicle(
    connect: Annotated[
        list[str] | None, typer.Option(help="Zenoh endpoint to connect to (repeatable)")
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option(help="Zenoh endpoint to listen on (repeatable; default: none)"),
    ] = None,
    prefix: Annotated[str, typer.Option(help="key-expression prefix")] = "cavplan",
    control_trust: Annotated[
        Path | None,
        typer.Option(
            help="the world's public key (.pub.pem, or a directory of them): only "
            "P/control messages it signed are obeyed; none: no such message"
        ),
    ] = None,
    link_key: Annotated[Path | None, typer.Option(help=LINK_KEY_HELP)] = None,
    idle_timeout: Annotated[
        float, typer.Option(help="exit after this long without input [s]")
    ] = 60.0,
    max_runtime: Annotated[float, typer.Option(help="exit after this long in any case [s]")] = 3600,
) -> None:
    """The CAV's software as its own process (L_ego tracking, L_ext verification and decoding,
    p_rel, planner, NMPC), lock-stepped with `cavplan simulate --link zenoh`
    (which starts it by itself)."""
    from cavplan.road.junction import load_builtin
    from cavplan.services.vehicle_service import serve_vehicle
    from cavplan.services.zenoh_link import DEFAULT_ENDPOINT, ZenohParams
    from cavplan.v2x.link import LinkError

    _check_link(
        {"--connect": connect or [], "--listen": listen or []},
        prefix,
        {"--idle-timeout": (idle_timeout, False), "--max-runtime": (max_runtime, False)},
    )
    params = ZenohParams(connect=tuple(connect or [DEFAULT_ENDPOINT]),
                         listen=tuple(listen or ()), prefix=prefix)  # fmt: skip
    trust = _check_control_trust(control_trust)
    secret = _check_link_key(link_key)
    try:
        stats = serve_vehicle(params, load_builtin("occluded_yield_junction"), idle_timeout,
                              max_runtime, control_trust=trust, link_key=secret)  # fmt: skip
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    _echo_refused("vehicle", stats)
    typer.echo(f"vehicle: {stats['episodes']} episodes, {stats['steps']} steps, "
               f"{stats['bad_input']} bad inputs, {stats['repeated']} repeated requests, "
               f"{stats['bad_mac']} bad MACs, {stats['mac_replayed']} replayed; "
               f"stopped ({stats['reason']})")  # fmt: skip
