"""API keys for the write endpoints: only the sha256 of a key is stored; the key is shown once."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.engine import Engine

from .db import as_utc, utcnow
from .errors import NotFoundError
from .schema import api_keys

PREFIX = "mcl_"


@dataclass(frozen=True)
class ApiKey:
    id: int
    name: str
    created: datetime
    revoked: bool


def _hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


class ApiKeyRepository:
    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def create(self, name: str) -> tuple[ApiKey, str]:
        """A new key: (its record, the plain key to give the user once; it cannot be recovered later)."""
        key = PREFIX + secrets.token_urlsafe(32)
        with self.engine.begin() as conn:
            kid = conn.execute(
                api_keys.insert()
                .values(name=name[:128], key_sha256=_hash(key), created=utcnow(), revoked=False)
                .returning(api_keys.c.id)
            ).scalar_one()
        return self.get(kid), key

    def get(self, key_id: int) -> ApiKey:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(api_keys).where(api_keys.c.id == key_id)).first()
        if row is None:
            raise NotFoundError(f"no API key {key_id}")
        return ApiKey(row.id, row.name, as_utc(row.created), bool(row.revoked))

    def verify(self, key: str) -> ApiKey | None:
        """The record of a valid, unrevoked key; None otherwise."""
        if not key:
            return None
        digest = _hash(key)
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(api_keys).where(api_keys.c.key_sha256 == digest)).first()
        if row is None or row.revoked or not hmac.compare_digest(row.key_sha256, digest):
            return None
        return ApiKey(row.id, row.name, as_utc(row.created), False)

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
        return [ApiKey(r.id, r.name, as_utc(r.created), bool(r.revoked)) for r in rows]
