"""The shipped default models: installed into a store so labelling works on a new machine.

A motion ships one model per built-in marker model, ``mocaplabel/data/<motion>-<marker model>.model``
with an optional ``.json`` lineage beside it (marker model, params, training-data file hashes, code
version, metrics). :data:`DEFAULTS` lists them production first. A store gets every shipped marker model
its motion has no version of yet (so an upgrade brings new marker models to an existing store), but
``production`` is set only on a motion that has none: once a store's owner has a production model, what
it is stays the owner's choice.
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


def install_default(store, motion: str = "gait") -> list[ModelVersion]:
    """Register each shipped ``motion`` model whose marker model the motion has no version of; make the
    first of :data:`DEFAULTS` installed ``production`` when the motion has no production version.

    Idempotent and race-safe: each registration carries a fixed source id derived from the artifact, so
    two processes installing at once produce one version. Returns the versions installed.
    """
    import uuid

    from .artifacts import sha256_hex

    have = ({v.marker_model for v in store.models.list_versions(motion)}
            if store.models.has_motion(motion) else set())
    installed = []
    for marker_model in shipped_marker_models(motion):
        if marker_model in have:
            continue
        model_path, lineage_path = default_model_files(motion, marker_model)
        data = model_path.read_bytes()
        lineage = json.loads(lineage_path.read_text()) if lineage_path.is_file() else lineage_from_model(data)
        # one deterministic id per shipped artifact: concurrent installs collide on it instead of duplicating
        source = str(uuid.uuid5(uuid.NAMESPACE_URL, f"mocaplabel-default:{motion}:{sha256_hex(data)}"))
        try:
            mv = store.models.register(
                motion,
                data,
                marker_model=str(lineage.get("marker_model", marker_model)),
                params=lineage.get("params", {}),
                training_files=lineage.get("training_files", []),
                code_version=lineage.get("code_version"),
                metrics=lineage.get("metrics", {}),
                source_job_id=source,
                note=f"shipped default {model_path.name}",
            )
        except StoreError as exc:
            log.warning("could not install the shipped %s model %s: %s", motion, model_path.name, exc)
            continue
        installed.append(mv)
    versions = store.models.list_versions(motion) if installed else []
    if installed and not any(PRODUCTION in v.aliases for v in versions):
        # the first shipped marker model's version, whichever process registered it
        have = {v.marker_model for v in versions}
        first = next(mm for mm in shipped_marker_models(motion) if mm in have)
        pick = min(v.version for v in versions if v.marker_model == first)
        store.models.promote(motion, pick, PRODUCTION, reason={"by": "install-default"})
    return [store.models.get(motion, mv.version) for mv in installed]


def install_defaults(store) -> list[ModelVersion]:
    """:func:`install_default` for every motion this build ships models for."""
    return [mv for motion in DEFAULTS for mv in install_default(store, motion)]
