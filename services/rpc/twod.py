"""LabelFrame2D: 2D centroids + a calibration -> the candidate cloud, through ``mocaplabel.cameras``.

Calibrations are parsed once and cached: by file and modification time for the server's folder, by
content hash for inline ones (a client that sends the same calibration with every frame pays once).
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

from mocaplabel import cameras
from mocaplabel.errors import CalibrationError, InvalidFrameError, NotFoundError

from .stubs import pb2

_SUFFIX = {
    pb2.CALIBRATION_FORMAT_JSON: ".json",
    pb2.CALIBRATION_FORMAT_OPENCV: ".yaml",
    pb2.CALIBRATION_FORMAT_ANIPOSE: ".toml",
}


class UnknownCalibrationError(NotFoundError):
    """A calibration name the server's folder does not hold."""


def _sniff(data: bytes) -> str:
    head = data.lstrip()[:16]
    if head.startswith(b"{"):
        return ".json"
    if head.startswith((b"%YAML", b"<?xml", b"<opencv")):
        return ".yaml" if not head.startswith(b"<") else ".xml"
    return ".toml"


@functools.lru_cache(maxsize=32)
def _from_file(path: str, mtime_ns: int) -> cameras.CameraGroup:
    return cameras.read_calibration(path)


@functools.lru_cache(maxsize=8)
def _from_bytes(digest: str, data: bytes, suffix: str) -> cameras.CameraGroup:
    fd, name = tempfile.mkstemp(suffix=suffix, prefix="calibration-")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        return cameras.read_calibration(name)
    finally:
        os.unlink(name)


def _folders(folder: Path, who) -> list[Path]:
    """Where a caller's calibration names resolve: its clinic's own folder first, then the shared one.
    Another clinic's folder is never searched (a name cannot hold a '/')."""
    own = [folder / "clinics" / who.clinic] if who is not None and who.clinic else []
    return [*(p for p in own if p.is_dir()), folder]


def calibration_of(ref, folder: Path | None, who=None) -> cameras.CameraGroup:
    which = ref.WhichOneof("source")
    if which == "inline_file":
        data = bytes(ref.inline_file)
        suffix = _SUFFIX.get(ref.inline_format) or _sniff(data)
        return _from_bytes(hashlib.sha256(data).hexdigest(), data, suffix)
    if which == "name":
        if folder is None:
            raise UnknownCalibrationError(
                "this server has no calibrations folder; send the calibration inline"
            )
        name = ref.name
        if not name or "/" in name or name.startswith("."):
            raise InvalidFrameError(f"calibration name {name!r} is not a file name")
        folders = _folders(folder, who)
        matches = [p for f in folders for p in (f / name, *f.glob(f"{name}.*")) if p.is_file()]
        if not matches:
            known = ", ".join(sorted({p.stem for f in folders for p in f.iterdir() if p.is_file()})) or "none"
            raise UnknownCalibrationError(f"no calibration {name!r} on this server (known: {known})")
        path = matches[0]
        return _from_file(str(path), path.stat().st_mtime_ns)
    raise CalibrationError("calibration is missing: give its name or the file inline")


def reconstruct_request(request, folder: Path | None, who=None) -> np.ndarray:
    """The (m, 3) mm candidate cloud of one LabelFrame2D request by ``who`` (a Principal)."""
    group = calibration_of(request.calibration, folder, who)
    index = {name: i for i, name in enumerate(group.names)}
    blobs = [np.zeros((0, 2)) for _ in group.names]
    for cam in request.cameras:
        if cam.camera not in index:
            raise InvalidFrameError(
                f"camera {cam.camera!r} is not in the calibration (cameras: {', '.join(group.names)})"
            )
        uv = np.asarray(cam.uv, dtype=np.float64)
        if uv.size % 2 or not np.isfinite(uv).all():
            raise InvalidFrameError(f"camera {cam.camera!r}: uv must be finite u, v pairs in pixels")
        blobs[index[cam.camera]] = uv.reshape(-1, 2)
    return np.asarray(cameras.reconstruct([blobs], group)[0], dtype=np.float64).reshape(-1, 3)
