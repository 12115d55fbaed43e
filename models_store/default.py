"""The shipped default models: installed into a fresh store so labelling works on a new machine.

Each default is ``mocaplabel/data/<motion>-default.model`` with an optional ``<motion>-default.json``
lineage (marker model, params, training-data file hashes, code version, metrics). A motion that already
has any version is left alone: the store's owner decides what ``production`` is from then on.
"""

from __future__ import annotations

import json
import logging
from importlib import resources
from pathlib import Path

from .errors import StoreError
from .registry import PRODUCTION, ModelVersion

log = logging.getLogger(__name__)

DEFAULTS = {"gait": "gait-default"}


def default_model_files(motion: str) -> tuple[Path, Path] | None:
    """(model file, lineage json) of a shipped default, or None when this build ships none."""
    stem = DEFAULTS.get(motion)
    if stem is None:
        return None
    data = resources.files("mocaplabel").joinpath("data")
    model = Path(str(data.joinpath(f"{stem}.model")))
    if not model.is_file():
        return None
    return model, Path(str(data.joinpath(f"{stem}.json")))


def lineage_from_model(data: bytes) -> dict:
    """Lineage read from the model file's own metadata, for a default shipped without a lineage JSON:
    training trials (hashed again when the data folder holds them), training config, code version."""
    from .registry import file_hashes
    from .settings import Settings

    try:
        meta = json.loads(data)["payload"].get("meta", {})
    except (ValueError, KeyError, TypeError, AttributeError):
        return {}
    training = meta.get("training", {})
    root = Settings().data_dir
    files = []
    for name in training.get("trials", []):
        rel = Path(*Path(name).parts[-2:])  # "<folder>/<file>" under the shared data folder
        local = root / rel
        files.append(
            file_hashes([local], root=root)[0] if local.is_file() else {"name": str(rel), "sha256": None}
        )
    return {
        "marker_model": json.loads(data)["payload"].get("marker_model", {}).get("name", "helen-hayes-15"),
        "params": {
            "training": {
                k: training[k] for k in ("config", "frames", "subjects", "test_subjects") if k in training
            }
        },
        "training_files": files,
        "code_version": meta.get("code_version"),
        "metrics": meta.get("metrics", {}),
    }


def install_default(store, motion: str = "gait") -> ModelVersion | None:
    """Register the shipped model of ``motion`` as its first version and make it ``production``.

    Idempotent and race-safe: the registration carries a fixed source id derived from the artifact, so two
    processes installing at once produce one version. Returns None when nothing was installed.
    """
    files = default_model_files(motion)
    if files is None:
        return None
    model_path, lineage_path = files
    if store.models.has_motion(motion) and store.models.list_versions(motion):
        return None
    data = model_path.read_bytes()
    lineage = json.loads(lineage_path.read_text()) if lineage_path.is_file() else lineage_from_model(data)
    import uuid

    from .artifacts import sha256_hex

    # One deterministic id per shipped artifact: concurrent installs collide on it instead of duplicating.
    source = str(uuid.uuid5(uuid.NAMESPACE_URL, f"mocaplabel-default:{motion}:{sha256_hex(data)}"))
    try:
        mv = store.models.register(
            motion,
            data,
            marker_model=str(lineage.get("marker_model", "helen-hayes-15")),
            params=lineage.get("params", {}),
            training_files=lineage.get("training_files", []),
            code_version=lineage.get("code_version"),
            metrics=lineage.get("metrics", {}),
            source_job_id=source,
            note=f"shipped default {model_path.name}",
        )
    except StoreError as exc:
        log.warning("could not install the shipped %s model: %s", motion, exc)
        return None
    current = store.models.list_versions(motion)
    if not any(PRODUCTION in v.aliases for v in current):
        store.models.promote(motion, mv.version, PRODUCTION, reason={"by": "install-default"})
    return store.models.get(motion, mv.version)


def install_defaults(store) -> list[ModelVersion]:
    return [mv for motion in DEFAULTS if (mv := install_default(store, motion)) is not None]
