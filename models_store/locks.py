"""Named leases in the database, so two processes on any nodes never run the same exclusive work
(e.g. two retrainings of one motion). A lease expires, so a holder that crashed frees it eventually."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from .db import as_utc, run_with_retry, utcnow
from .errors import LockHeldError
from .schema import locks


class LockRepository:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def acquire(self, name: str, ttl: float, holder: str | None = None) -> str | None:
        """Take the lease ``name`` for ``ttl`` seconds; returns the holder token, or None if it is held."""
        token = holder or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"

        def work(conn: Connection) -> bool:
            now = utcnow()
            row = conn.execute(sa.select(locks.c.holder, locks.c.expires).where(locks.c.name == name)).first()
            expires = now + timedelta(seconds=ttl)
            if row is None:
                conn.execute(locks.insert().values(name=name, holder=token, acquired=now, expires=expires))
                return True
            if as_utc(row.expires) > now:
                return False
            # Expired: take it over, but only if nobody else did in between.
            res = conn.execute(
                locks.update()
                .where(locks.c.name == name, locks.c.holder == row.holder)
                .values(holder=token, acquired=now, expires=expires)
            )
            return res.rowcount == 1

        return token if run_with_retry(self.engine, work) else None

    def release(self, name: str, token: str) -> None:
        with self.engine.begin() as conn:
            conn.execute(locks.delete().where(locks.c.name == name, locks.c.holder == token))

    def holder(self, name: str) -> str | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(locks.c.holder, locks.c.expires).where(locks.c.name == name)).first()
        return row.holder if row is not None and as_utc(row.expires) > utcnow() else None

    @contextmanager
    def hold(self, name: str, ttl: float) -> Iterator[str]:
        """``with store.locks.hold("retrain:gait", ttl):`` — raises LockHeldError if someone holds it."""
        token = self.acquire(name, ttl)
        if token is None:
            raise LockHeldError(
                f"{name} is held by {self.holder(name) or 'another process'}; try again later"
            )
        try:
            yield token
        finally:
            self.release(name, token)
