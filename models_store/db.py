"""Engines, automatic migration on first use, and transactions that retry on a lost race.

One engine per (URL, process): Celery's prefork pool forks after import, and a pooled connection must
never be shared across a fork. The first engine of a URL in a process upgrades the schema to the
Alembic head; concurrent first uses are serialised by an advisory lock (PostgreSQL) or by SQLite's own
write lock (every SQLite transaction here starts with ``BEGIN IMMEDIATE``).
"""

from __future__ import annotations

import os
import random
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import TypeVar

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy.engine import Connection, Engine

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
_MIGRATION_LOCK_KEY = 0x6D6F6361  # "moca": pg_advisory_xact_lock key shared by every process
_ENGINES: dict[tuple[str, int], Engine] = {}
_ENGINES_LOCK = threading.Lock()

T = TypeVar("T")


def utcnow() -> datetime:
    return datetime.now(UTC)


def as_utc(value: datetime | None) -> datetime | None:
    """SQLite returns naive datetimes; they were written as UTC."""
    if value is None or value.tzinfo is not None:
        return value
    return value.replace(tzinfo=UTC)


def _sqlite_engine(url: sa.URL) -> Engine:
    if url.database and url.database != ":memory:":
        Path(url.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
    engine = sa.create_engine(url, connect_args={"timeout": 60, "check_same_thread": False})

    @sa.event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:
        # Take transaction control away from pysqlite so BEGIN IMMEDIATE below is what really happens.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA busy_timeout=60000")
        cur.close()

    @sa.event.listens_for(engine, "begin")
    def _on_begin(conn) -> None:
        # Writers queue on the database lock up front instead of failing on a read→write upgrade.
        conn.exec_driver_sql("BEGIN IMMEDIATE")

    return engine


def create_engine(url: str) -> Engine:
    """A new engine for ``url`` (no migration; see ``engine_for``)."""
    parsed = sa.make_url(url)
    if parsed.get_backend_name() == "sqlite":
        return _sqlite_engine(parsed)
    return sa.create_engine(parsed, pool_pre_ping=True, pool_size=5, max_overflow=5)


def alembic_config(connection: Connection | None = None) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


def head_revision() -> str:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def migrate(engine: Engine) -> None:
    """Upgrade the schema behind ``engine`` to the newest revision; a no-op when it is already there."""
    head = head_revision()
    if current_revision(engine) == head:
        return
    with engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(sa.text("SELECT pg_advisory_xact_lock(:k)"), {"k": _MIGRATION_LOCK_KEY})
        if MigrationContext.configure(conn).get_current_revision() != head:
            command.upgrade(alembic_config(conn), "head")


def engine_for(url: str) -> Engine:
    """The process's engine for ``url``, migrated to the newest schema on first use."""
    key = (url, os.getpid())
    with _ENGINES_LOCK:
        engine = _ENGINES.get(key)
        if engine is None:
            engine = create_engine(url)
            migrate(engine)
            _ENGINES[key] = engine
        return engine


def _after_fork_in_child() -> None:
    # The parent's pooled connections must never be used, nor closed, by the child (closing would end the
    # parent's sessions too): forget them without touching their sockets. A lock some parent thread held
    # at the fork would stay held forever in the child: start with a fresh one.
    global _ENGINES_LOCK
    _ENGINES_LOCK = threading.Lock()
    for key in [k for k in _ENGINES if k[1] != os.getpid()]:
        _ENGINES.pop(key).dispose(close=False)


os.register_at_fork(after_in_child=_after_fork_in_child)


def dispose_all() -> None:
    """Close this process's pooled connections (tests, and before a fork)."""
    with _ENGINES_LOCK:
        for (_url, pid), engine in list(_ENGINES.items()):
            if pid == os.getpid():
                engine.dispose()
        _ENGINES.clear()


def is_conflict(exc: BaseException) -> bool:
    """A lost race (unique key taken, serialisation failure, deadlock, SQLite busy) that a retry may win."""
    if isinstance(exc, sa.exc.IntegrityError):
        return True
    if isinstance(exc, sa.exc.OperationalError):
        text = str(exc.orig).lower()
        return any(s in text for s in ("deadlock", "could not serialize", "database is locked"))
    return False


def run_with_retry(engine: Engine, work: Callable[[Connection], T], attempts: int = 8) -> T:
    """Run ``work`` in a transaction; on a lost race roll back and try again with jittered backoff."""
    for attempt in range(attempts):
        try:
            with engine.begin() as conn:
                return work(conn)
        except sa.exc.DBAPIError as exc:
            if not is_conflict(exc) or attempt == attempts - 1:
                raise
            time.sleep(min(0.5, 0.01 * 2**attempt) * (0.5 + random.random()))
    raise AssertionError("unreachable")
