"""``mocaplabel models list|show|register|promote|rollback|delete``: the versioned models of the store.

The store is ``--store URL`` or ``MOCAPLABEL_DATABASE_URL`` (default: the embedded SQLite under
``~/.local/share/mocaplabel``). The model store is imported only when a command runs, so the core never
depends on SQLAlchemy.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from . import main

_STORE = click.option(
    "--store",
    "store_url",
    envvar="MOCAPLABEL_DATABASE_URL",
    default=None,
    help="SQLAlchemy URL of the model store (default: the embedded SQLite store)",
)
_JSON = click.option("--json", "as_json", is_flag=True, help="print JSON instead of a table")


def open_cli_store(url: str | None):
    from models_store import open_store

    return open_store(url or None)


def register_in_store(
    model,
    *,
    motion: str,
    marker_model: str,
    files,
    params: dict | None = None,
    alias: str | None = None,
    store_url: str | None = None,
):
    """Register a freshly trained model (what ``mocaplabel train`` does besides ``-o FILE``): the next
    version of ``motion`` with the sha256 of each training file as lineage."""
    from mocaplabel import model_io
    from models_store import file_hashes

    return open_cli_store(store_url).models.register(
        motion,
        model_io.dumps(model),
        marker_model=marker_model,
        params=params or {},
        training_files=file_hashes(files),
        metrics=dict(model.meta.get("metrics", {})),
        alias=alias,
        reason={"by": "cli train"},
    )


@main.group()
def models() -> None:
    """List, inspect, promote and roll back the versioned labelling models of each motion type."""


@models.command("list")
@_STORE
@_JSON
def list_cmd(store_url: str | None, as_json: bool) -> None:
    """Motion types with their number of versions and where their aliases point."""
    rows = open_cli_store(store_url).models.list_motions()
    if as_json:
        click.echo(json.dumps([r.to_dict() for r in rows], indent=2))
        return
    if not rows:
        click.echo("no models yet: train one with `mocaplabel train` or register a model file")
        return
    click.echo(f"{'motion':<16} {'versions':>8}  aliases")
    for r in rows:
        aliases = ", ".join(f"{k}=v{v}" for k, v in sorted(r.aliases.items())) or "-"
        click.echo(f"{r.name:<16} {r.n_versions:>8}  {aliases}")


@models.command("show")
@click.argument("motion")
@click.argument("version", required=False)
@_STORE
@_JSON
def show_cmd(motion: str, version: str | None, store_url: str | None, as_json: bool) -> None:
    """The versions of MOTION, or one VERSION (a number or an alias) in full."""
    registry = open_cli_store(store_url).models
    if version is None:
        versions = registry.list_versions(motion)
        if as_json:
            click.echo(json.dumps([v.to_dict() for v in versions], indent=2))
            return
        width = max([16, *(len(v.marker_model) for v in versions)])  # plug-in-gait-lower-16 is 21
        click.echo(
            f"{'version':>7}  {'created (UTC)':<19}  {'marker model':<{width}} {'parent':>6}  "
            f"{'sha256':<12}  aliases"
        )
        for v in versions:
            click.echo(
                f"{v.version:>7}  {v.created:%Y-%m-%d %H:%M:%S}  {v.marker_model:<{width}} "
                f"{v.parent_version if v.parent_version is not None else '-':>6}  {v.artifact_sha256[:12]}  "
                f"{', '.join(v.aliases) or '-'}"
            )
        return
    mv = registry.resolve(motion, version)
    click.echo(json.dumps(mv.to_dict(), indent=2))


@models.command("register")
@click.argument("model_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--motion", required=True, help="motion type, e.g. gait")
@click.option("--marker-model", default="helen-hayes-15", show_default=True)
@click.option("--alias", default=None, help="also point this alias (e.g. candidate) at the new version")
@click.option("--note", default="", help="free text kept with the version")
@_STORE
def register_cmd(
    model_file: Path, motion: str, marker_model: str, alias: str | None, note: str, store_url: str | None
) -> None:
    """Add a stand-alone model file (from `mocaplabel train -o FILE`) as the next version of MOTION."""
    from mocaplabel import model_io

    data = model_file.read_bytes()
    model_io.loads(data)  # refuse a file that is not a valid model before it becomes a version
    mv = open_cli_store(store_url).models.register(
        motion,
        data,
        marker_model=marker_model,
        alias=alias,
        note=note or f"registered from {model_file.name}",
        reason={"by": "cli register"},
    )
    click.echo(f"registered {motion} v{mv.version} ({mv.artifact_sha256[:12]})")


@models.command("promote")
@click.argument("motion")
@click.argument("version", type=int)
@click.option("--alias", default="production", show_default=True)
@click.option("--force", is_flag=True, help="promote to production even if the gate finds it worse, or "
              "it would move production to another marker model")
@_STORE
def promote_cmd(motion: str, version: int, alias: str, force: bool, store_url: str | None) -> None:
    """Point ALIAS (default production) of MOTION at VERSION; production only through the evaluation
    gate (VERSION and the production of its marker model evaluated on the held validation set, and
    recorded; another marker model than production's needs --force)."""
    store = open_cli_store(store_url)
    if alias != "production":
        store.models.promote(motion, version, alias, reason={"by": "cli promote"})
    else:
        import getpass

        from models_store import gate
        from models_store.audit import Principal

        # the evaluation is recorded in the store (and refusals are raised with its figures)
        who = Principal(f"cli:{getpass.getuser()}", None, True)
        gate.promote(store, motion, version, who, force=force, reason={"via": "cli"})
    click.echo(f"{motion} {alias} -> v{version}")


@models.command("rollback")
@click.argument("motion")
@click.option("--alias", default="production", show_default=True)
@_STORE
def rollback_cmd(motion: str, alias: str, store_url: str | None) -> None:
    """Move ALIAS of MOTION back to the version it named before its last promotion."""
    mv = open_cli_store(store_url).models.rollback(motion, alias, reason={"by": "cli rollback"})
    click.echo(f"{motion} {alias} -> v{mv.version}")


@models.command("install-shipped")
@click.option("--motion", default="gait", show_default=True)
@_STORE
def install_shipped_cmd(motion: str, store_url: str | None) -> None:
    """Add the models this release ships for MOTION's marker models the store has no usable version of
    (an upgrade's new marker models); no alias is moved, production stays yours."""
    from models_store.default import install_default

    got = install_default(open_cli_store(store_url), motion, upgrade=True)
    for mv in got:
        click.echo(f"installed {motion} v{mv.version} ({mv.marker_model})")
    if not got:
        click.echo(f"{motion}: every shipped marker model is in the store already")


@models.command("delete")
@click.argument("motion")
@click.argument("version", type=int)
@_STORE
def delete_cmd(motion: str, version: int, store_url: str | None) -> None:
    """Delete VERSION of MOTION (refused while an alias points at it)."""
    open_cli_store(store_url).models.delete(motion, version)
    click.echo(f"deleted {motion} v{version}")
