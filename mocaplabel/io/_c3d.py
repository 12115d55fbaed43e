"""C3D in and out. ezc3d only ever runs in the child (``_worker``); this side turns its raw arrays into a
Trial and its failures into one TrialFormatError, and stages the writer's arrays and temp file.

What the reader decides, and why:
- Model outputs are not markers: channels listed in POINT:ANGLES/FORCES/MOMENTS/POWERS, in any other
  list that POINT:TYPE_GROUPS names, and in POINT:MODELED_MARKERS are dropped. MODELED_MARKERS holds
  computed positions (walkNorm: CentreOfMass, CentreOfMassFloor; pyCGM2: LHJC_CGM_2.4 ... joint
  centres) that no camera saw, so they must be neither training markers nor candidates. Plug-in Gait's
  segment-frame points (PELO, PELA, LFEO ... in walkNorm) are listed nowhere and are therefore kept;
  a marker model picks its markers by name and never sees them.
- Gaps: NaN where the residual is negative, and where a sample is exactly (0, 0, 0) with residual 0,
  which is how Vicon and others write a gap in integer and some float files.
- Units: POINT:UNITS to mm; an empty UNITS is taken as mm (the C3D default) and noted in ``meta``.
- Channels without a label (fewer LABELS than points) are named ``*<index>``, as Vicon names them.
"""

from __future__ import annotations

import math
import os
import tempfile
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TrialFormatError
from ..trial import Trial
from . import _worker
from ._c3d_header import truncation
from ._sniff import one_line, sniff
from ._units import mm_per_unit
from ._vertical import axis_from_screen, estimate_vertical_axis


def _values(point: dict[str, Any], name: str) -> list[Any]:
    out = list(point.get(name, []))
    i = 2
    while f"{name}{i}" in point:
        out.extend(point[f"{name}{i}"])
        i += 1
    return out


def _first_number(value: Any) -> float | None:
    arr = np.asarray(value, dtype=np.float64).ravel() if value is not None else np.zeros(0)
    return float(arr[0]) if arr.size and math.isfinite(arr[0]) else None


def _units(path: Path, point: dict[str, Any]) -> tuple[str, float, str]:
    """(unit as written, mm per unit, 'file'|'default')."""
    units = sorted({str(u).strip() for u in _values(point, "UNITS")} - {""})
    if not units:
        return "mm", 1.0, "default"
    if len(units) > 1:
        raise TrialFormatError(one_line(path, f"POINT:UNITS mixes units {units}; one length unit expected"))
    factor = mm_per_unit(units[0])
    if factor is None:
        raise TrialFormatError(one_line(path, f"POINT:UNITS {units[0]!r} is not a length unit (mm, cm, m)"))
    return units[0], factor, "file"


def trial_from_raw(path: Path, points: np.ndarray, residuals: np.ndarray, info: dict[str, Any]) -> Trial:
    """Build the Trial from what the child sent: points (T, N, 3) in file units, residuals (T, N)."""
    point = info["point"]
    n_frames, n_points = points.shape[:2]
    labels = [str(v).strip() for v in _values(point, "LABELS")][:n_points]
    labels += [f"*{i}" for i in range(len(labels), n_points)]
    labels = [lab or f"*{i}" for i, lab in enumerate(labels)]

    outputs = set(info["model_outputs"])
    keep = [i for i, lab in enumerate(labels) if lab not in outputs]
    dropped = [labels[i] for i in range(n_points) if labels[i] in outputs]
    if not keep:
        what = f"no marker channels ({len(dropped)} model outputs)" if dropped else "no 3D point channels"
        raise TrialFormatError(one_line(path, f"holds {what}; there is nothing to label"))
    if n_frames == 0:
        raise TrialFormatError(one_line(path, "holds no frames; there is nothing to label"))

    unit, factor, unit_source = _units(path, point)
    pts = points[:, keep].astype(np.float64) * factor
    res = residuals[:, keep] if residuals.shape == points.shape[:2] else np.zeros((n_frames, len(keep)))
    gap = (res < 0) | ((pts == 0).all(axis=2) & (res == 0)) | ~np.isfinite(pts).all(axis=2)
    pts[gap] = np.nan
    if gap.all():
        raise TrialFormatError(
            one_line(path, "has no valid sample: every point is a gap or has a negative residual")
        )

    rate = _first_number(point.get("RATE")) or info.get("header_rate") or 0.0
    if not rate > 0:
        raise TrialFormatError(one_line(path, "has no positive POINT:RATE; the frame rate is unknown"))

    screen = [str(v) for v in point.get("Y_SCREEN", [])]
    parsed = axis_from_screen(screen[0]) if screen else None
    estimate = estimate_vertical_axis(pts)
    if parsed is not None:
        vertical, sign, vsource = parsed[0], parsed[1], "file"
    elif estimate is not None:
        vertical, sign, vsource = estimate, 1, "estimated"
    else:
        vertical, sign, vsource = 2, 1, "default"

    meta = {
        "format": "c3d",
        "path": str(path),
        "first_frame": info.get("first_frame"),
        "units_source": unit_source,
        "vertical_source": vsource,
        "vertical_sign": sign,
        "vertical_estimate": estimate,
        "dropped_model_outputs": dropped,
        "groups": info.get("groups", []),
        "analog_rate": info.get("analog_rate"),
        "n_analog_channels": info.get("n_analog_channels"),
        "subjects": info.get("subjects", []),
    }
    return Trial(
        labels=tuple(labels[i] for i in keep),
        points=pts,
        rate=float(rate),
        units=unit,
        vertical_axis=vertical,
        source=str(path),
        meta=meta,
    )


# ezc3d's own words for a file it cannot read, and what they mean to whoever holds the file: the parser's
# advice (open a GitHub issue, set ignoreBadFormatting) is for a programmer, and a clinician cannot act on it
_PLAIN = (
    ("MIPS processor type not supported",
     "it was written on an SGI/MIPS machine, whose number format the C3D reader (ezc3d) does not support"),
    ("std::bad_alloc",
     "its parameters describe far more data than the file holds (std::bad_alloc): the file is malformed"),
    ("The format is not standard",
     "its layout is not standard C3D, which the C3D reader (ezc3d) refuses"),
)


def _child_error(path: Path, exc: Exception) -> TrialFormatError:
    text = str(exc)
    plain = next((words for marker, words in _PLAIN if marker in text), text)
    return TrialFormatError(one_line(path, f"cannot be read as C3D: {plain}"))


def read_c3d(path: Path | str, *, timeout: float = 60.0) -> Trial:
    """Read a C3D through the ezc3d child; any parser failure becomes TrialFormatError."""
    path = Path(path)
    cut = truncation(path)
    if cut is not None:
        raise TrialFormatError(one_line(path, cut))
    with tempfile.TemporaryDirectory(prefix="mocaplabel-c3d-") as tmp:
        out = os.path.join(tmp, "points.npz")
        try:
            req = {
                "op": "read",
                "path": str(path.resolve()),
                "out": out,
                "memory_budget": _worker.memory_budget(path),
            }
            info = _worker.run(req, timeout)
        except (_worker.ChildFailure, _worker.ChildRefused) as exc:
            raise _child_error(path, exc) from None
        try:
            with np.load(out, allow_pickle=False) as z:
                points, residuals = z["points"], z["residuals"]
        except (OSError, ValueError, KeyError) as exc:
            raise _child_error(path, exc) from None
    if points.ndim != 3 or points.shape[2] != 3:
        raise TrialFormatError(one_line(path, f"parser returned points of shape {points.shape}"))
    return trial_from_raw(path, points, residuals, info)


def _as_frames(name: str, arr: object, n: int | None) -> np.ndarray:
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric (T, n, 3) array") from None
    if a.ndim != 3 or a.shape[2] != 3 or (n is not None and a.shape[1] != n):
        want = f"(T, {n}, 3)" if n is not None else "(T, k, 3)"
        raise ValueError(f"{name} must be {want} in mm, got {a.shape}")
    return a


def residual_from_confidence(confidence: np.ndarray) -> np.ndarray:
    """POINT residual carrying a label's confidence: 1 + 100 (1 - c), in whole steps of 0.01 of confidence.

    Lower is better, as for a camera residual, so Nexus/Mokka users read it the usual way; it is never 0,
    which readers (py-c3d, Vicon) take for a modelled or interpolated point. Range 1 (certain) .. 101."""
    c = np.clip(np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=0.0), 0.0, 1.0)
    return 1.0 + np.rint(100.0 * (1.0 - c))


def confidence_from_residual(residual: np.ndarray) -> np.ndarray:
    """Inverse of :func:`residual_from_confidence`; NaN where the residual marks no label (< 1)."""
    r = np.asarray(residual, dtype=np.float64)
    return np.where(r >= 1.0, 1.0 - (r - 1.0) / 100.0, np.nan)


# what MOCAPLABEL:RESIDUAL says, for whoever opens the file (a CHAR parameter: at most 255 characters)
RESIDUAL_RULE = (
    "residual of a labelled marker (low byte of word 4, as the C3D spec, Vicon, Mokka and py-c3d read it)"
    " = 1 + 100*(1 - confidence): 1 certain .. 101 none; -1 unlabelled. ezc3d reads this byte as camera_masks"
)


def _mocaplabel_group(names: list[str], labelled: np.ndarray, confidence: np.ndarray) -> dict[str, Any]:
    """The MOCAPLABEL parameter group: which channels are labels, how to read their residuals, and each
    marker's coverage and mean confidence over the trial (what a clinician checks first)."""
    from .. import __version__

    seen = np.isfinite(labelled).all(axis=2)
    mean = [float(confidence[seen[:, j], j].mean()) if seen[:, j].any() else 0.0 for j in range(len(names))]
    return {
        "MARKERS": names,
        "COVERAGE": [float(v) for v in seen.mean(axis=0)],
        "MEAN_CONFIDENCE": mean,
        "RESIDUAL": [RESIDUAL_RULE],
        "VERSION": [f"mocaplabel {__version__}"],
    }


def write_labelled_c3d(
    out_path: Path | str,
    *,
    marker_names: Sequence[str],
    labelled: np.ndarray,
    extra: np.ndarray,
    rate: float,
    source: Path | str | None = None,
    vertical_axis: int = 2,
    confidence: np.ndarray | None = None,
    timeout: float = 60.0,
) -> Path:
    """Write a labelled trial as C3D, atomically, and return the path written.

    labelled: (T, n, 3) mm, NaN where a marker is unlabelled; one POINT channel per name of
        ``marker_names``, in that order, residual -1 where NaN.
    extra: (T, k, 3) mm, NaN-padded points not given to any marker, written as channels ``*0`` .. ``*k-1``.
    source: the trial the points came from. A C3D source is preserved except for its marker channels:
        analogs, FORCE_PLATFORM, EVENT and every other group and parameter, and its model outputs (angles,
        forces, moments, powers, modelled markers) appended after the new channels under their own names;
        ``rate`` and T must then match the source. With no source or a TRC one, a fresh C3D at ``rate``
        with POINT:X_SCREEN/Y_SCREEN set from ``vertical_axis``.
    confidence: (T, n) in [0, 1], each label's confidence. It goes into the labelled channels' residuals
        (:func:`residual_from_confidence`, so desktop tools show it per sample) and, with each marker's
        coverage and mean confidence, into the parameter group MOCAPLABEL (MARKERS, COVERAGE,
        MEAN_CONFIDENCE, RESIDUAL: the rule, VERSION). None: residual 0, no MOCAPLABEL group.
    POINT:UNITS is 'mm' and POINT:SCALE -1, as the float data and its header say. Raises ValueError for
    inconsistent arguments and TrialFormatError when the source cannot be read or the file cannot be
    written; a failure never leaves a partial file.
    """
    names = [str(n) for n in marker_names]
    if len(set(names)) != len(names) or any(not n.strip() or n.startswith("*") for n in names):
        raise ValueError("marker_names must be unique, non-empty and not start with '*' (kept for extras)")
    lab = _as_frames("labelled", labelled, len(names))
    ext = _as_frames("extra", extra, None)
    if ext.shape[0] != lab.shape[0]:
        raise ValueError(f"extra has {ext.shape[0]} frames but labelled has {lab.shape[0]}")
    if lab.shape[0] == 0:
        raise ValueError("labelled has no frames; a C3D needs at least one")
    if not (isinstance(rate, (int, float, np.floating)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of frames per second, got {rate!r}")
    if vertical_axis not in (0, 1, 2):
        raise ValueError(f"vertical_axis must be 0, 1 or 2, got {vertical_axis!r}")
    if confidence is None:
        residuals, group = np.zeros(lab.shape[:2]), {}
    else:
        conf = np.asarray(confidence, dtype=np.float64)
        if conf.shape != lab.shape[:2]:
            raise ValueError(f"confidence must be (T, n) = {lab.shape[:2]}, got {conf.shape}")
        residuals, group = residual_from_confidence(conf), _mocaplabel_group(names, lab, conf)

    src: str | None = None
    if source is not None and sniff(Path(source)) == "c3d":
        cut = truncation(Path(source))
        if cut is not None:
            raise TrialFormatError(one_line(source, cut))
        src = str(Path(source).resolve())

    out = Path(out_path)
    if not out.parent.is_dir():
        raise TrialFormatError(one_line(out, "cannot be written: its folder does not exist"))
    tmp_c3d = out.parent / f".{out.name}.{uuid.uuid4().hex}.tmp.c3d"
    with tempfile.TemporaryDirectory(prefix="mocaplabel-c3d-") as tmp:
        arrays = os.path.join(tmp, "arrays.npz")
        np.savez(arrays, labelled=lab, extra=ext, residuals=residuals)
        req = {
            "op": "write",
            "arrays": arrays,
            "out": str(tmp_c3d),
            "source": src,
            "marker_names": names,
            "rate": float(rate),
            "vertical_axis": int(vertical_axis),
            "group": group,
            "memory_budget": _worker.memory_budget(src, arrays),
        }
        try:
            _worker.run(req, timeout)
            os.replace(tmp_c3d, out)
        except _worker.ChildRefused as exc:
            if exc.kind == "value":
                raise ValueError(str(exc)) from None
            raise TrialFormatError(one_line(source or out, f"cannot be written as C3D: {exc}")) from None
        except (_worker.ChildFailure, OSError) as exc:
            raise TrialFormatError(one_line(source or out, f"cannot be written as C3D: {exc}")) from None
        finally:
            tmp_c3d.unlink(missing_ok=True)
    return out
