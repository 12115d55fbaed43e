"""Settings of the REST API, from the environment (``MOCAPLABEL_*``) or a ``.env`` file.

Only what the HTTP layer itself decides lives here (limits, storage folder, who may write). Database and
broker URLs belong to the model store / job queue settings (``models_store.settings``), so one variable
configures every process.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def _default_spool_dir() -> Path:
    import tempfile

    return Path(tempfile.gettempdir()) / "mocaplabel-uploads"


class ApiSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MOCAPLABEL_", env_file=".env", extra="ignore")

    spool_dir: Path = Field(
        default_factory=_default_spool_dir,
        description="Folder where an upload is streamed before it goes into the store (then deleted).",
    )
    max_upload_bytes: int = Field(64 * 1024 * 1024, gt=0, description="Cap on one uploaded trial (413).")
    upload_timeout: float = Field(
        120.0, gt=0, description="Seconds a whole upload may take to arrive (408, its partial file removed)."
    )
    max_json_bytes: int = Field(2 * 1024 * 1024, gt=0, description="Cap on any other request body (413).")
    max_frames_per_trial: int = Field(200_000, gt=0, description="Refuse trials longer than this (422).")
    max_points_per_frame: int = Field(512, gt=0, description="Refuse C3D files with more POINT channels.")
    max_sync_frames: int = Field(32, gt=0, description="Frames accepted by one POST /v1/label call.")
    ready_motion: str = Field("gait", description="/readyz needs this motion's production model to load.")
    public_url: str | None = Field(None, description="Base URL printed in links; default: the request's.")

    @property
    def upload_dir(self) -> Path:
        return self.spool_dir


@lru_cache
def get_settings() -> ApiSettings:
    return ApiSettings()
