"""TRC (OpenSim / Cortex / Mokka text) reader and the labelled-TRC writer.

Plain tab-separated text, so it is parsed in-process. The layout: 'PathFileType' line, a row of header
keys and a row of their values (DataRate, NumFrames, NumMarkers, Units ...), 'Frame#  Time  name1 ...'
with each name over three columns, an 'X1 Y1 Z1 ...' row, then one row per frame. Empty cells are gaps.
TRC carries no axis information; OpenSim's convention is Y up (motions-expert1 pelvis markers sit at
Y = 800-1000 mm), so the vertical axis is 1 with ``meta['vertical_source'] = 'convention'`` and the
label-free estimate is kept in ``meta['vertical_estimate']`` for callers that want to check it.
"""

from __future__ import annotations

import math
import os
import uuid
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import TrialFormatError
from ..trial import Trial
from ._sniff import TRC_TAG, one_line
from ._units import mm_per_unit
from ._vertical import estimate_vertical_axis

TRC_VERTICAL_AXIS = 1


def _text(path: Path) -> str:
    raw = path.read_bytes()
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _number(header: dict[str, str], *keys: str) -> float | None:
    for key in keys:
        try:
            value = float(header.get(key, ""))
        except ValueError:
            continue
        if value > 0:
            return value
    return None


def read_trc(path: Path | str) -> Trial:
    """Read a TRC file into a Trial (points in mm, NaN for empty cells)."""
    path = Path(path)
    try:
        lines = _text(path).splitlines()
    except OSError as exc:
        raise TrialFormatError(one_line(path, f"cannot be read: {exc.strerror or exc}")) from None
    if not lines or not lines[0].lstrip().startswith(TRC_TAG.decode()):
        raise TrialFormatError(one_line(path, "is not a TRC file (no 'PathFileType' first line)"))
    if len(lines) < 5:
        raise TrialFormatError(one_line(path, "TRC header is truncated (expected at least 5 lines)"))

    keys = [k.strip() for k in lines[1].split("\t")]
    values = [v.strip() for v in lines[2].split("\t")]
    header = dict(zip(keys, values, strict=False))
    name_cells = lines[3].split("\t")
    if not name_cells or name_cells[0].strip().lower() not in ("frame#", "frame"):
        raise TrialFormatError(one_line(path, "line 4 must start with 'Frame#' and list marker names"))
    names = [c.strip() for c in name_cells[2:] if c.strip()]
    if not names:
        raise TrialFormatError(one_line(path, "lists no marker names on line 4"))
    n = len(names)

    rows: list[list[str]] = []
    linenos: list[int] = []
    first_row = 5 if lines[4].strip().upper().startswith("X") else 4
    for lineno, line in enumerate(lines[first_row:], start=first_row + 1):
        if not line.strip():
            continue
        cells = line.split("\t")
        vals = [c.strip() or "nan" for c in cells[2 : 2 + 3 * n]]
        vals += ["nan"] * (3 * n - len(vals))
        rows.append([cells[0].strip() or "nan", *vals])
        linenos.append(lineno)
    if not rows:
        raise TrialFormatError(one_line(path, "holds no frames"))
    try:
        table = np.array(rows, dtype=np.float64)
    except ValueError:
        bad = next(i for i, r in enumerate(rows) if not _all_numbers(r))
        raise TrialFormatError(
            one_line(path, f"line {linenos[bad]} holds a value that is not a number")
        ) from None

    unit = header.get("Units", "").strip()
    factor = mm_per_unit(unit) if unit else 1.0
    if factor is None:
        raise TrialFormatError(one_line(path, f"Units {unit!r} is not a length unit (mm, cm, m)"))
    rate = _number(header, "DataRate", "CameraRate")
    if rate is None:
        raise TrialFormatError(one_line(path, "has no positive DataRate in its header"))

    points = table[:, 1:].reshape(len(rows), n, 3) * factor
    points[~np.isfinite(points).all(axis=2)] = np.nan
    meta = {
        "format": "trc",
        "path": str(path),
        "header": header,
        "first_frame": float(table[0, 0]) if np.isfinite(table[0, 0]) else None,
        "units_source": "file" if unit else "default",
        "vertical_source": "convention",
        "vertical_sign": 1,
        "vertical_estimate": estimate_vertical_axis(points),
    }
    return Trial(
        labels=tuple(names),
        points=points,
        rate=rate,
        units=unit or "mm",
        vertical_axis=TRC_VERTICAL_AXIS,
        source=str(path),
        meta=meta,
    )


def _all_numbers(row: list[str]) -> bool:
    try:
        [float(v) for v in row]
    except ValueError:
        return False
    return True


# Rotations (proper, det +1) taking a trial's vertical axis to TRC's Y: OpenSim reads every TRC as Y up.
_TO_Y_UP = {
    0: np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]),  # X up: (y, x, -z)
    1: np.eye(3),
    2: np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # Z up (Vicon, Qualisys): (x, z, -y)
}
TRC_HEADER_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                   "OrigDataStartFrame", "OrigNumFrames")


def write_labelled_trc(
    out_path: Path | str,
    *,
    marker_names: Sequence[str],
    labelled: np.ndarray,
    rate: float,
    vertical_axis: int = 2,
    **_c3d_only: object,
) -> Path:
    """Write the labelled markers as a TRC (OpenSim's layout, mm, Y up), atomically; return the path.

    labelled: (T, n, 3) mm, NaN where unlabelled (an empty cell, which OpenSim reads as missing).
    The points are rotated so ``vertical_axis`` becomes Y, the convention OpenSim and :func:`read_trc`
    assume. Only the model's markers are written: a TRC has no analogs, residuals or parameters, and
    OpenSim matches markers by name, so the unlabelled extras and the C3D-only arguments of
    ``write_labelled_c3d`` (extra, source, confidence) are accepted and not written.
    """
    names = [str(n) for n in marker_names]
    pts = np.asarray(labelled, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[1:] != (len(names), 3):
        raise ValueError(f"labelled must be (T, {len(names)}, 3) in mm, got {pts.shape}")
    if len(set(names)) != len(names) or any(not n.strip() or "\t" in n for n in names):
        raise ValueError("marker_names must be unique, non-empty and free of tabs")
    if pts.shape[0] == 0:
        raise ValueError("labelled has no frames; a TRC needs at least one")
    if not (isinstance(rate, (int, float, np.floating)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of frames per second, got {rate!r}")
    if vertical_axis not in _TO_Y_UP:
        raise ValueError(f"vertical_axis must be 0, 1 or 2, got {vertical_axis!r}")
    out = Path(out_path)
    if not out.parent.is_dir():
        raise TrialFormatError(one_line(out, "cannot be written: its folder does not exist"))

    pts = pts @ _TO_Y_UP[vertical_axis].T
    n_frames, n = pts.shape[:2]
    values = (f"{rate:g}", f"{rate:g}", str(n_frames), str(n), "mm", f"{rate:g}", "1", str(n_frames))
    lines = [
        f"{TRC_TAG.decode()}\t4\t(X/Y/Z)\t{out.name}",
        "\t".join(TRC_HEADER_KEYS),
        "\t".join(values),
        "\t".join(["Frame#", "Time", *(f"{name}\t\t" for name in names)]).rstrip("\t"),
        "\t".join(["", "", *(f"{a}{j + 1}" for j in range(n) for a in "XYZ")]),
        "",
    ]
    for t in range(n_frames):
        cells = ["" if not np.isfinite(v) else f"{v:.5f}" for v in pts[t].ravel()]
        # every row ends in a tab: OpenSim's tokenizer drops one trailing empty cell, so without it a row
        # whose last marker is missing would come out a column short (and be refused)
        lines.append("\t".join([str(t + 1), f"{t / rate:.6f}", *cells, ""]))
    tmp = out.parent / f".{out.name}.{uuid.uuid4().hex}.tmp"
    try:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        raise TrialFormatError(one_line(out, f"cannot be written: {exc.strerror or exc}")) from None
    finally:
        tmp.unlink(missing_ok=True)
    return out
