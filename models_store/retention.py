"""Retention: trials older than ``Settings.retention_days`` are erased (input, outputs, report, jobs),
each erasure audit-logged, and the database compacted so its files shrink back.

A patient recording is kept only as long as the clinic needs it; the beat runs :func:`purge` every
``retention_interval`` seconds (``workers.retention``). Batches keep each transaction short, so uploads
and labelling carry on while a large backlog is purged.
"""

from __future__ import annotations

import logging
import sqlite3
from datetime import timedelta

import sqlalchemy as sa

from .audit import SYSTEM_PRINCIPAL
from .db import run_with_retry, utcnow
from .trials import erase_trial_rows

log = logging.getLogger(__name__)

BATCH = 200


def purge(
    store, older_than_days: float, *, batch: int = BATCH, compact: bool = True, audit_days: float = 0.0
) -> dict:
    """Erase every trial created more than ``older_than_days`` days ago and the audit entries older
    than ``audit_days`` days (0: neither); {"erased", "audit_deleted", "compacted"}."""
    audit_deleted = store.audit.purge(audit_days)
    if audit_deleted:
        log.info("retention: deleted %d audit entries older than %s days", audit_deleted, audit_days)
    if older_than_days <= 0:
        return {"erased": 0, "audit_deleted": audit_deleted, "compacted": False}
    cutoff = utcnow() - timedelta(days=older_than_days)
    erased = 0
    while True:
        expired = store.trials.older_than(cutoff, limit=batch)
        if not expired:
            break

        def work(conn: sa.Connection, expired=expired) -> None:
            erase_trial_rows(conn, [t for t, _c, _j in expired], [j for _t, _c, j in expired if j])
            for tid, clinic, job in expired:
                store.audit.record(
                    SYSTEM_PRINCIPAL,
                    "trial.purge",
                    tid,
                    {"clinic": clinic, "job": job, "retention_days": older_than_days},
                    conn=conn,
                )

        run_with_retry(store.engine, work)
        erased += len(expired)
    done = compact and erased > 0 and _compact(store.engine)
    if erased:
        log.info("retention: erased %d trials older than %s days", erased, older_than_days)
    return {"erased": erased, "audit_deleted": audit_deleted, "compacted": bool(done)}


def _compact(engine: sa.Engine) -> bool:
    """Give the freed pages back: VACUUM on SQLite (the file shrinks; its WAL is checkpointed), VACUUM
    of the big tables on PostgreSQL (space reused at once instead of at the next autovacuum)."""
    try:
        if engine.dialect.name == "sqlite":
            # on the driver's own connection: the engine wraps every transaction in BEGIN IMMEDIATE, and
            # VACUUM cannot run inside one (the driver here is in autocommit mode, see models_store.db)
            raw = engine.raw_connection()
            try:
                raw.driver_connection.execute("VACUUM")
                raw.driver_connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            finally:
                raw.close()
        elif engine.dialect.name == "postgresql":
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
                for table in ("trials", "jobs", "job_checkpoints"):
                    conn.exec_driver_sql(f"VACUUM {table}")
        return True
    except (sa.exc.DBAPIError, sqlite3.Error) as exc:  # another writer held SQLite: the next sweep compacts
        log.warning("retention: compaction skipped: %s", exc)
        return False
