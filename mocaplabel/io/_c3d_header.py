"""The one C3D header reader: the 512-byte header block and the processor byte, with ``struct`` only.

Everything that must know a C3D's shape before (or without) the ezc3d child reads it goes through here:
the upload limits (points and frames announced), the labelled report's frame rate, and the truncation
check below. Keeping one parser keeps one answer to byte order and DEC floats.

Why the truncation check: ezc3d reads a file whose data is cut short without complaint and rewrites
POINT:FRAMES and the header to the frames it found (half a walkNorm trial reads as 295 good frames of 593),
so a truncated upload would pass for a short trial. A file is truncated when it is shorter than its header
announces *and* its data stops inside a frame. The second condition is there because some writers leave a
wrong frame count in the header (c3d-corpus Optotrak.c3d announces 1149 frames and holds 29 whole ones, as
its parameters say); a cut that falls exactly on a frame boundary is therefore not caught.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

from ._sniff import C3D_MAGIC

C3D_INTEL, C3D_DEC, C3D_MIPS = 84, 85, 86  # processor type, byte 4 of the first parameter block
BLOCK = 512  # C3D files are made of 512-byte blocks; the header is the first


@dataclass(frozen=True)
class C3DHeader:
    """What the header block says about a C3D (counts as written; frames are 1-based and 16-bit)."""

    parameter_block: int  # 1-based block where the parameter section starts
    processor: int | None  # C3D_INTEL, C3D_DEC or C3D_MIPS; None when out of reach or unknown
    n_points: int  # 3D points per frame
    n_analog: int  # analog samples per frame, all channels together
    first_frame: int
    last_frame: int
    data_block: int  # 1-based block where the frame data starts
    scale: float  # point scale; negative means float data
    rate: float  # point frames per second; 0.0 when absent or not a positive finite number

    @property
    def n_frames(self) -> int:
        """Frames announced (0 when the header's range is empty)."""
        return max(self.last_frame - self.first_frame + 1, 0)

    @property
    def float_data(self) -> bool:
        """Whether samples are 4-byte floats (negative scale, its sign bit) rather than 2-byte integers."""
        return math.copysign(1.0, self.scale) < 0

    @property
    def frame_bytes(self) -> int:
        """Bytes of one frame of point and analog data."""
        return (4 * self.n_points + self.n_analog) * (4 if self.float_data else 2)

    @property
    def data_offset(self) -> int:
        """Byte offset of the first frame."""
        return max(self.data_block - 1, 0) * BLOCK


def _float(raw: bytes, processor: int | None) -> float:
    """A 32-bit float as the processor wrote it; DEC F-floats are word-swapped and biased by 2 in the
    exponent, so they read as IEEE little-endian after swapping the 16-bit words, divided by 4."""
    if processor == C3D_MIPS:
        return struct.unpack(">f", raw)[0]
    if processor == C3D_DEC:
        return struct.unpack("<f", raw[2:4] + raw[0:2])[0] / 4.0
    return struct.unpack("<f", raw)[0]


def parse_c3d_header(header: bytes, processor: int | None = None) -> C3DHeader | None:
    """The header from a file's first 512 bytes (or more); None when they are not a C3D header.

    ``processor`` is the byte read from the parameter block; when omitted it is looked up in ``header``
    itself if the block lies within it, else little-endian is assumed (good enough for the counts an
    upload is checked against, never used for the data).
    """
    if len(header) < BLOCK or header[1] != C3D_MAGIC or header[0] < 1:
        return None
    if processor is None:
        at = (header[0] - 1) * BLOCK + 3
        processor = header[at] if at < len(header) else None
    if processor not in (C3D_INTEL, C3D_DEC, C3D_MIPS):
        processor = None
    order = ">" if processor == C3D_MIPS else "<"
    n_points, n_analog, first, last = struct.unpack_from(order + "4H", header, 2)
    data_block = struct.unpack_from(order + "H", header, 16)[0]
    scale = _float(header[12:16], processor)
    rate = _float(header[20:24], processor)
    return C3DHeader(
        parameter_block=header[0],
        processor=processor,
        n_points=n_points,
        n_analog=n_analog,
        first_frame=first,
        last_frame=last,
        data_block=data_block,
        scale=scale,
        rate=rate if math.isfinite(rate) and rate > 0 else 0.0,
    )


def read_c3d_header(path: Path | str) -> C3DHeader | None:
    """The header of the C3D at ``path``, its processor read from the parameter block; None when the
    file is too short or not a C3D. OSError propagates (the caller knows what a missing file means)."""
    with open(path, "rb") as fh:
        header = fh.read(BLOCK)
        if len(header) < BLOCK or header[0] < 1:
            return None
        fh.seek((header[0] - 1) * BLOCK + 3)
        byte = fh.read(1)
    return parse_c3d_header(header, byte[0] if byte else 0)


def data_layout(path: Path) -> tuple[int, int, int] | None:
    """(data offset, bytes per frame, frames announced) from the header, or None when it cannot tell
    (unknown processor, more than 65535 frames which overflow its 16-bit frame words)."""
    head = read_c3d_header(path)
    if head is None or head.processor is None:
        return None
    if head.data_block < 1 or head.n_frames <= 0 or head.last_frame >= 0xFFFF or head.frame_bytes == 0:
        return None
    return head.data_offset, head.frame_bytes, head.n_frames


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
