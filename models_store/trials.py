"""Uploaded trials: the clinic's input, the labelled C3D and QA report the worker produced, and the
clinic's verification, which makes a trial ground truth for its motion's retraining (thesis §6.3)."""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from .artifacts import sha256_hex
from .db import as_utc, run_with_retry, utcnow
from .errors import NotFoundError
from .registry import ModelRegistry, check_name
from .schema import job_checkpoints, jobs, trials

UPLOADED, LABELLED, FAILED = "uploaded", "labelled", "failed"

_META = [c for c in trials.c if c.name not in ("input_data", "labelled_c3d", "corrected_c3d")]


@dataclass(frozen=True)
class Trial:
    """A trial's record without its bytes (fetch those with ``input_bytes``/``labelled_bytes``)."""

    id: str
    motion: str
    original_name: str
    input_sha256: str
    status: str
    report: dict | None
    model_version: int | None
    job_id: str | None
    verified: bool
    corrected: bool
    verified_at: datetime | None
    created: datetime
    has_labelled: bool
    clinic: str | None = None


def _trial(row) -> Trial:
    return Trial(
        id=row.id,
        motion=row.motion,
        original_name=row.original_name,
        input_sha256=row.input_sha256,
        status=row.status,
        report=row.report,
        model_version=row.model_version,
        job_id=row.job_id,
        verified=bool(row.verified),
        corrected=bool(row.corrected),
        verified_at=as_utc(row.verified_at),
        created=as_utc(row.created),
        has_labelled=bool(row.has_labelled),
        clinic=row.clinic,
    )


def _meta_query():
    return sa.select(*_META, trials.c.labelled_c3d.is_not(None).label("has_labelled"))


class TrialRepository:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def create(
        self, motion: str, original_name: str, data: bytes, *, trial_id: str | None = None,
        clinic: str | None = None,
    ) -> Trial:
        """Store an uploaded trial of ``clinic`` (the motion type is created if new)."""
        check_name("motion", motion)
        tid = str(uuid.UUID(trial_id)) if trial_id else str(uuid.uuid4())

        def work(conn: Connection) -> None:
            ModelRegistry._ensure_motion(conn, motion)
            conn.execute(
                trials.insert().values(
                    id=tid,
                    motion=motion,
                    original_name=original_name[:255],
                    input_data=bytes(data),
                    input_sha256=sha256_hex(bytes(data)),
                    status=UPLOADED,
                    created=utcnow(),
                    clinic=clinic,
                )
            )

        run_with_retry(self.engine, work)
        return self.get(tid)

    def get(self, trial_id: str) -> Trial:
        with self.engine.connect() as conn:
            row = conn.execute(_meta_query().where(trials.c.id == str(trial_id))).first()
        if row is None:
            raise NotFoundError(f"no trial {trial_id}")
        return _trial(row)

    def _bytes(self, trial_id: str, column) -> bytes | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(column).where(trials.c.id == str(trial_id))).first()
        if row is None:
            raise NotFoundError(f"no trial {trial_id}")
        return None if row[0] is None else bytes(row[0])

    def input_bytes(self, trial_id: str) -> bytes:
        return self._bytes(trial_id, trials.c.input_data)

    def labelled_bytes(self, trial_id: str) -> bytes | None:
        """The labelled C3D, or None while the trial is not labelled yet."""
        return self._bytes(trial_id, trials.c.labelled_c3d)

    def corrected_bytes(self, trial_id: str) -> bytes | None:
        """The clinic's corrected C3D, or None when the trial has no correction."""
        return self._bytes(trial_id, trials.c.corrected_c3d)

    def ground_truth_bytes(self, trial_id: str) -> bytes | None:
        """What retraining learns from: the clinic's corrected C3D if any, else the confirmed labelled one."""
        corrected = self._bytes(trial_id, trials.c.corrected_c3d)
        return corrected if corrected is not None else self.labelled_bytes(trial_id)

    def set_labelled(
        self,
        trial_id: str,
        labelled_c3d: bytes,
        report: dict,
        model_version: int | None,
        job_id: str | None = None,
        conn: Connection | None = None,
    ) -> None:
        """Attach the worker's output; pass ``conn`` to commit it with the job's success."""
        stmt = (
            trials.update()
            .where(trials.c.id == trial_id)
            .values(
                labelled_c3d=bytes(labelled_c3d),
                report=report,
                status=LABELLED,
                model_version=model_version,
                job_id=job_id,
            )
        )
        if conn is not None:
            conn.execute(stmt)
        else:
            with self.engine.begin() as c:
                c.execute(stmt)

    def set_failed(self, trial_id: str, report: dict | None = None, job_id: str | None = None) -> None:
        with self.engine.begin() as conn:
            conn.execute(
                trials.update()
                .where(trials.c.id == trial_id)
                .values(status=FAILED, report=report, job_id=job_id)
            )

    def verify(self, trial_id: str, corrected_c3d: bytes | None = None, report: dict | None = None,
               *, expect_status: str | None = None) -> Trial:
        """The clinic confirms the labelling (or sends a corrected C3D): the trial joins its motion's
        retraining set. Refused while the trial has no labelled C3D and no correction. ``report`` (the
        report recording the corrected file) is written in the same transaction, so the file and the
        report naming it never part; with it, refused (TrialBusyError) while the trial's label job is
        queued or running (its output would overwrite both) or its status is no longer ``expect_status``
        (the report was built from what the trial was)."""
        from .errors import StoreError, TrialBusyError
        from .jobs import QUEUED, RUNNING

        def work(conn: Connection) -> None:
            row = conn.execute(
                sa.select(trials.c.id, trials.c.status, trials.c.job_id,
                          trials.c.labelled_c3d.is_not(None).label("has"))
                .where(trials.c.id == trial_id)
                .with_for_update()  # the label job's set_labelled waits for (or precedes) this check
            ).first()
            if row is None:
                raise NotFoundError(f"no trial {trial_id}")
            if not row.has and corrected_c3d is None:
                raise StoreError(
                    f"trial {trial_id} is not labelled yet: wait for its job or send corrected labels"
                )
            if report is not None:
                busy = row.job_id and conn.execute(
                    sa.select(jobs.c.status).where(jobs.c.id == row.job_id)
                ).scalar() in (QUEUED, RUNNING)
                if busy:
                    raise TrialBusyError(f"trial {trial_id} is being labelled (job {row.job_id}): verify it "
                                         "once the job has finished")
                if expect_status is not None and row.status != expect_status:
                    raise TrialBusyError(f"trial {trial_id} is now {row.status}, not {expect_status}: "
                                         "reload it and verify again")
            values = {"verified": True, "verified_at": utcnow()}
            if corrected_c3d is not None:
                values.update(corrected_c3d=bytes(corrected_c3d), corrected=True)
            if report is not None:
                values["report"] = report
            conn.execute(trials.update().where(trials.c.id == trial_id).values(**values))

        run_with_retry(self.engine, work)
        return self.get(trial_id)

    def set_corrected(self, trial_id: str, corrected_c3d: bytes | None, report: dict) -> None:
        """Store the clinic's corrections before (or after) verification: the corrected C3D retraining reads,
        and the report holding the list of corrections; None with an empty list reverts to the labelled."""
        values = {"corrected_c3d": None if corrected_c3d is None else bytes(corrected_c3d),
                  "corrected": corrected_c3d is not None, "report": report}
        with self.engine.begin() as conn:
            if conn.execute(trials.update().where(trials.c.id == trial_id).values(**values)).rowcount == 0:
                raise NotFoundError(f"no trial {trial_id}")

    def list(
        self, motion: str | None = None, *, verified: bool | None = None, limit: int = 1000
    ) -> list[Trial]:
        q = _meta_query().order_by(trials.c.created).limit(limit)
        if motion:
            q = q.where(trials.c.motion == motion)
        if verified is not None:
            q = q.where(trials.c.verified == verified)
        with self.engine.connect() as conn:
            return [_trial(r) for r in conn.execute(q)]

    def list_verified(self, motion: str) -> list[Trial]:
        """The retraining set of ``motion``, oldest first."""
        return self.list(motion, verified=True, limit=1_000_000)

    def delete(self, trial_id: str, conn: Connection | None = None) -> bool:
        """Erase a trial: its input, labelled and corrected C3D, report, and the jobs that worked on it
        (their parameters and results name it). False when there was no such trial."""

        def work(c: Connection) -> bool:
            row = c.execute(sa.select(trials.c.job_id).where(trials.c.id == trial_id)).first()
            if row is None:
                return False
            erase_trial_rows(c, [trial_id], [row.job_id] if row.job_id else [])
            return True

        if conn is not None:
            return work(conn)
        return run_with_retry(self.engine, work)

    def older_than(self, cutoff: datetime, limit: int = 500) -> list[tuple[str, str | None, str | None]]:
        """(id, clinic, job id) of up to ``limit`` trials created before ``cutoff``, oldest first."""
        with self.engine.connect() as conn:
            rows = conn.execute(
                sa.select(trials.c.id, trials.c.clinic, trials.c.job_id)
                .where(trials.c.created < cutoff)
                .order_by(trials.c.created)
                .limit(limit)
            ).all()
        return [(r.id, r.clinic, r.job_id) for r in rows]


def erase_trial_rows(conn: Connection, trial_ids: list[str], job_ids: list[str]) -> None:
    """Delete trials and their jobs (checkpoints too) inside ``conn``'s transaction."""
    if job_ids:
        conn.execute(job_checkpoints.delete().where(job_checkpoints.c.job_id.in_(job_ids)))
        conn.execute(jobs.delete().where(jobs.c.id.in_(job_ids)))
    if trial_ids:
        conn.execute(trials.delete().where(trials.c.id.in_(trial_ids)))
