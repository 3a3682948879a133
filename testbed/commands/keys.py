"""``dpi-testbed keys``: provision beacon-signing keyrings (:mod:`testbed.trust.auth`).

``keys generate --out keyring.toml --vehicles 10.0.0.1,10.0.0.2`` writes a keyring with every
private key (what a simulation, or the provisioning station, holds); ``--public-out`` also writes
the same keyring without private keys (what receivers are given under Ed25519).
"""

from __future__ import annotations

from pathlib import Path

import typer

from testbed.cli import app

keys_app = typer.Typer(help="Provision beacon-signing keys.", no_args_is_help=True)
app.add_typer(keys_app, name="keys")


@keys_app.command("generate")
def generate(
    out: Path = typer.Option(..., help="Keyring TOML to write (with private keys)."),
    vehicles: str = typer.Option(..., help="Comma-separated D-IDs (IPv4), e.g. 10.0.0.1,10.0.0.2"),
    scheme: str = typer.Option("ed25519", help="ed25519 (default) or hmac-sha256-128."),
    key_id: int = typer.Option(0, help="Key epoch 0–255 written into every entry."),
    seed: int = typer.Option(None, help="Derive keys from this seed (reproducible simulations "
                                        "only); default: the OS random source."),
    public_out: Path = typer.Option(None, help="Also write the keyring without private keys."),
) -> None:
    """Generate one key per vehicle (or one swarm secret) and write the keyring."""
    from testbed.trust.auth import generate_keyring, write_keyring

    ids = [v.strip() for v in vehicles.split(",") if v.strip()]
    ring = generate_keyring(ids, scheme, seed=seed, key_id=key_id)
    write_keyring(out, ring)
    typer.echo(f"wrote {out} ({scheme}, {len(ring.vehicles)} vehicles)")
    if public_out is not None:
        write_keyring(public_out, ring.public())
        typer.echo(f"wrote {public_out} (no private keys)")
