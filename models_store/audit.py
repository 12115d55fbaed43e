"""The audit log: who (key name, clinic) did what (action) to which model or trial, and when.

Append-only from the application's side, except that the retention sweep deletes entries older than
``Settings.audit_retention_days`` (6 years by default), so it is bounded too. Admins read it
(``GET /v1/audit``). Actions are dotted names (``trial.upload``, ``trial.delete``, ``model.promote``,
``model.promote.forced`` …); ``detail`` holds what an auditor needs to understand the action (never
patient data or key material).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from .db import as_utc, utcnow
from .schema import audit_log

SYSTEM = "system"  # the key name of actions no key asked for (the retention purge, scheduled retraining)


@dataclass(frozen=True)
class Principal:
    """Who is asking: the key's name, its clinic (None for an admin key) and whether it is an admin.

    The one caller identity of every transport (REST, gRPC) and of the store's audited actions."""

    key_name: str
    clinic: str | None
    is_admin: bool

    def owns(self, clinic: str | None) -> bool:
        """May this caller see a record owned by ``clinic``? Admins see all; a clinic only its own."""
        return self.is_admin or (self.clinic is not None and clinic == self.clinic)


SYSTEM_PRINCIPAL = Principal(SYSTEM, None, True)


@dataclass(frozen=True)
class AuditEntry:
    id: int
    created: datetime
    key_name: str
    clinic: str | None
    is_admin: bool
    action: str
    target: str
    detail: dict

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "time": self.created.isoformat(),
            "key_name": self.key_name,
            "clinic": self.clinic,
            "is_admin": self.is_admin,
            "action": self.action,
            "target": self.target,
            "detail": self.detail,
        }


class AuditLog:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def record(
        self,
        who: Principal,
        action: str,
        target: str,
        detail: dict | None = None,
        conn: Connection | None = None,
    ) -> None:
        """Append one entry; pass ``conn`` to commit it with the action itself."""
        stmt = audit_log.insert().values(
            created=utcnow(),
            key_name=who.key_name[:128],
            clinic=who.clinic,
            is_admin=bool(who.is_admin),
            action=action[:64],
            target=str(target)[:160],
            detail=detail or {},
        )
        if conn is not None:
            conn.execute(stmt)
        else:
            with self.engine.begin() as c:
                c.execute(stmt)

    def purge(self, older_than_days: float, batch: int = 5000) -> int:
        """Delete the entries older than ``older_than_days`` days (0: none); how many went. In batches,
        so the first sweep of a large log never holds SQLite's write lock for long."""
        if older_than_days <= 0:
            return 0
        cutoff = utcnow() - timedelta(days=older_than_days)
        deleted = 0
        while True:
            with self.engine.begin() as conn:
                ids = sa.select(audit_log.c.id).where(audit_log.c.created < cutoff).limit(batch)
                n = conn.execute(sa.delete(audit_log).where(audit_log.c.id.in_(ids.scalar_subquery())))
                n = n.rowcount
            deleted += n or 0
            if not n or n < batch:
                return deleted

    def list(
        self,
        *,
        action: str | None = None,
        clinic: str | None = None,
        target: str | None = None,
        before_id: int | None = None,
        limit: int = 100,
    ) -> list[AuditEntry]:
        """Newest first; page with ``before_id`` (the smallest id of the previous page)."""
        q = sa.select(audit_log).order_by(audit_log.c.id.desc()).limit(max(1, min(limit, 1000)))
        if action:
            q = q.where(audit_log.c.action.startswith(action, autoescape=True))
        if clinic:
            q = q.where(audit_log.c.clinic == clinic)
        if target:
            q = q.where(audit_log.c.target == target)
        if before_id is not None:
            q = q.where(audit_log.c.id < before_id)
        with self.engine.connect() as conn:
            rows = conn.execute(q).all()
        return [
            AuditEntry(
                r.id,
                as_utc(r.created),
                r.key_name,
                r.clinic,
                bool(r.is_admin),
                r.action,
                r.target,
                r.detail or {},
            )
            for r in rows
        ]
