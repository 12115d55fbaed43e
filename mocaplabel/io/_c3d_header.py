"""Catch truncated C3D files from their 512-byte header.

ezc3d reads a file whose data is cut short without complaint and rewrites POINT:FRAMES and the header to
the frames it found (half a walkNorm trial reads as 295 good frames of 593), so a truncated upload would
pass for a short trial. This reads a few header words with ``struct`` (no C++ involved): a file is
truncated when it is shorter than its header announces *and* its data stops inside a frame. The second
condition is there because some writers leave a wrong frame count in the header (c3d-corpus
Optotrak.c3d announces 1149 frames and holds 29 whole ones, as its parameters say); a cut that falls
exactly on a frame boundary is therefore not caught.
"""

from __future__ import annotations

import struct
from pathlib import Path

_INTEL, _DEC, _MIPS = 84, 85, 86
_BLOCK = 512


def data_layout(path: Path) -> tuple[int, int, int] | None:
    """(data offset, bytes per frame, frames announced) from the header, or None when it cannot tell
    (unknown processor, more than 65535 frames which overflow its 16-bit frame words)."""
    with open(path, "rb") as fh:
        header = fh.read(_BLOCK)
        if len(header) < _BLOCK:
            return None
        param_block = header[0]
        fh.seek(max(param_block - 1, 0) * _BLOCK)
        param_head = fh.read(4)
    if len(param_head) < 4 or param_head[3] not in (_INTEL, _DEC, _MIPS):
        return None
    order = ">" if param_head[3] == _MIPS else "<"
    n_points, n_analog, first, last = struct.unpack(order + "4H", header[2:10])
    data_start = struct.unpack(order + "H", header[16:18])[0]
    scale_bytes = header[12:16]
    # the scale's sign says integer (>= 0) or float (< 0) data; its sign bit sits in a different byte
    # for DEC (word-swapped) and Intel/MIPS floats
    sign_byte = {_INTEL: scale_bytes[3], _DEC: scale_bytes[1], _MIPS: scale_bytes[0]}[param_head[3]]
    word = 4 if sign_byte & 0x80 else 2
    n_frames = last - first + 1
    if data_start < 1 or n_frames <= 0 or last >= 0xFFFF:
        return None
    frame_bytes = (4 * n_points + n_analog) * word
    if frame_bytes == 0:
        return None
    return (data_start - 1) * _BLOCK, frame_bytes, n_frames


def truncation(path: Path) -> str | None:
    """A one-line description of how a C3D is cut short, or None when it is complete or cannot tell."""
    try:
        layout = data_layout(path)
        actual = path.stat().st_size
    except OSError:
        return None
    if layout is None:
        return None
    offset, frame_bytes, n_frames = layout
    expected = offset + n_frames * frame_bytes
    if actual >= expected or (actual > offset and (actual - offset) % frame_bytes == 0):
        return None
    whole = max(actual - offset, 0) // frame_bytes
    return f"is truncated: it holds {whole} whole frames of the {n_frames} its header announces"
