"""The shipped default models: installed into a store so labelling works on a new machine.

A motion ships one model per built-in marker model, ``mocaplabel/data/<motion>-<marker model>.model``
with an optional ``.json`` lineage beside it (marker model, params, training-data file hashes, code
version, metrics). :data:`DEFAULTS` lists them production first. A motion with no version gets them all
when a store is opened, the first one as ``production`` (the one move besides a rollback that skips the
gate: there is nothing to compare with). A motion that has any version is left alone, so what the
store's owner deleted stays deleted and production stays the owner's; ``mocaplabel models
install-shipped`` adds the shipped marker models the motion has no usable version of, never touching an
alias (an upgrade brings new marker models that way).
"""

from __future__ import annotations

import json
import logging
from importlib import resources
from pathlib import Path

from .errors import StoreError
from .registry import PRODUCTION, ModelVersion

log = logging.getLogger(__name__)

# per motion, the shipped marker models, the production default first. Production stays Helen Hayes:
# gRPC `LabelFrame` labels frames on their own, where the 15-marker model labels 94 % of a lower-body
# cloud and the full-body model by body part 15 % of a full one (BENCHMARKS.md); a whole full-body
# capture uploaded without a marker model goes to plug-in-gait-39 by mocaplabel.markers.choice.
DEFAULTS: dict[str, tuple[str, ...]] = {
    "gait": ("helen-hayes-15", "plug-in-gait-lower-16", "plug-in-gait-39"),
}


def shipped_marker_models(motion: str) -> list[str]:
    """The marker models this build ships a ``motion`` model for, production default first."""
    data = resources.files("mocaplabel").joinpath("data")
    return [mm for mm in DEFAULTS.get(motion, ()) if data.joinpath(f"{motion}-{mm}.model").is_file()]


def default_model_files(motion: str, marker_model: str | None = None) -> tuple[Path, Path] | None:
    """(model file, lineage json) of a shipped default (``marker_model``'s, else the production
    default's), or None when this build ships none."""
    shipped = shipped_marker_models(motion)
    if marker_model is not None:
        shipped = [mm for mm in shipped if mm == marker_model]
    if not shipped:
        return None
    data = resources.files("mocaplabel").joinpath("data")
    stem = f"{motion}-{shipped[0]}"
    return Path(str(data.joinpath(f"{stem}.model"))), Path(str(data.joinpath(f"{stem}.json")))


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


def install_default(store, motion: str = "gait", *, upgrade: bool = False) -> list[ModelVersion]:
    """Register the shipped ``motion`` models; returns the versions installed.

    Without ``upgrade``: only into a motion with no version, the first of :data:`DEFAULTS` made
    ``production``. With ``upgrade``: each shipped marker model the motion has no version of that an
    upload may get (:meth:`ModelRegistry.marker_model_versions`: no lab calibration, none the gate
    refused), no alias moved. Idempotent and race-safe: each registration carries a fixed source id
    derived from the artifact, so two processes installing at once produce one version.
    """
    import uuid

    from .artifacts import sha256_hex

    exists = store.models.has_motion(motion) and bool(store.models.list_versions(motion))
    if exists and not upgrade:
        return []
    have = set(store.models.marker_model_versions(motion)) if exists else set()
    installed, sources = [], {}
    for marker_model in shipped_marker_models(motion):
        model_path, lineage_path = default_model_files(motion, marker_model)
        data = model_path.read_bytes()
        # one deterministic id per shipped artifact: concurrent installs collide on it instead of duplicating
        key = f"mocaplabel-default:{motion}:{sha256_hex(data)}"
        sources[marker_model] = str(uuid.uuid5(uuid.NAMESPACE_URL, key))
        if marker_model in have:
            continue
        lineage = json.loads(lineage_path.read_text()) if lineage_path.is_file() else lineage_from_model(data)
        try:
            mv = store.models.register(
                motion,
                data,
                marker_model=str(lineage.get("marker_model", marker_model)),
                params=lineage.get("params", {}),
                training_files=lineage.get("training_files", []),
                code_version=lineage.get("code_version"),
                metrics=lineage.get("metrics", {}),
                source_job_id=sources[marker_model],
                note=f"shipped default {model_path.name}",
            )
        except StoreError as exc:
            log.warning("could not install the shipped %s model %s: %s", motion, model_path.name, exc)
            continue
        installed.append(mv)
    versions = store.models.list_versions(motion) if installed and not exists else []
    if versions and not any(PRODUCTION in v.aliases for v in versions):
        # the first shipped model's version, whichever of two racing processes registered it
        first = sources[shipped_marker_models(motion)[0]]
        pick = [v.version for v in versions if v.source_job_id == first]
        if pick:
            store.models.promote(motion, pick[0], PRODUCTION, reason={"by": "install-default"})
    return [store.models.get(motion, mv.version) for mv in installed]


def install_defaults(store) -> list[ModelVersion]:
    """:func:`install_default` for every motion this build ships models for."""
    return [mv for motion in DEFAULTS for mv in install_default(store, motion)]
