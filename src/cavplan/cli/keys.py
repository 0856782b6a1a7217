"""`cavplan keys ...`: signing keys of the V2X message authentication (:mod:`cavplan.v2x.security`).

``cavplan keys generate --id mec1 --out keys/`` writes ``keys/mec1.key.pem`` (private, mode 0600;
give it to the MEC server) and ``keys/mec1.pub.pem`` (public; put it in the vehicle's trust-store
directory). User errors raise :class:`cavplan.cli.util.UsageError`, which ``cavplan.cli.main``
prints as one ``error:`` line with exit code 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cavplan.cli.util import UsageError

keys_app = typer.Typer(
    name="keys",
    help="Signing keys (ECDSA P-256, PEM files) of the V2X message authentication.",
    add_completion=False,
)


@keys_app.callback(invoke_without_command=True)
def _keys(ctx: typer.Context) -> None:
    """Signing keys (ECDSA P-256, PEM files) of the V2X message authentication."""
    if ctx.invoked_subcommand is None:  # like `cavplan` alone: print the help
        typer.echo(ctx.get_help())
        raise typer.Exit(0)


@keys_app.command()
def generate(
    signer_id: Annotated[
        str, typer.Option("--id", help="signer id, e.g. mec1 (1-64 of A-Z a-z 0-9 . _ -)")
    ],
    out: Annotated[Path, typer.Option("--out", help="output directory (created if missing)")],
    force: Annotated[bool, typer.Option("--force", help="overwrite existing key files")] = False,
) -> None:
    """Generate a key pair: OUT/ID.key.pem (private, mode 0600) and OUT/ID.pub.pem (public)."""
    from cavplan.v2x.keys import KeyFileError, KeyFileExistsError, generate_keys
    from cavplan.v2x.security import check_signer_id

    try:
        check_signer_id(signer_id)
    except ValueError as exc:
        raise UsageError(f"--id: {exc}") from None
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    try:
        private_path, public_path = generate_keys(out, signer_id, overwrite=force)
    except KeyFileExistsError as exc:
        raise UsageError(f"--out: {exc} (use --force to overwrite)") from None
    except KeyFileError as exc:
        raise UsageError(f"--out: {exc}") from None
    typer.echo(f"private key written to {private_path} (mode 0600, keep it secret)")
    typer.echo(f"public key written to {public_path} (copy it to the receivers' trust store)")
