"""API keys: random tokens shown once, stored only as their sha256 in ``api_keys``.

A key has 256 bits of entropy, so a plain sha256 is enough (no slow hash is needed to resist guessing);
comparing hashes through an indexed lookup keeps the check constant-time with respect to the secret.
"""

from __future__ import annotations

import hashlib
import secrets
from datetime import UTC, datetime

import sqlalchemy as sa

from models_store.schema import api_keys

PREFIX = "mlk_"


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def create_key(engine: sa.Engine, name: str) -> str:
    """Insert a new key named ``name``; return the key itself (the only time it exists in clear)."""
    key = PREFIX + secrets.token_urlsafe(32)
    with engine.begin() as conn:
        conn.execute(api_keys.insert().values(name=name, key_sha256=hash_key(key),
                                              created=datetime.now(UTC), revoked=False))
    return key


def check_key(engine: sa.Engine, key: str) -> str | None:
    """Name of the key if it exists and is not revoked, else None."""
    with engine.connect() as conn:
        row = conn.execute(
            sa.select(api_keys.c.name).where(api_keys.c.key_sha256 == hash_key(key),
                                             api_keys.c.revoked.is_(False))
        ).first()
    return row.name if row else None


def list_keys(engine: sa.Engine) -> list[dict]:
    with engine.connect() as conn:
        rows = conn.execute(sa.select(api_keys.c.id, api_keys.c.name, api_keys.c.created,
                                      api_keys.c.revoked).order_by(api_keys.c.id)).all()
    return [dict(r._mapping) for r in rows]


def revoke_key(engine: sa.Engine, name: str) -> int:
    """Revoke every key named ``name``; return how many."""
    with engine.begin() as conn:
        res = conn.execute(api_keys.update().where(api_keys.c.name == name, api_keys.c.revoked.is_(False))
                           .values(revoked=True))
    return res.rowcount
