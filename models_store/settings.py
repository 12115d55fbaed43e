"""Service settings, read from the environment (prefix ``MOCAPLABEL_``) or a ``.env`` file.

The defaults run the whole product on one machine with nothing installed: SQLite for the store and
kombu's SQLAlchemy transport (also SQLite) as the Celery broker. Production sets ``MOCAPLABEL_DATABASE_URL``
to PostgreSQL and ``MOCAPLABEL_BROKER_URL`` to Redis. Other layers (REST, gRPC) add their own fields here.
"""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import AliasChoices, Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

ROOT = Path(__file__).resolve().parents[1]


def default_home() -> Path:
    """Where the embedded databases live: ``$XDG_DATA_HOME/mocaplabel`` or ``~/.local/share/mocaplabel``."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "mocaplabel"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MOCAPLABEL_", env_file=".env", extra="ignore")

    # -- store ------------------------------------------------------------------------------------
    home: Path = Field(default_factory=default_home, description="folder of the embedded SQLite files")
    database_url: str = Field("", description="SQLAlchemy URL of the store; default SQLite under `home`")
    artifact_dir: Path | None = Field(
        None, description="shared folder for model artifacts (every node must see it); None: in the database"
    )
    data_dir: Path = Field(
        ROOT.parent / "shared" / "data",
        # MOCAPLABEL_DATA is the path setting the tests and benchmarks read: one folder, one setting
        validation_alias=AliasChoices("data_dir", "MOCAPLABEL_DATA_DIR", "MOCAPLABEL_DATA"),
        description="folder of the reference trials (MOCAPLABEL_DATA_DIR or MOCAPLABEL_DATA)",
    )
    install_default_model: bool = Field(True, description="install the shipped gait model into a fresh store")

    # -- job queue --------------------------------------------------------------------------------
    broker_url: str = Field("", description="Celery broker; default kombu's SQLAlchemy transport on SQLite")
    result_backend: str = Field("", description="Celery result backend; default derived from the broker")
    label_queue: str = "label"
    train_queue: str = "train"
    label_soft_time_limit: float = 300.0
    label_time_limit: float = 360.0
    train_soft_time_limit: float = 6 * 3600.0
    train_time_limit: float = 6 * 3600.0 + 600.0
    visibility_timeout: float = Field(
        0.0,
        description="seconds before an unacknowledged message is redelivered; 0: label_time_limit + 1 min. "
        "Only label-queue messages stay unacknowledged while they run: training-queue tasks are "
        "acknowledged on receipt and recovered by the job sweep, so no message waits out a 6 h limit",
    )
    broker_restore_interval: float = Field(10.0, description="seconds between sweeps for lost messages")
    task_max_retries: int = 3
    job_heartbeat_interval: float = Field(10.0, description="seconds between a running job's heartbeats")
    job_stale_after: float = Field(
        40.0,
        description="a running job silent this long lost its worker: it is sent again (with "
        "recover_interval, a job orphaned by a dead worker runs again within 60 s)",
    )
    job_queued_resend_after: float = Field(
        50.0,
        description="a queued job waiting this long may have lost its message (the broker was down when it "
        "was sent, or a dead worker had prefetched it): it is sent again (a duplicate is dropped by the "
        "worker that gets it second)",
    )
    recover_interval: float = Field(10.0, description="seconds between sweeps for lost jobs (beat)")

    # -- scheduled retraining ---------------------------------------------------------------------
    retrain_motions: list[str] = Field(default_factory=lambda: ["gait"])
    retrain_interval: float = Field(24 * 3600.0, description="seconds between two retrainings of a motion")
    retrain_min_trials: int = Field(4, description="verified trials needed before a retraining runs")
    retrain_holdout: float = Field(0.25, description="fraction of verified trials held out for evaluation")
    retrain_config: str = Field("default", description="preset of scheduled retraining: default | fast")

    # -- evaluation gate (models_store.gate) -----------------------------------------------------
    gate_validation: dict[str, list[str]] = Field(
        default_factory=lambda: {"gait": ["gait-walknorm/walkNorm_NP1013a06.c3d"]},
        description="per motion, the held validation trials (relative to data_dir) every promotion to "
        "production is evaluated on; keep them out of every training set (a candidate trained on one is "
        "refused). The gait default is a subject held out of the shipped model",
    )
    gate_frames: int = Field(60, gt=0, le=5000, description="validation frames evaluated per promotion")
    gate_step: int = Field(4, gt=0, description="every gate_step-th frame of the validation trials")
    # No marker hidden by default: a full-solver model (the shipped one) labels no frame with a marker
    # missing, so hiding some would compare two models on nothing; the ghosts still test every label.
    gate_occlusions: int = Field(0, ge=0, description="markers hidden per validation frame (fixed)")
    gate_ghosts: int = Field(2, ge=0, description="ghosts added per validation frame (fixed corruption)")
    gate_seed: int = Field(0, description="seed of the validation corruption: the same frames every time")

    # -- retention --------------------------------------------------------------------------------
    retention_days: float = Field(
        0.0, ge=0, description="trials older than this are erased with their jobs (0: keep for ever)"
    )
    retention_interval: float = Field(3600.0, gt=0, description="seconds between two retention sweeps (beat)")
    audit_retention_days: float = Field(
        6 * 365.0,
        ge=0,
        description="audit entries older than this are deleted by the retention sweep (0: keep for ever); "
        "6 years by default, the longest record-keeping period clinics are commonly held to (HIPAA)",
    )
    broker_compact_interval: float = Field(
        3600.0,
        gt=0,
        description="seconds between two compactions of the embedded SQL broker (delivered messages are "
        "kept by kombu's SQLAlchemy transport for ever otherwise: the 10 s job sweep alone adds 8,640 a day)",
    )

    @model_validator(mode="after")
    def _derive(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{self.home / 'store.db'}"
        if not self.broker_url:
            self.broker_url = f"sqla+sqlite:///{self.home / 'broker.db'}"
        if not self.result_backend:
            if self.broker_url.startswith(("redis://", "rediss://")):
                self.result_backend = self.broker_url
            else:
                self.result_backend = f"db+sqlite:///{self.home / 'results.db'}"
        if self.visibility_timeout <= 0:
            self.visibility_timeout = self.label_time_limit + 60.0
        return self

    def ensure_home(self) -> None:
        """Create the folder of the embedded SQLite files when any URL points into it."""
        urls = (self.database_url, self.broker_url, self.result_backend)
        if any(str(self.home) in u for u in urls):
            self.home.mkdir(parents=True, exist_ok=True)


def get_settings() -> Settings:
    """Fresh settings from the current environment (cheap; callers that care cache it themselves)."""
    return Settings()
