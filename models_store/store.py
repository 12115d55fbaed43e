"""``Store``: one handle on the database behind every service — models, jobs, trials, API keys, locks."""

from __future__ import annotations

import threading
from pathlib import Path

from sqlalchemy.engine import Engine

from .apikeys import ApiKeyRepository
from .artifacts import ArtifactStore
from .audit import AuditLog
from .db import engine_for
from .jobs import JobRepository
from .locks import LockRepository
from .registry import ModelRegistry
from .settings import Settings
from .trials import TrialRepository


class Store:
    """Repositories over one database. Open with ``open_store()``; cheap to create, safe across threads.

    - ``models``: ModelRegistry (register, list_versions, get, resolve, load, promote, rollback, delete)
    - ``jobs``: JobRepository (create, get, start, update_progress, succeed, fail, checkpoints)
    - ``trials``: TrialRepository (create, get, set_labelled, verify, list_verified, bytes getters)
    - ``api_keys``: ApiKeyRepository (create, verify, revoke, list)
    - ``locks``: LockRepository (acquire, release, hold)
    - ``audit``: AuditLog (record, list): who did what to models and trials
    """

    def __init__(
        self, engine: Engine, artifact_dir: Path | None = None, settings: Settings | None = None
    ) -> None:
        self.engine = engine
        self.settings = settings or Settings()
        self.artifacts = ArtifactStore(artifact_dir)
        self.models = ModelRegistry(engine, self.artifacts)
        self.jobs = JobRepository(engine)
        self.trials = TrialRepository(engine)
        self.api_keys = ApiKeyRepository(engine)
        self.locks = LockRepository(engine)
        self.audit = AuditLog(engine)

    @property
    def url(self) -> str:
        return self.engine.url.render_as_string(hide_password=True)

    def production_versions(self) -> dict[str, str | None]:
        """{motion: production version number as text, or None}: one cheap query, for pollers."""
        return {mt.name: _text(mt.aliases.get("production")) for mt in self.models.list_motions()}

    def artifact(self, motion: str, ref: int | str = "production") -> bytes:
        """The verified model bytes of a version or alias (feed them to ``mocaplabel.model_io.loads``)."""
        return self.models.load_bytes(motion, ref)[1]

    def ping(self) -> None:
        """Raise if the database does not answer (for readiness probes)."""
        import sqlalchemy as sa

        with self.engine.connect() as conn:
            conn.execute(sa.text("SELECT 1"))


def _text(value: int | None) -> str | None:
    return None if value is None else str(value)


_installed: set[tuple[str, str]] = set()
_install_lock = threading.Lock()


def open_store(
    url: str | None = None,
    *,
    settings: Settings | None = None,
    artifact_dir: str | Path | None = None,
    install_default: bool | None = None,
) -> Store:
    """The store at ``url`` (default: ``settings.database_url``), migrated to the newest schema.

    On the first open of a store in a process the shipped default models are installed when the store
    has none for their motion (``install_default`` defaults to ``settings.install_default_model``).
    """
    settings = settings or Settings()
    url = url or settings.database_url
    if url == settings.database_url:
        settings.ensure_home()
    adir = artifact_dir if artifact_dir is not None else settings.artifact_dir
    store = Store(engine_for(url), Path(adir) if adir else None, settings)
    want = settings.install_default_model if install_default is None else install_default
    if want:
        from .default import install_defaults

        key = (url, str(adir))
        with _install_lock:
            if key not in _installed:
                install_defaults(store)
                _installed.add(key)
    return store
