"""Calibration files: our JSON, OpenCV FileStorage YAML, and anipose ``calibration.toml``.

The format is chosen from the extension (``.json``, ``.yaml``/``.yml``/``.xml``, ``.toml``) unless given.

JSON (``format: mocaplabel-calibration``, ``version: 1``; world units mm, image units px)::

    {"format": "mocaplabel-calibration", "version": 1, "units": "mm",
     "cameras": [{"name": "cam1", "size": [800, 800],
                  "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
                  "dist": [k1, k2, p1, p2, k3],
                  "R": [[...], [...], [...]],          # world -> camera rotation
                  "t": [tx, ty, tz]}, ...],            # world -> camera translation, mm
     "metadata": {...}}                                # optional, free

OpenCV FileStorage (readable from C++ with ``cv::FileStorage``)::

    format: "mocaplabel-calibration"   version: 1   units: "mm"
    cameras: [ {name, image_width, image_height, camera_matrix (3x3 mat),
                distortion_coefficients (1xn mat), rotation_matrix (3x3 mat), translation (3x1 mat)} ]

anipose ``calibration.toml`` (aniposelib ``CameraGroup.load``/``dump``): one table per camera with
``name``, ``size = [w, h]``, ``matrix``, ``distortions``, ``rotation`` (Rodrigues vector) and ``translation``,
plus an optional ``[metadata]`` table. aniposelib orders cameras by sorted table name, so we read in that
order too and write zero-padded table names (``cam_00`` ... ``cam_11``) so both tools agree. anipose
files carry no unit: the translation is taken as mm (``units`` in ``[metadata]`` can say ``m`` or ``cm``).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from ..errors import CalibrationError
from ._camera import Camera, CameraGroup

FORMAT = "mocaplabel-calibration"
VERSION = 1
_UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
_FORMATS = {".json": "json", ".yaml": "opencv", ".yml": "opencv", ".xml": "opencv", ".toml": "anipose"}


def _format_of(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        if fmt not in ("json", "opencv", "anipose"):
            raise CalibrationError(f"unknown calibration format {fmt!r}: use json, opencv or anipose")
        return fmt
    try:
        return _FORMATS[path.suffix.lower()]
    except KeyError:
        raise CalibrationError(
            f"{path}: cannot tell the calibration format from the extension {path.suffix!r}; "
            "use .json, .yaml/.yml/.xml (OpenCV FileStorage) or .toml (anipose)"
        ) from None


def _scale(units: object, where: str) -> float:
    try:
        return _UNIT_TO_MM[str(units).lower()]
    except KeyError:
        raise CalibrationError(f"{where}: units must be one of mm, cm, m; got {units!r}") from None


def _field(d: dict, key: str, cam: str):
    if key not in d:
        raise CalibrationError(f"camera {cam!r}: missing field {key!r}")
    return d[key]


# -- JSON ---------------------------------------------------------------------------------------------


def group_to_dict(group: CameraGroup) -> dict:
    """The JSON document of a calibration (also the REST payload)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "units": "mm",
        "cameras": [
            {"name": c.name, "size": list(c.size), "K": c.K.tolist(), "dist": c.dist.tolist(),
             "R": c.R.tolist(), "t": c.t.tolist()}
            for c in group
        ],
        "metadata": dict(group.metadata or {}),
    }


def group_from_dict(doc: object) -> CameraGroup:
    """Parse and validate a JSON calibration document."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationError(f"not a calibration document: 'format' must be {FORMAT!r}")
    if doc.get("version") != VERSION:
        raise CalibrationError(
            f"calibration version {doc.get('version')!r} is not supported (want {VERSION})"
        )
    scale = _scale(doc.get("units", "mm"), "calibration")
    cams_doc = doc.get("cameras")
    if not isinstance(cams_doc, list):
        raise CalibrationError("calibration 'cameras' must be a list of camera objects")
    cams = []
    for i, c in enumerate(cams_doc):
        if not isinstance(c, dict):
            raise CalibrationError(f"camera #{i}: must be an object")
        name = str(c.get("name", f"#{i}"))
        cam = Camera(name=name, size=_field(c, "size", name), K=_field(c, "K", name),
                     dist=_field(c, "dist", name), R=_field(c, "R", name), t=_field(c, "t", name))
        cams.append(cam if scale == 1.0 else cam.replace(t=cam.t * scale))
    meta = doc.get("metadata") or {}
    return CameraGroup(tuple(cams), metadata=meta if isinstance(meta, dict) else {})


# -- OpenCV FileStorage -------------------------------------------------------------------------------


def _write_opencv(group: CameraGroup, path: Path) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open for writing")
    try:
        fs.write("format", FORMAT)
        fs.write("version", VERSION)
        fs.write("units", "mm")
        fs.startWriteStruct("cameras", cv2.FILE_NODE_SEQ)
        for c in group:
            fs.startWriteStruct("", cv2.FILE_NODE_MAP)
            fs.write("name", c.name)
            fs.write("image_width", int(c.size[0]))
            fs.write("image_height", int(c.size[1]))
            fs.write("camera_matrix", np.array(c.K))
            fs.write("distortion_coefficients", np.array(c.dist).reshape(1, -1))
            fs.write("rotation_matrix", np.array(c.R))
            fs.write("translation", np.array(c.t).reshape(3, 1))
            fs.endWriteStruct()
        fs.endWriteStruct()
    finally:
        fs.release()


def _read_opencv(path: Path) -> CameraGroup:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        msg = exc.msg.strip()
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file ({msg})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open as OpenCV FileStorage")
    try:
        node = fs.getNode("format")
        if node.empty() or node.string() != FORMAT:
            raise CalibrationError(f"{path}: 'format' must be {FORMAT!r}")
        scale = _scale(fs.getNode("units").string() or "mm", str(path))
        seq = fs.getNode("cameras")
        if seq.empty() or not seq.isSeq():
            raise CalibrationError(f"{path}: 'cameras' must be a sequence of camera maps")
        cams = []
        for i in range(seq.size()):
            n = seq.at(i)
            name = n.getNode("name").string() or f"#{i}"

            def mat(key: str, name: str = name, n=n) -> np.ndarray:
                m = n.getNode(key)
                if m.empty():
                    raise CalibrationError(f"camera {name!r}: missing field {key!r}")
                val = m.mat()
                if val is None:
                    raise CalibrationError(f"camera {name!r}: {key} must be an OpenCV matrix")
                return val

            size = (n.getNode("image_width").real(), n.getNode("image_height").real())
            dist = mat("distortion_coefficients").ravel()
            cams.append(Camera(name=name, size=size, K=mat("camera_matrix"), dist=dist,
                               R=mat("rotation_matrix"), t=mat("translation").ravel() * scale))
        return CameraGroup(tuple(cams))
    finally:
        fs.release()


# -- anipose TOML -------------------------------------------------------------------------------------


def _write_anipose(group: CameraGroup, path: Path) -> None:
    width = len(str(len(group) - 1))
    doc: dict = {}
    for i, c in enumerate(group):
        doc[f"cam_{i:0{width}d}"] = {
            "name": c.name, "size": [int(v) for v in c.size], "matrix": c.K.tolist(),
            "distortions": c.dist.tolist(), "rotation": c.rvec.tolist(), "translation": c.t.tolist(),
        }
    meta = {k: v for k, v in (group.metadata or {}).items() if isinstance(v, str | int | float | bool)}
    meta["units"] = "mm"
    doc["metadata"] = meta
    path.write_bytes(tomli_w.dumps(doc).encode())


def _read_anipose(path: Path) -> CameraGroup:
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not valid TOML ({exc})") from None
    meta = doc.get("metadata", {}) if isinstance(doc.get("metadata"), dict) else {}
    scale = _scale(meta.get("units", "mm"), str(path))
    cams = []
    for key in sorted(k for k in doc if k != "metadata"):  # aniposelib's order
        c = doc[key]
        if not isinstance(c, dict):
            raise CalibrationError(f"{path}: [{key}] must be a camera table")
        name = str(c.get("name", key))
        rvec = np.asarray(_field(c, "rotation", name), dtype=np.float64)
        if rvec.shape not in ((3,), (3, 1), (1, 3)) or not np.isfinite(rvec).all():
            raise CalibrationError(f"camera {name!r}: rotation must be a finite Rodrigues 3-vector")
        R = cv2.Rodrigues(rvec.reshape(3, 1))[0]
        t = np.asarray(_field(c, "translation", name), dtype=np.float64).ravel() * scale
        cams.append(Camera(name=name, size=_field(c, "size", name), K=_field(c, "matrix", name),
                           dist=_field(c, "distortions", name), R=R, t=t))
    return CameraGroup(tuple(cams), metadata={k: v for k, v in meta.items() if k != "units"})


# -- entry points -------------------------------------------------------------------------------------


def read_calibration(path: str | Path, format: str | None = None) -> CameraGroup:
    """Read and validate a calibration file (JSON, OpenCV YAML/XML, anipose TOML)."""
    path = Path(path)
    fmt = _format_of(path, format)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    if fmt == "opencv":
        return _read_opencv(path)
    if fmt == "anipose":
        return _read_anipose(path)
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not valid JSON ({exc})") from None
    return group_from_dict(doc)


def write_calibration(group: CameraGroup, path: str | Path, format: str | None = None) -> Path:
    """Write a calibration; the format follows the extension unless given. Returns the path."""
    path = Path(path)
    fmt = _format_of(path, format)
    if fmt == "opencv":
        _write_opencv(group, path)
    elif fmt == "anipose":
        _write_anipose(group, path)
    else:
        path.write_text(json.dumps(group_to_dict(group), indent=1, allow_nan=False))
    return path
