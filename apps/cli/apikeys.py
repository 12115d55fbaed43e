"""``mocaplabel apikeys create|list|revoke``: the keys every REST and gRPC call needs.

A key acts for one clinic (``--clinic CLINIC``: it sees only that clinic's trials and jobs) or is an
admin key (``--admin``: models, the audit log, every clinic's records). One of the two must be chosen.
"""

from __future__ import annotations

import click

from mocaplabel.errors import MocapError

from . import main

_store_option = click.option(
    "--store",
    envvar="MOCAPLABEL_DATABASE_URL",
    default=None,
    help="SQLAlchemy URL of the store (default: the embedded SQLite one).",
)


def _keys(store: str | None):
    from models_store.store import open_store

    return open_store(store or None, install_default=False).api_keys


@main.group()
def apikeys() -> None:
    """Create, list and revoke API keys (stored as sha256; a key is shown once)."""


@apikeys.command("create")
@click.argument("name")
@click.option("--clinic", default=None, help="the clinic the key acts for (lower-case, e.g. clinic-a)")
@click.option("--admin", is_flag=True, help="an admin key: models, the audit log, every clinic's records")
@_store_option
def create(name: str, clinic: str | None, admin: bool, store: str | None) -> None:
    """Create a key named NAME for a clinic (or an admin key) and print it: the only time it is shown."""
    if admin == (clinic is not None):
        raise MocapError("say whom the key is for: --clinic CLINIC, or --admin (not both)")
    _record, key = _keys(store).create(name, clinic=clinic, admin=admin)
    click.echo(key)


@apikeys.command("list")
@_store_option
def list_(store: str | None) -> None:
    """Id, name, role, state and creation time of every key (never the key itself)."""
    for k in _keys(store).list():
        state = "revoked" if k.revoked else "active"
        click.echo(f"{k.id}\t{k.name}\t{k.role}\t{state}\t{k.created.isoformat()}")


@apikeys.command("revoke")
@click.argument("key_id", type=int)
@_store_option
def revoke(key_id: int, store: str | None) -> None:
    """Revoke the key with id KEY_ID (see `apikeys list`)."""
    _keys(store).revoke(key_id)
    click.echo(f"revoked key {key_id}")
