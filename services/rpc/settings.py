"""Settings of the gRPC server, from the environment (prefix ``MOCAPLABEL_RPC_``) or the command line."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class RpcSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MOCAPLABEL_RPC_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(50051, description="0: any free port (the chosen one is printed)")
    engine: Literal["process", "thread", "inline"] = Field(
        "inline",
        description="where the solver runs: the event loop for small frames with worker processes for the "
        "rest (the low-latency default), worker processes only, or a thread of the server process",
    )
    workers: int = Field(0, ge=0, description="solver worker processes; 0: one per core less one, at least 1")
    store_url: str | None = Field(None, description="model store URL; None: the store's own settings")
    models_dir: Path | None = Field(
        None, description="serve a folder of model files (MOTION/VERSION.model, MOTION/production) instead"
    )
    inline_extra_candidates: int = Field(
        2, ge=0, description="engine=inline: clouds of up to markers + this many candidates run on the loop"
    )
    inline_max_ms: float = Field(
        0.5, gt=0, description="engine=inline: a frame slower than this moves its cloud size off the loop"
    )
    calibrations_dir: Path | None = Field(
        None,
        description="folder of camera calibrations for LabelFrame2D: files here are shared; a clinic's own "
        "are in clinics/<clinic>/ and only its keys can name them",
    )
    keys_url: str | None = Field(
        None, description="store holding the API keys; None: store_url, else the store's own settings"
    )
    tls_cert: Path | None = Field(None, description="server certificate (PEM); with tls_key: serve TLS only")
    tls_key: Path | None = Field(None, description="private key (PEM) of tls_cert")
    poll_interval: float = Field(1.0, gt=0, description="seconds between two reads of the production aliases")
    max_receive_message_bytes: int = Field(4 * 1024 * 1024, gt=0)
    stream_depth: int = Field(8, ge=1, description="frames of one stream being labelled at once")
    gc_freeze: bool = Field(
        True, description="after start-up, move every object to the permanent GC generation (shorter pauses)"
    )
    grace_s: float = Field(5.0, ge=0, description="seconds given to open RPCs on shutdown")
    lag_report: Path | None = Field(
        None, description="write event-loop lag percentiles (JSON) here on exit and on SIGUSR1 (then reset)"
    )
