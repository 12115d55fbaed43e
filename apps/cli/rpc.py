"""``mocaplabel rpc``: the gRPC labelling server on its own."""

from __future__ import annotations

from pathlib import Path

import click

from . import main


@main.command("rpc")
@click.option("--host", default=None, help="address to listen on [default: 127.0.0.1]")
@click.option(
    "--port", type=int, default=None, help="port; 0 picks a free one and prints it [default: 50051]"
)
@click.option("--store", "store_url", default=None, help="model store URL [default: MOCAPLABEL_DATABASE_URL]")
@click.option(
    "--models-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="serve a folder of model files (MOTION/VERSION.model + MOTION/production) instead of the store",
)
@click.option(
    "--calibrations-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="folder of camera calibrations that LabelFrame2D requests may name",
)
@click.option(
    "--engine",
    type=click.Choice(["process", "thread", "inline"]),
    default=None,
    help="run the solver on the event loop for small frames with worker processes for the rest "
    "(default), in worker processes only, or in a thread of the server",
)
@click.option(
    "--inline-extra-candidates",
    type=int,
    default=None,
    help="engine=inline: clouds of at most markers + this many candidates run on the loop [default: 2]",
)
@click.option(
    "--inline-max-ms",
    type=float,
    default=None,
    help="engine=inline: a frame whose solve took longer moves its cloud size off the loop [default: 0.5]",
)
@click.option("--workers", type=int, default=None, help="solver processes [default: cores - 1, at least 1]")
@click.option("--poll-interval", type=float, default=None, help="seconds between reads of `production`")
@click.option(
    "--max-message-bytes",
    "max_receive_message_bytes",
    type=int,
    default=None,
    help="largest request accepted [default: 4 MiB]",
)
@click.option(
    "--lag-report",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="measure event-loop lag; write its percentiles (JSON) here on exit and on SIGUSR1",
)
def rpc(**options: object) -> None:
    """Serve LabellingService (gRPC) with health checks and reflection, until SIGINT/SIGTERM."""
    from services.rpc.server import run
    from services.rpc.settings import RpcSettings

    run(RpcSettings(**{k: v for k, v in options.items() if v is not None}))
