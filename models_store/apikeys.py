"""API keys: only the sha256 of a key is stored; the key is shown once.

A key acts for exactly one clinic (it sees and changes only that clinic's trials and jobs) or is an
admin key (models, the audit log, every clinic's records). Nothing in between: a key made without
saying which is refused, so no key gets rights by default.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.engine import Engine

from .db import as_utc, utcnow
from .errors import InvalidNameError, NotFoundError
from .schema import api_keys

PREFIX = "mcl_"
_CLINIC = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")


@dataclass(frozen=True)
class ApiKey:
    id: int
    name: str
    created: datetime
    revoked: bool
    clinic: str | None = None
    is_admin: bool = False

    @property
    def role(self) -> str:
        return "admin" if self.is_admin else f"clinic:{self.clinic}"


def check_clinic(clinic: str) -> str:
    """A clinic name: 1-64 lower-case letters, digits, '.', '_' or '-' (it is stored on every record)."""
    if not isinstance(clinic, str) or not _CLINIC.match(clinic):
        raise InvalidNameError(
            f"clinic name {clinic!r} is not allowed: use 1-64 lower-case letters, digits, '.', '_' or '-'"
        )
    return clinic


def _hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def _record(row) -> ApiKey:
    return ApiKey(row.id, row.name, as_utc(row.created), bool(row.revoked), row.clinic, bool(row.is_admin))


class ApiKeyRepository:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def create(self, name: str, *, clinic: str | None = None, admin: bool = False) -> tuple[ApiKey, str]:
        """A new key of ``clinic`` or an admin key: (its record, the plain key to give the user once; it
        cannot be recovered later)."""
        if admin == (clinic is not None):
            raise InvalidNameError(
                "an API key belongs to one clinic (--clinic CLINIC) or is an admin key (--admin)"
            )
        if clinic is not None:
            check_clinic(clinic)
        key = PREFIX + secrets.token_urlsafe(32)
        with self.engine.begin() as conn:
            kid = conn.execute(
                api_keys.insert()
                .values(
                    name=name[:128],
                    key_sha256=_hash(key),
                    created=utcnow(),
                    revoked=False,
                    clinic=clinic,
                    is_admin=bool(admin),
                )
                .returning(api_keys.c.id)
            ).scalar_one()
        return self.get(kid), key

    def get(self, key_id: int) -> ApiKey:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(api_keys).where(api_keys.c.id == key_id)).first()
        if row is None:
            raise NotFoundError(f"no API key {key_id}")
        return _record(row)

    def verify(self, key: str) -> ApiKey | None:
        """The record of a valid, unrevoked key; None otherwise (also for a key with neither a clinic
        nor the admin role, which no version of this code creates)."""
        if not key or not isinstance(key, str):
            return None
        digest = _hash(key)
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(api_keys).where(api_keys.c.key_sha256 == digest)).first()
        if row is None or row.revoked or not hmac.compare_digest(row.key_sha256, digest):
            return None
        if not row.is_admin and not row.clinic:
            return None
        return _record(row)

    def revoke(self, key_id: int) -> None:
        with self.engine.begin() as conn:
            if (
                conn.execute(api_keys.update().where(api_keys.c.id == key_id).values(revoked=True)).rowcount
                != 1
            ):
                raise NotFoundError(f"no API key {key_id}")

    def list(self) -> list[ApiKey]:
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(api_keys).order_by(api_keys.c.id)).all()
        return [_record(r) for r in rows]
