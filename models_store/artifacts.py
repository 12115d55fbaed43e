"""Model artifact bytes: content-addressed by sha256, kept in the database or in a shared directory.

In the database (the default) the bytes commit in the same transaction as the version that names them,
so there is nothing to half-write. In a shared directory (``artifact_dir``, e.g. an NFS mount every node
sees) a file is written to a temporary name in the same folder, fsynced and renamed into place, and only
then does the version row commit: a crash leaves at most an unreferenced file, never a version without
its bytes. Either way the bytes are checked against the recorded sha256 before anyone loads them.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from mocaplabel.atomic import write_bytes_atomically

from .db import utcnow
from .errors import ArtifactCorruptError
from .schema import artifacts


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _relpath(sha: str) -> str:
    return f"{sha[:2]}/{sha}.model"


class ArtifactStore:
    """Puts and gets artifact bytes; ``directory`` None keeps them in the ``artifacts`` table."""

    def __init__(self, directory: Path | None = None) -> None:
        self.directory = Path(directory).expanduser() if directory else None

    def prepare(self, data: bytes) -> str:
        """Write the bytes where they will live, before the transaction that references them. Returns sha."""
        sha = sha256_hex(data)
        if self.directory is not None:
            path = self.directory / _relpath(sha)
            if not (path.exists() and path.stat().st_size == len(data)):
                write_bytes_atomically(path, data)
        return sha

    def put(self, conn: Connection, data: bytes, sha: str) -> None:
        """Record the artifact row (inside the caller's transaction); a no-op when it exists already."""
        if conn.execute(sa.select(artifacts.c.sha256).where(artifacts.c.sha256 == sha)).first():
            return
        in_db = self.directory is None
        conn.execute(
            artifacts.insert().values(
                sha256=sha,
                size=len(data),
                data=data if in_db else None,
                location=None if in_db else _relpath(sha),
                created=utcnow(),
            )
        )

    def get(self, conn: Connection, sha: str) -> bytes:
        """The verified bytes of an artifact; ArtifactCorruptError when they are missing or altered."""
        row = conn.execute(
            sa.select(artifacts.c.data, artifacts.c.location, artifacts.c.size).where(
                artifacts.c.sha256 == sha
            )
        ).first()
        if row is None:
            raise ArtifactCorruptError(f"artifact {sha[:12]} is missing from the store")
        data = row.data
        if data is None:
            data = self._read_file(row.location, sha)
        data = bytes(data)
        actual = sha256_hex(data)
        if actual != sha or len(data) != row.size:
            raise ArtifactCorruptError(
                f"artifact {sha[:12]} is corrupted (sha256 {actual[:12]}, {len(data)} bytes; expected "
                f"{row.size} bytes): refusing to load it; re-register the model from its source"
            )
        return data

    def _read_file(self, location: str, sha: str) -> bytes:
        if self.directory is None:
            raise ArtifactCorruptError(
                f"artifact {sha[:12]} lives in a shared directory but no artifact_dir is configured "
                "(set MOCAPLABEL_ARTIFACT_DIR to the folder every node mounts)"
            )
        path = self.directory / location
        try:
            return path.read_bytes()
        except OSError as exc:
            raise ArtifactCorruptError(f"artifact {sha[:12]} cannot be read from {path}: {exc}") from None

    def delete(self, conn: Connection, sha: str) -> Path | None:
        """Delete the artifact row; returns the file to remove once the transaction has committed
        (removing it first could lose bytes a rolled-back delete still references)."""
        row = conn.execute(sa.select(artifacts.c.location).where(artifacts.c.sha256 == sha)).first()
        conn.execute(artifacts.delete().where(artifacts.c.sha256 == sha))
        if row is not None and row.location and self.directory is not None:
            return self.directory / row.location
        return None
