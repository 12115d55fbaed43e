"""Job records: the database, not the broker, is where a job's state lives.

A job is created ``queued`` before its message is sent, so a client can poll it at once. Every
transition is a conditional UPDATE, which makes redelivery harmless: a worker that picks up a job that
already finished gets ``None`` from ``start`` and acknowledges without working, and ``succeed``/``fail``
write only the first outcome. ``attempts`` counts deliveries (a worker killed mid-job makes it 2).
"""

from __future__ import annotations

import pickle
import uuid
from dataclasses import asdict, dataclass
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from .db import as_utc, run_with_retry, utcnow
from .errors import NotFoundError
from .schema import job_checkpoints, jobs

QUEUED, RUNNING, SUCCEEDED, FAILED = "queued", "running", "succeeded", "failed"
STATUSES = (QUEUED, RUNNING, SUCCEEDED, FAILED)
FINAL = (SUCCEEDED, FAILED)


@dataclass(frozen=True)
class Job:
    id: str
    kind: str
    status: str
    progress: float
    message: str
    motion: str | None
    params: dict
    result: dict | None
    error: str | None
    created: datetime
    started: datetime | None
    finished: datetime | None
    attempts: int
    worker: str | None = None

    @property
    def done(self) -> bool:
        return self.status in FINAL

    def to_dict(self) -> dict:
        doc = asdict(self)
        for k in ("created", "started", "finished"):
            doc[k] = doc[k].isoformat() if doc[k] else None
        return doc


def _job(row) -> Job:
    return Job(
        id=row.id,
        kind=row.kind,
        status=row.status,
        progress=float(row.progress),
        message=row.message or "",
        motion=row.motion,
        params=row.params or {},
        result=row.result,
        error=row.error,
        created=as_utc(row.created),
        started=as_utc(row.started),
        finished=as_utc(row.finished),
        attempts=row.attempts,
        worker=row.worker,
    )


class JobRepository:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def create(
        self, kind: str, params: dict | None = None, *, motion: str | None = None, job_id: str | None = None
    ) -> Job:
        """A new ``queued`` job; ``job_id`` lets a caller choose the id (a repeat returns the job)."""
        jid = str(uuid.UUID(job_id)) if job_id else str(uuid.uuid4())

        def work(conn: Connection) -> None:
            if conn.execute(sa.select(jobs.c.id).where(jobs.c.id == jid)).first() is None:
                conn.execute(
                    jobs.insert().values(
                        id=jid,
                        kind=kind,
                        status=QUEUED,
                        progress=0.0,
                        message="queued",
                        motion=motion,
                        params=params or {},
                        created=utcnow(),
                        attempts=0,
                    )
                )

        run_with_retry(self.engine, work)
        return self.get(jid)

    def get(self, job_id: str) -> Job:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(jobs).where(jobs.c.id == str(job_id))).first()
        if row is None:
            raise NotFoundError(f"no job {job_id}")
        return _job(row)

    def find(self, job_id: str) -> Job | None:
        try:
            return self.get(job_id)
        except NotFoundError:
            return None

    def list(self, *, kind: str | None = None, status: str | None = None, limit: int = 100) -> list[Job]:
        q = sa.select(jobs).order_by(jobs.c.created.desc()).limit(limit)
        if kind:
            q = q.where(jobs.c.kind == kind)
        if status:
            q = q.where(jobs.c.status == status)
        with self.engine.connect() as conn:
            return [_job(r) for r in conn.execute(q)]

    def start(self, job_id: str, worker: str | None = None) -> Job | None:
        """Mark the job running and count the delivery; ``None`` when it already finished (do no work)."""

        def work(conn: Connection) -> bool:
            now = utcnow()
            res = conn.execute(
                jobs.update()
                .where(jobs.c.id == job_id, jobs.c.status.in_((QUEUED, RUNNING)))
                .values(
                    status=RUNNING,
                    attempts=jobs.c.attempts + 1,
                    started=sa.func.coalesce(jobs.c.started, now),
                    message="running",
                    worker=worker,
                )
            )
            return res.rowcount == 1

        if run_with_retry(self.engine, work):
            return self.get(job_id)
        self.get(job_id)  # NotFoundError for an unknown id
        return None

    def update_progress(self, job_id: str, progress: float, message: str | None = None) -> None:
        values: dict[str, Any] = {"progress": max(0.0, min(1.0, float(progress)))}
        if message is not None:
            values["message"] = message[:2000]
        with self.engine.begin() as conn:
            conn.execute(jobs.update().where(jobs.c.id == job_id, jobs.c.status == RUNNING).values(**values))

    def succeed(self, job_id: str, result: dict | None = None, conn: Connection | None = None) -> bool:
        """Record success once; False when the job had already finished. Pass ``conn`` to commit the
        outcome in the same transaction as the job's own writes (a labelled trial, a version)."""
        return self._finish(job_id, SUCCEEDED, conn, result=result or {}, progress=1.0, message="done")

    def fail(self, job_id: str, error: str, conn: Connection | None = None) -> bool:
        """Record failure once; False when the job had already finished."""
        return self._finish(job_id, FAILED, conn, error=str(error)[:10000], message="failed")

    def _finish(self, job_id: str, status: str, conn: Connection | None, **values: Any) -> bool:
        def work(c: Connection) -> bool:
            res = c.execute(
                jobs.update()
                .where(jobs.c.id == job_id, jobs.c.status.in_((QUEUED, RUNNING)))
                .values(status=status, finished=utcnow(), **values)
            )
            return res.rowcount == 1

        if conn is not None:
            return work(conn)
        return run_with_retry(self.engine, work)

    def requeue(self, job_id: str, message: str = "queued for retry") -> None:
        with self.engine.begin() as conn:
            conn.execute(
                jobs.update()
                .where(jobs.c.id == job_id, jobs.c.status == RUNNING)
                .values(status=QUEUED, message=message)
            )

    # -- checkpoints of resumable jobs ------------------------------------------------------------
    def save_checkpoint(self, job_id: str, step: int, state: Any) -> None:
        """Store ``state`` (pickled) as the job's progress after ``step``; never moves backwards."""
        blob = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

        def work(conn: Connection) -> None:
            cur = conn.execute(
                sa.select(job_checkpoints.c.step).where(job_checkpoints.c.job_id == job_id)
            ).scalar()
            now = utcnow()
            if cur is None:
                conn.execute(
                    job_checkpoints.insert().values(job_id=job_id, step=step, state=blob, updated=now)
                )
            elif step >= cur:
                conn.execute(
                    job_checkpoints.update()
                    .where(job_checkpoints.c.job_id == job_id)
                    .values(step=step, state=blob, updated=now)
                )

        run_with_retry(self.engine, work)

    def load_checkpoint(self, job_id: str) -> tuple[int, Any] | None:
        """(step, state) of the last saved checkpoint, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(job_checkpoints.c.step, job_checkpoints.c.state).where(
                    job_checkpoints.c.job_id == job_id
                )
            ).first()
        if row is None:
            return None
        return row.step, pickle.loads(bytes(row.state))
