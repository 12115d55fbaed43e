"""Job records: the database, not the broker, is where a job's state lives.

A job is created ``queued`` before its message is sent, so a client can poll it at once. Every
transition is a conditional UPDATE, which makes redelivery harmless: a worker that picks up a job that
already finished gets ``None`` from ``start`` and acknowledges without working, and ``succeed``/``fail``
write only the first outcome. ``attempts`` counts deliveries (a worker killed mid-job makes it 2).
"""

from __future__ import annotations

import json
import uuid
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from .db import as_utc, run_with_retry, utcnow
from .errors import JobBusyError, JobCheckpointError, NotFoundError
from .schema import job_checkpoints, jobs

QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED = "queued", "running", "succeeded", "failed", "cancelled"
STATUSES = (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED)
FINAL = (SUCCEEDED, FAILED, CANCELLED)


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
    heartbeat: datetime | None = None
    clinic: str | None = None  # the owner; None: an admin's or the system's job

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
        heartbeat=as_utc(row.heartbeat),
        clinic=row.clinic,
    )


class JobRepository:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def create(
        self,
        kind: str,
        params: dict | None = None,
        *,
        motion: str | None = None,
        job_id: str | None = None,
        clinic: str | None = None,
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
                        created=(now := utcnow()),
                        heartbeat=now,
                        attempts=0,
                        clinic=clinic,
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

    def start(self, job_id: str, worker: str | None = None, stale_after: float | None = None) -> Job | None:
        """Mark the job running and count the delivery; ``None`` when it already finished (do no work).

        With ``stale_after``, a job already running is taken over only when it has been silent that long
        (its worker died); otherwise JobBusyError: a live worker has it, and a duplicate message must not
        run it alongside."""

        def work(conn: Connection) -> bool:
            now = utcnow()
            claimable = jobs.c.status == QUEUED
            if stale_after is None:
                claimable = jobs.c.status.in_((QUEUED, RUNNING))
            else:
                last = sa.func.coalesce(jobs.c.heartbeat, jobs.c.started, jobs.c.created)
                cutoff = now - timedelta(seconds=stale_after)
                claimable = sa.or_(claimable, sa.and_(jobs.c.status == RUNNING, last < cutoff))
            res = conn.execute(
                jobs.update()
                .where(jobs.c.id == job_id, claimable)
                .values(
                    status=RUNNING,
                    attempts=jobs.c.attempts + 1,
                    started=sa.func.coalesce(jobs.c.started, now),
                    message="running",
                    worker=worker,
                    heartbeat=now,
                )
            )
            return res.rowcount == 1

        if run_with_retry(self.engine, work):
            return self.get(job_id)
        job = self.get(job_id)  # NotFoundError for an unknown id
        if job.status == RUNNING:
            raise JobBusyError(f"job {job_id} is running on {job.worker or 'another worker'}")
        return None

    def update_progress(self, job_id: str, progress: float, message: str | None = None) -> None:
        values: dict[str, Any] = {"progress": max(0.0, min(1.0, float(progress))), "heartbeat": utcnow()}
        if message is not None:
            values["message"] = message[:2000]
        with self.engine.begin() as conn:
            conn.execute(jobs.update().where(jobs.c.id == job_id, jobs.c.status == RUNNING).values(**values))

    def touch(self, job_id: str) -> None:
        """A sign of life from the worker running the job (a heartbeat thread calls this)."""
        with self.engine.begin() as conn:
            conn.execute(
                jobs.update().where(jobs.c.id == job_id, jobs.c.status == RUNNING).values(heartbeat=utcnow())
            )

    def claim_stale(
        self, older_than: float, limit: int = 100, queued_older_than: float | None = None
    ) -> list[Job]:
        """Unfinished jobs with no sign of life: running ones silent for ``older_than`` seconds (their
        worker died), queued ones for ``queued_older_than`` (default the same; their message may be lost).
        Each is claimed: put back to ``queued`` (so the next worker takes it at once) with a fresh
        heartbeat (so only one sweeper sends it again per period). The caller sends their messages."""
        now = utcnow()
        queued_after = older_than if queued_older_than is None else queued_older_than
        last = sa.func.coalesce(jobs.c.heartbeat, jobs.c.started, jobs.c.created)
        silent = sa.or_(
            sa.and_(jobs.c.status == RUNNING, last < now - timedelta(seconds=older_than)),
            sa.and_(jobs.c.status == QUEUED, last < now - timedelta(seconds=queued_after)),
        )
        with self.engine.connect() as conn:
            ids = conn.execute(sa.select(jobs.c.id).where(silent).limit(limit)).scalars().all()
        claimed = []
        for jid in ids:
            with self.engine.begin() as conn:
                res = conn.execute(
                    jobs.update()
                    .where(jobs.c.id == jid, silent)
                    .values(status=QUEUED, heartbeat=utcnow(), message="sent again: no sign of life")
                )
            if res.rowcount == 1:
                claimed.append(self.get(jid))
        return claimed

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

    def cancel(self, job_id: str, by: str = "") -> bool:
        """Mark a queued or running job ``cancelled`` (a worker running it stops at its next heartbeat and
        nothing it would have written is kept); False when it had already finished."""
        note = f"cancelled by {by}" if by else "cancelled"
        return self._finish(job_id, CANCELLED, None, error=note, message="cancelled")

    def is_cancelled(self, job_id: str) -> bool:
        with self.engine.connect() as conn:
            status = conn.execute(sa.select(jobs.c.status).where(jobs.c.id == job_id)).scalar()
        return status == CANCELLED

    def requeue(self, job_id: str, message: str = "queued for retry") -> None:
        with self.engine.begin() as conn:
            conn.execute(
                jobs.update()
                .where(jobs.c.id == job_id, jobs.c.status == RUNNING)
                .values(status=QUEUED, message=message, heartbeat=utcnow())
            )

    # -- checkpoints of resumable jobs ------------------------------------------------------------
    def save_checkpoint(self, job_id: str, step: int, state: Any) -> None:
        """Store ``state`` (JSON: never a pickle, which would run code when loaded) as the job's
        progress after ``step``; never moves backwards."""
        blob = json.dumps(state, sort_keys=True, allow_nan=False).encode()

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
        try:
            return row.step, json.loads(bytes(row.state))
        except (UnicodeDecodeError, ValueError) as exc:
            raise JobCheckpointError(f"checkpoint of job {job_id} is not valid JSON: {exc}") from None
