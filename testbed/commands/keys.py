"""``dpi-testbed keys``: provision beacon-signing keyrings (:mod:`testbed.trust.auth`).

``keys generate --out DIR --vehicles 10.0.0.1,10.0.0.2 [--scheme ed25519|hmac]`` writes
``DIR/keyring.toml`` with every private key (what a simulation, or the provisioning station,
holds); ``--public`` also writes ``DIR/public.toml``, the same keyring without private keys (what
receivers are given under Ed25519). The scheme names are those of ``swarm --auth``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, out_option

KEYRING_FILE = "keyring.toml"
PUBLIC_FILE = "public.toml"

keys_app = typer.Typer(help="Provision beacon-signing keys.", no_args_is_help=True)


@keys_app.command("generate")
def generate(
    out: Annotated[Path, out_option(f"Output folder ({KEYRING_FILE}, with private keys; "
                                    f"{PUBLIC_FILE} with --public).")],
    vehicles: Annotated[str, typer.Option(
        help="Comma-separated D-IDs (IPv4), e.g. 10.0.0.1,10.0.0.2")],
    scheme: Annotated[str, typer.Option(
        help="Signature scheme: ed25519 (default) or hmac (HMAC-SHA256-128, one swarm "
             "secret).")] = "ed25519",
    key_id: Annotated[int, typer.Option(help="Key epoch 0–255 written into every entry.")] = 0,
    seed: Annotated[int | None, typer.Option(
        help="Derive keys from this seed (reproducible simulations only); default: the OS "
             "random source.")] = None,
    public: Annotated[bool, typer.Option(
        help=f"Also write {PUBLIC_FILE}: the keyring without private keys.")] = False,
) -> None:
    """Generate one key per vehicle (or one swarm secret) and write the keyring."""
    from testbed.trust.auth import generate_keyring, scheme_of, write_keyring

    ids = [v.strip() for v in vehicles.split(",") if v.strip()]
    ring = generate_keyring(ids, scheme_of(scheme, "--scheme"), seed=seed, key_id=key_id)
    with OutputFolder(out):
        write_keyring(out / KEYRING_FILE, ring)
        if public:
            write_keyring(out / PUBLIC_FILE, ring.public())
        typer.echo(f"{scheme}, {len(ring.vehicles)} vehicles")
