"""``mocaplabel apikeys create|list|revoke``: the keys the REST API's write endpoints require."""

from __future__ import annotations

import click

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
@_store_option
def create(name: str, store: str | None) -> None:
    """Create a key named NAME and print it: the only time it is shown."""
    _record, key = _keys(store).create(name)
    click.echo(key)


@apikeys.command("list")
@_store_option
def list_(store: str | None) -> None:
    """Id, name, state and creation time of every key (never the key itself)."""
    for k in _keys(store).list():
        click.echo(f"{k.id}\t{k.name}\t{'revoked' if k.revoked else 'active'}\t{k.created.isoformat()}")


@apikeys.command("revoke")
@click.argument("key_id", type=int)
@_store_option
def revoke(key_id: int, store: str | None) -> None:
    """Revoke the key with id KEY_ID (see `apikeys list`)."""
    _keys(store).revoke(key_id)
    click.echo(f"revoked key {key_id}")
