"""Console entry point. Each sub-command lives in its own module and registers itself on ``main``.

Errors a user can act on (MocapError) become one readable line on stderr and exit code 2.
"""

from __future__ import annotations

import importlib
import sys

import click

from mocaplabel.errors import MocapError

# Sub-command modules; each defines commands with @main.command(). Add yours here.
_COMMAND_MODULES: tuple[str, ...] = (
    "train", "label", "rpc", "triangulate", "serve", "apikeys", "models", "worker", "evaluate", "mine",
    "capturability", "calibrate",
)


class _Group(click.Group):
    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except MocapError as exc:
            click.echo(f"mocaplabel: error: {exc}", err=True)
            sys.exit(2)
        except OSError as exc:  # unwritable output, full disk...: the user can act on it
            where = f" ({exc.filename})" if exc.filename else ""
            click.echo(f"mocaplabel: error: {exc.strerror or exc}{where}", err=True)
            sys.exit(2)


@click.group(cls=_Group)
@click.version_option(package_name="mocaplabel")
def main() -> None:
    """Label optical motion-capture marker clouds, frame by frame."""


for _name in _COMMAND_MODULES:
    importlib.import_module(f"{__name__}.{_name}")
