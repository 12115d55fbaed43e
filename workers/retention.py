"""The retention sweeps the beat runs.

- ``purge_trials`` (every ``retention_interval`` seconds when ``retention_days`` or
  ``audit_retention_days`` is set): erase trials older than the retention period with their jobs,
  audit-logged, and audit entries older than their own period (``models_store.retention``).
- ``compact_broker`` (every ``broker_compact_interval`` seconds, embedded SQL broker only): kombu's
  SQLAlchemy transport marks a delivered message invisible and keeps its row for ever, so without this the
  ``serve`` broker grows by every message ever sent (the job sweep alone sends one every 10 s).
"""

from __future__ import annotations

import logging
from datetime import datetime, timedelta

import sqlalchemy as sa

from models_store import retention

from .app import app
from .jobs import get_store, worker_settings

log = logging.getLogger(__name__)

DELIVERED_KEPT = timedelta(hours=1)  # a delivered message stays this long (for a look after an incident)


@app.task(name="mocaplabel.purge_trials", ignore_result=True)
def purge_trials(older_than_days: float | None = None) -> dict:
    s = worker_settings()
    days = s.retention_days if older_than_days is None else older_than_days
    return retention.purge(get_store(), days, audit_days=s.audit_retention_days)


def compact_sql_broker(url: str, kept: timedelta = DELIVERED_KEPT) -> dict:
    """Delete the delivered (invisible) messages older than ``kept`` from kombu's SQLAlchemy broker at
    ``url`` (``sqla+...``), then VACUUM a SQLite broker so its file shrinks; {"deleted", "vacuumed"}.

    Safe because that transport has no acknowledgements: a message turns invisible when a worker takes
    it and is never given back, so an invisible row is never read again (lost jobs are recovered by the
    job sweep from the job table, not from the broker)."""
    if not url.startswith("sqla+"):
        return {"deleted": 0, "vacuumed": False}
    engine = sa.create_engine(url.removeprefix("sqla+"))
    try:
        if not sa.inspect(engine).has_table("kombu_message"):
            return {"deleted": 0, "vacuumed": False}
        message = sa.Table("kombu_message", sa.MetaData(), autoload_with=engine)
        # kombu stamps a message when it is delivered (onupdate), in the host's local naive time; a
        # message never taken has no stamp and is never deleted here
        cutoff = datetime.now() - kept
        with engine.begin() as conn:
            deleted = conn.execute(
                sa.delete(message).where(message.c.visible.is_(False), message.c.timestamp < cutoff)
            ).rowcount
        vacuumed = False
        if deleted and engine.dialect.name == "sqlite":
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
                conn.exec_driver_sql("VACUUM")
            vacuumed = True
        return {"deleted": int(deleted or 0), "vacuumed": vacuumed}
    finally:
        engine.dispose()


@app.task(name="mocaplabel.compact_broker", ignore_result=True)
def compact_broker() -> dict:
    try:
        done = compact_sql_broker(worker_settings().broker_url)
    except sa.exc.DBAPIError as exc:  # the broker was busy (SQLite lock): the next sweep compacts
        log.warning("broker compaction skipped: %s", exc)
        return {"deleted": 0, "vacuumed": False}
    if done["deleted"]:
        log.info("broker: deleted %d delivered messages", done["deleted"])
    return done
