"""The command line of a Celery worker of ``workers.app:app``, built in one place.

``mocaplabel worker``, ``mocaplabel serve`` and the worker processes of the tests and benchmarks all
start their workers with :func:`worker_argv`, so a flag the workers need is added once and every way of
starting one gets it.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

APP = "workers.app:app"


def worker_argv(
    queues: Sequence[str],
    *,
    concurrency: int | None = None,
    hostname: str | None = None,
    loglevel: str = "INFO",
    beat_schedule: Path | None = None,
    pool: str | None = None,
    standalone: bool = False,
) -> list[str]:
    """``[python, -m, celery, -A, workers.app:app, worker, …]`` consuming ``queues`` (broker queue names,
    not roles). ``concurrency`` None leaves Celery's default (one process per core). ``beat_schedule``
    runs the beat inside this worker (``-B``) with its schedule in that file: exactly one per cluster.
    ``standalone`` drops gossip, mingle and the event heartbeat: a worker that neither waits for other
    workers' replies at start-up nor talks to them afterwards (the tests' isolated workers; the job
    heartbeat of ``workers.jobs`` is separate and unaffected)."""
    if not queues:
        raise ValueError("a worker needs at least one queue")
    argv = [sys.executable, "-m", "celery", "-A", APP, "worker", "-Q", ",".join(queues), "-l", loglevel]
    if concurrency:
        argv += ["--concurrency", str(concurrency)]
    if pool:
        argv += ["--pool", pool]
    if hostname:
        argv += ["-n", hostname]
    if standalone:
        argv += ["--without-gossip", "--without-mingle", "--without-heartbeat"]
    if beat_schedule is not None:
        argv += ["-B", "--schedule", str(beat_schedule)]
    return argv
