"""``mocaplabel worker``: a Celery worker of the job queue (settings from ``MOCAPLABEL_*``)."""

from __future__ import annotations

import os
import sys

import click

from . import main


@main.command()
@click.option(
    "-Q",
    "--queues",
    default="label,train",
    show_default=True,
    help="which queues to consume: label (short jobs), train (long jobs), or both",
)
@click.option("-c", "--concurrency", type=int, default=None, help="worker processes (default: one per core)")
@click.option(
    "--beat", is_flag=True, help="also run the retraining schedule (run exactly one beat in a cluster)"
)
@click.option("-l", "--loglevel", default="INFO", show_default=True)
@click.option("-n", "--hostname", default=None, help="worker node name (default: celery's)")
def worker(queues: str, concurrency: int | None, beat: bool, loglevel: str, hostname: str | None) -> None:
    """Run a worker. Give long training jobs their own workers: `mocaplabel worker -Q train -c 1`."""
    from models_store.settings import Settings
    from workers.command import worker_argv

    settings = Settings()
    names = {"label": settings.label_queue, "train": settings.train_queue}
    wanted = [names.get(q.strip(), q.strip()) for q in queues.split(",") if q.strip()]
    schedule = None
    if beat:
        settings.home.mkdir(parents=True, exist_ok=True)
        schedule = settings.home / "celerybeat-schedule"
    argv = worker_argv(wanted, concurrency=concurrency, hostname=hostname, loglevel=loglevel,
                       beat_schedule=schedule)  # fmt: skip
    sys.stdout.flush()
    os.execv(sys.executable, argv)
