"""The model store: versioned labelling models per motion type, and the service's records (jobs, trials,
API keys) in one SQL database (SQLite embedded, PostgreSQL in production), migrated by Alembic.

    store = open_store()                      # MOCAPLABEL_DATABASE_URL or the embedded SQLite
    mv = store.models.register("gait", model_io.dumps(model), marker_model="helen-hayes-15")
    store.models.promote("gait", mv.version)
    mv, model = store.models.load("gait")     # production; bytes checked against their sha256
"""

from .apikeys import ApiKey, ApiKeyRepository
from .artifacts import ArtifactStore, sha256_hex
from .db import engine_for, migrate
from .default import install_default, install_defaults
from .errors import (
    AliasNotSetError,
    ArtifactCorruptError,
    InvalidNameError,
    JobBusyError,
    LockHeldError,
    NotFoundError,
    RollbackError,
    StoreError,
    VersionInUseError,
)
from .jobs import FAILED, QUEUED, RUNNING, STATUSES, SUCCEEDED, Job, JobRepository
from .locks import LockRepository
from .registry import (
    CANDIDATE,
    PRODUCTION,
    AliasEvent,
    ModelRegistry,
    ModelVersion,
    MotionType,
    current_code_version,
    file_hashes,
)
from .settings import Settings, get_settings
from .store import Store, open_store
from .trials import Trial, TrialRepository

__all__ = [
    "CANDIDATE",
    "FAILED",
    "PRODUCTION",
    "QUEUED",
    "RUNNING",
    "STATUSES",
    "SUCCEEDED",
    "AliasEvent",
    "AliasNotSetError",
    "ApiKey",
    "ApiKeyRepository",
    "ArtifactCorruptError",
    "ArtifactStore",
    "InvalidNameError",
    "Job",
    "JobBusyError",
    "JobRepository",
    "LockHeldError",
    "LockRepository",
    "ModelRegistry",
    "ModelVersion",
    "MotionType",
    "NotFoundError",
    "RollbackError",
    "Settings",
    "Store",
    "StoreError",
    "Trial",
    "TrialRepository",
    "VersionInUseError",
    "current_code_version",
    "engine_for",
    "file_hashes",
    "get_settings",
    "install_default",
    "install_defaults",
    "migrate",
    "open_store",
    "sha256_hex",
]
