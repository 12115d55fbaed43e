"""How every task runs a job: idempotent by job id, state in the database, progress via task state.

``run_job(task, job_id, body)``:

1. ``store.jobs.start`` marks the job running and counts the delivery, or returns None when the job has
   already finished: a redelivered message then does nothing and is acknowledged.
2. ``body(ctx)`` does the work, reporting progress with ``ctx.progress`` (database + Celery ``PROGRESS``
   state), and returns a result dict. Writes that must happen exactly once (a labelled trial, a version)
   go through ``ctx.succeed(result, also=...)``, which commits them in the transaction that marks the
   job succeeded, and only if nobody marked it first.
3. A MocapError (bad input, unknown model) fails the job at once; a transient database or broker error
   is retried with exponential backoff up to ``task_max_retries``; anything else fails the job with the
   exception text. A job whose worker died ``MAX_DELIVERIES`` times is failed instead of looping.
4. A job cancelled while it runs (``DELETE /v1/jobs/{id}``) is stopped by its heartbeat thread, which
   raises ``JobCancelled`` in the thread running the body; nothing it would have written is written (its
   writes go through ``ctx.succeed``, refused for a cancelled job, or are checked with
   ``ctx.check_cancelled`` just before).
"""

from __future__ import annotations

import ctypes
import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import kombu.exceptions
import sqlalchemy.exc
from celery import Task
from celery.exceptions import Retry, SoftTimeLimitExceeded, TimeLimitExceeded
from sqlalchemy.engine import Connection

from mocaplabel.errors import MocapError
from models_store import Job, JobBusyError, Store, open_store
from models_store.settings import Settings

log = logging.getLogger(__name__)

MAX_DELIVERIES = 6  # crash redeliveries plus transient retries
TRANSIENT = (
    sqlalchemy.exc.OperationalError,
    sqlalchemy.exc.InterfaceError,
    kombu.exceptions.OperationalError,
    ConnectionError,
    TimeoutError,
)


class JobTask(Task):
    """Base of every job task: a job whose process the pool killed at the hard time limit is failed in
    the database too (the task body never got the chance), instead of looking as if it still ran."""

    def on_failure(self, exc, task_id, args, kwargs, einfo) -> None:
        if not isinstance(exc, TimeLimitExceeded):
            return  # failures inside the body are recorded by run_job; lost workers are redelivered
        try:
            store = get_store()
            if store.jobs.find(task_id) is not None:
                store.jobs.fail(task_id, f"the job was stopped at its hard time limit ({self.time_limit} s)")
        except Exception:
            log.exception("could not record the hard time limit of job %s", task_id)


class JobFailed(Exception):
    """Raised after a job is marked failed, so Celery's task state says FAILURE too."""


class JobCancelled(Exception):
    """Raised inside a running job whose row was marked ``cancelled``."""


@lru_cache(maxsize=1)
def worker_settings() -> Settings:
    """The workers' settings, read once per process (task decorators need them at import)."""
    return Settings()


def get_store() -> Store:
    """This process's store (engines are per process, so this is safe after the prefork fork)."""
    return open_store(settings=worker_settings())


@dataclass
class JobContext:
    store: Store
    job: Job
    task: Task
    on_failure: Callable[[str], None] | None = None
    _last_progress: float = field(default=0.0, repr=False)
    _done: dict | None = field(default=None, repr=False)

    @property
    def params(self) -> dict:
        return self.job.params

    def progress(self, fraction: float, message: str | None = None) -> None:
        """Report progress (0..1). Throttled to a few writes per second."""
        now = time.monotonic()
        if now - self._last_progress < 0.25 and fraction < 1.0:
            return
        self._last_progress = now
        self.store.jobs.update_progress(self.job.id, fraction, message)
        if self.task.request.id:
            self.task.update_state(
                state="PROGRESS",
                meta={"job_id": self.job.id, "progress": float(fraction), "message": message},
            )

    def check_cancelled(self) -> None:
        """Raise JobCancelled when the job was cancelled: call it before a write that is not part of
        ``succeed``'s transaction (registering a model version)."""
        if self.store.jobs.is_cancelled(self.job.id):
            raise JobCancelled(self.job.id)

    def succeed(self, result: dict, also: Callable[[Connection], None] | None = None) -> bool:
        """Mark the job succeeded and run ``also(conn)`` in the same transaction, once. False (and no
        write) when another delivery finished the job first."""
        with self.store.engine.begin() as conn:
            first = self.store.jobs.succeed(self.job.id, result, conn=conn)
            if first and also is not None:
                also(conn)
        self._done = result
        return first


def worker_name(task: Task) -> str:
    return f"{task.request.hostname or socket.gethostname()}:{os.getpid()}"


class Heartbeat:
    """A daemon thread touching the job's heartbeat while the job runs, so sweepers and redeliveries can
    tell a live job from one whose worker died; and stopping the job (JobCancelled raised in the thread
    that entered the block) when its row says it was cancelled."""

    def __init__(self, store: Store, job_id: str, interval: float) -> None:
        self._stop = threading.Event()
        self._armed = threading.Lock()  # held while the job may still be interrupted
        self._target = threading.get_ident()
        self.cancelled = False
        self._thread = threading.Thread(target=self._run, args=(store, job_id, interval), daemon=True)

    def _run(self, store: Store, job_id: str, interval: float) -> None:
        while not self._stop.wait(interval):
            try:
                store.jobs.touch(job_id)
                if store.jobs.is_cancelled(job_id):
                    self._interrupt()
                    return
            except Exception:  # a missed beat only makes the job look older
                log.warning("heartbeat of job %s failed", job_id, exc_info=True)

    def _interrupt(self) -> None:
        with self._armed:
            if self._stop.is_set():
                return
            self.cancelled = True
            exc = ctypes.py_object(JobCancelled)
            ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self._target), exc)

    def __enter__(self) -> Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        with self._armed:
            self._stop.set()
        if self.cancelled:  # fired after the body had returned: drop it, it must not escape the task
            ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self._target), None)


BUSY_RECHECKS = 3  # looks at a job that seems to run elsewhere, job_stale_after apart


def run_job(task: Task, job_id: str, body: Callable[[JobContext], dict]) -> dict:
    store = get_store()
    s = worker_settings()
    try:
        job = store.jobs.start(job_id, worker=worker_name(task), stale_after=s.job_stale_after)
    except JobBusyError as exc:
        # A duplicate message while the job's row still looks alive. When only the worker's pool process
        # was killed, its message comes back at once while the row's heartbeat is still fresh: look again
        # once the job would have gone stale, a few times (not for as long as a training runs, which
        # made one message loop); past that, the recovery sweep re-sends the job should its worker die.
        if task.request.retries < BUSY_RECHECKS:
            log.info("%s; looking again in %.0f s", exc, s.job_stale_after)
            raise task.retry(countdown=s.job_stale_after, max_retries=BUSY_RECHECKS) from None
        log.info("%s; dropping the duplicate message", exc)
        return {"status": "running elsewhere"}
    if job is None:
        done = store.jobs.get(job_id)
        log.info("job %s already %s; acknowledging the redelivered message", job_id, done.status)
        return done.result or {"status": done.status}
    ctx = JobContext(store, job, task)
    if job.attempts > MAX_DELIVERIES:
        return _fail(ctx, f"the worker running this job was lost {job.attempts - 1} times; giving up")
    try:
        with Heartbeat(store, job_id, s.job_heartbeat_interval):
            result = body(ctx)
            if ctx._done is None:
                ctx.succeed(result)
        return ctx._done if ctx._done is not None else result
    except Retry:
        raise
    except (JobCancelled, SoftTimeLimitExceeded, SystemError) as exc:
        stop = raised_into_native_code(exc)
        if isinstance(stop, JobCancelled):
            log.warning("job %s was cancelled while it ran; stopped", job_id)
            return {"status": "cancelled"}
        if isinstance(stop, SoftTimeLimitExceeded):
            return _fail(ctx, f"the job exceeded its time limit ({task.soft_time_limit or '?'} s)")
        log.exception("job %s failed", job_id)
        return _fail(ctx, f"internal error: {type(exc).__name__}: {exc}")
    except MocapError as exc:
        return _fail(ctx, str(exc))
    except TRANSIENT as exc:
        if task.request.retries < worker_settings().task_max_retries:
            try:
                store.jobs.requeue(job_id, f"transient error, retrying: {exc}")
            except Exception:  # the database itself may be what is down; the retry still goes out
                log.warning("could not mark job %s for retry", job_id, exc_info=True)
            raise task.retry(exc=exc, countdown=min(60.0, 2.0 ** (task.request.retries + 1))) from None
        return _fail(ctx, f"{type(exc).__name__}: {exc}")
    except Exception as exc:
        log.exception("job %s failed", job_id)
        return _fail(ctx, f"internal error: {type(exc).__name__}: {exc}")


def raised_into_native_code(exc: BaseException) -> BaseException:
    """The exception that really stopped the job. The soft time limit (a signal) and a cancellation (an
    asynchronous exception) are raised into whatever runs; when that is a numba kernel, CPython reports
    it as ``SystemError("... returned a result with an exception set")`` with the real one as its cause
    (seen in CI: a 1 s soft limit failed as an internal error)."""
    while isinstance(exc, SystemError) and (exc.__cause__ or exc.__context__) is not None:
        exc = exc.__cause__ or exc.__context__
    return exc


def _fail(ctx: JobContext, message: str) -> Any:
    ctx.store.jobs.fail(ctx.job.id, message)
    if ctx.on_failure is not None:
        try:
            ctx.on_failure(message)
        except Exception:
            log.exception("on_failure hook of job %s", ctx.job.id)
    raise JobFailed(message)
