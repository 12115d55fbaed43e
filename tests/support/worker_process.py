"""Real ``celery worker`` processes for tests and benchmarks (no eager mode).

env = service_env(database_url=url, redis_db=5)              # unique queues per call
with WorkerProcess(env, queues="label", concurrency=1) as w:
    ...
    w.kill()        # SIGKILL the worker and its pool children (a crash, not a shutdown)
    w.start()       # a fresh worker process on the same queues
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

from workers.command import worker_argv

ROOT = Path(__file__).resolve().parents[2]
REDIS_URL = os.environ.get("MOCAPLABEL_TEST_REDIS", "redis://127.0.0.1:6379")


def redis_available(url: str = REDIS_URL) -> bool:
    try:
        import redis

        return bool(redis.Redis.from_url(url, socket_connect_timeout=2).ping())
    except Exception:
        return False


def service_env(database_url: str, *, redis_db: int = 5, run_id: str | None = None, **extra: object) -> dict:
    """Environment for workers and producers: the given store, Redis db ``redis_db``, queues unique to
    this run, short redelivery times (so a SIGKILL test finishes in seconds), no shipped default install."""
    run_id = run_id or uuid.uuid4().hex[:10]
    broker = f"{REDIS_URL}/{redis_db}"
    env = {
        "MOCAPLABEL_DATABASE_URL": database_url,
        "MOCAPLABEL_BROKER_URL": broker,
        "MOCAPLABEL_RESULT_BACKEND": broker,
        "MOCAPLABEL_LABEL_QUEUE": f"label-{run_id}",
        "MOCAPLABEL_TRAIN_QUEUE": f"train-{run_id}",
        "MOCAPLABEL_VISIBILITY_TIMEOUT": "20",
        "MOCAPLABEL_BROKER_RESTORE_INTERVAL": "1",
        "MOCAPLABEL_JOB_HEARTBEAT_INTERVAL": "1",
        "MOCAPLABEL_JOB_STALE_AFTER": "8",  # < visibility timeout: a redelivered job's worker is known dead
        "MOCAPLABEL_RECOVER_INTERVAL": "3",
        "MOCAPLABEL_JOB_QUEUED_RESEND_AFTER": "8",
        "MOCAPLABEL_INSTALL_DEFAULT_MODEL": "false",
    }
    env.update({f"MOCAPLABEL_{k.upper()}": str(v) for k, v in extra.items()})
    return env


def settings_from_env(env: dict):
    """Settings for the producer side, read from ``env`` as the workers will."""
    from models_store.settings import Settings

    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        return Settings()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class WorkerProcess:
    """One ``celery -A workers.app:app worker`` in its own process group."""

    def __init__(
        self,
        env: dict,
        queues: str,
        concurrency: int = 1,
        name: str | None = None,
        log_dir: Path | None = None,
        beat: bool = False,
    ) -> None:
        self.beat = beat  # also run the beat inside this worker (-B), as the embedded `mocaplabel serve` does
        self.env = {
            **os.environ,
            **env,
            "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        }
        self.queues = ",".join(env.get(f"MOCAPLABEL_{q.upper()}_QUEUE", q) for q in queues.split(","))
        self.concurrency = concurrency
        self.name = name or f"w{uuid.uuid4().hex[:6]}"
        self.log_dir = Path(log_dir or os.environ.get("TMPDIR", "/tmp"))
        self.proc: subprocess.Popen | None = None
        self.log_path = self.log_dir / f"mocaplabel-worker-{self.name}.log"
        self._starts = 0

    def start(self, timeout: float = 60.0) -> WorkerProcess:
        self._starts += 1
        log = self.log_path.open("ab")
        self._log_offset = self.log_path.stat().st_size
        self.proc = subprocess.Popen(
            worker_argv(
                self.queues.split(","),
                concurrency=self.concurrency,
                pool="prefork",
                hostname=f"{self.name}-{self._starts}@%h",
                loglevel="INFO",  # start() waits for the " ready." line of INFO
                standalone=True,
                beat_schedule=self.log_dir / f"beat-{self.name}" if self.beat else None,
            ),
            cwd=ROOT,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"celery worker exited with {self.proc.returncode}:\n{self.log_tail()}")
            if b" ready." in self.log_path.read_bytes()[self._log_offset :]:
                return self
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"celery worker not ready after {timeout}s:\n{self.log_tail()}")

    def log_tail(self, n: int = 60) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def kill(self) -> None:
        """SIGKILL the whole process group: the main worker and every pool process, as in a crash."""
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)

    def pool_pids(self) -> list[int]:
        if self.proc is None:
            return []
        out = subprocess.run(["pgrep", "-P", str(self.proc.pid)], capture_output=True, text=True).stdout
        return [int(p) for p in out.split()]

    def stop(self, timeout: float = 20.0) -> None:
        """Warm shutdown (SIGTERM), then SIGKILL if it does not exit in time."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.terminate()  # the main process only: it stops its pool itself
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=timeout)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # stragglers of the group, if any
        if self.proc.poll() is None:
            self.proc.wait(timeout=10)

    def __enter__(self) -> WorkerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ServiceStack:
    """A fresh PostgreSQL schema, unique Redis queues, and the producer side (store + Celery app) on them.

    ``with ServiceStack() as stack:`` → ``stack.env`` (for WorkerProcess), ``stack.store``, ``stack.app``.
    """

    def __init__(self, redis_db: int = 5, **extra: object) -> None:
        self.redis_db = redis_db
        self.extra = extra

    def __enter__(self) -> ServiceStack:
        from models_store import open_store
        from tests.support.store_schema import postgres_schema
        from workers.app import create_app

        self._schema = postgres_schema(prefix="w")
        url = self._schema.__enter__()
        self.env = service_env(url, redis_db=self.redis_db, **self.extra)
        self.settings = settings_from_env(self.env)
        self.store = open_store(url, settings=self.settings, install_default=False)
        self.app = create_app(self.settings)
        return self

    def wait(
        self,
        job_id: str,
        timeout: float = 120.0,
        until: tuple[str, ...] = ("succeeded", "failed"),
        poll: float = 0.2,
    ):
        """The job once its status is in ``until``; AssertionError after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = self.store.jobs.get(job_id)
            if job.status in until:
                return job
            time.sleep(poll)
        raise AssertionError(f"job {job_id} still {self.store.jobs.get(job_id).status} after {timeout}s")

    def __exit__(self, *exc: object) -> None:
        self.app.close()
        self._schema.__exit__(*exc)
