"""2D frames: per frame and per camera, the anonymous blob centroids a camera reports (pixels).

In memory all blobs of a trial sit in one (P, 2) array, frame-major then camera-major, with a (T, C) count
table; ``frame(t)`` returns views, so a whole trial costs one allocation and composition can undistort
every blob of a camera in one OpenCV call.

JSON (``format: mocaplabel-frames2d``, for API use; a camera absent from a frame saw nothing)::

    {"format": "mocaplabel-frames2d", "version": 1, "rate": 150.0, "units": "px",
     "cameras": ["cam1", "cam2", ...],
     "frames": [{"cam1": [[x, y], ...], "cam2": [[x, y], ...]}, ...]}

NPZ (whole trials; ``numpy.savez_compressed``): ``format`` and ``version`` as above, ``cameras`` (C,) str,
``rate`` (), ``xy`` (P, 2) float64 px, ``counts`` (T, C) int64 blobs per frame and camera; simulator output
also holds ``truth`` (P,) int64 marker index of each blob (-1 for a spurious blob) and ``markers`` (N,) str.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TrialFormatError

FORMAT = "mocaplabel-frames2d"
VERSION = 1
MAX_BLOBS = 1024  # per camera and frame; beyond that the scene is not a marker set


@dataclass(frozen=True, eq=False)
class Frames2D:
    """Blob centroids of a capture. See the module docstring for layout and units."""

    cameras: tuple[str, ...]
    xy: np.ndarray
    counts: np.ndarray
    rate: float = 100.0
    truth: np.ndarray | None = None
    markers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        cams = tuple(str(c) for c in self.cameras)
        xy = np.asarray(self.xy, dtype=np.float64).reshape(-1, 2)
        counts = np.asarray(self.counts)
        if counts.ndim != 2 or counts.shape[1] != len(cams):
            raise TrialFormatError(f"2D frames: counts must be (T, {len(cams)}), got {counts.shape}")
        if counts.size and (counts.min() < 0 or counts.max() > MAX_BLOBS):
            raise TrialFormatError(f"2D frames: blob counts must be in 0..{MAX_BLOBS} per camera and frame")
        counts = counts.astype(np.int64)
        if int(counts.sum()) != len(xy):
            raise TrialFormatError(
                f"2D frames: counts add up to {int(counts.sum())} blobs, xy holds {len(xy)}"
            )
        if not np.isfinite(xy).all():
            raise TrialFormatError("2D frames: blob centroids contain NaN or infinity; send only seen blobs")
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise TrialFormatError(f"2D frames: rate must be a positive number, got {self.rate!r}")
        truth = None
        if self.truth is not None:
            truth = np.asarray(self.truth, dtype=np.int64).ravel()
            if truth.shape != (len(xy),):
                raise TrialFormatError(f"2D frames: truth must be ({len(xy)},), got {truth.shape}")
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "rate", float(self.rate))
        object.__setattr__(self, "truth", truth)
        object.__setattr__(self, "markers", tuple(str(m) for m in self.markers))

    @property
    def n_frames(self) -> int:
        return int(self.counts.shape[0])

    @property
    def offsets(self) -> np.ndarray:
        """(T * C + 1,) start of each (frame, camera) block in ``xy``."""
        return np.concatenate([[0], np.cumsum(self.counts.ravel())])

    def frame(self, t: int) -> list[np.ndarray]:
        """Blobs of frame ``t``: one (k, 2) px array per camera, in camera order."""
        off = self.offsets
        C = len(self.cameras)
        return [self.xy[off[t * C + c]: off[t * C + c + 1]] for c in range(C)]

    def camera_of_blobs(self) -> np.ndarray:
        """(P,) camera index of every blob."""
        return np.tile(np.arange(len(self.cameras)), self.n_frames).repeat(self.counts.ravel())

    def frame_of_blobs(self) -> np.ndarray:
        """(P,) frame index of every blob."""
        return np.arange(self.n_frames).repeat(self.counts.sum(axis=1))

    @classmethod
    def from_frames(cls, frames: Sequence[Sequence[object]], cameras: Sequence[str],
                    rate: float = 100.0) -> Frames2D:
        """From ``frames[t][c]`` = (k, 2) px list/array per camera."""
        C = len(cameras)
        counts = np.zeros((len(frames), C), dtype=np.int64)
        blocks = []
        for t, fr in enumerate(frames):
            if len(fr) != C:
                raise TrialFormatError(f"2D frames: frame {t} has {len(fr)} cameras, expected {C}")
            for c, pts in enumerate(fr):
                try:
                    arr = np.asarray(pts, dtype=np.float64)
                except (TypeError, ValueError):
                    raise TrialFormatError(f"2D frames: frame {t}, camera {cameras[c]!r}: "
                                           "blobs must be [x, y] numbers") from None
                if arr.size == 0:
                    arr = arr.reshape(0, 2)
                if arr.ndim != 2 or arr.shape[1] != 2:
                    raise TrialFormatError(f"2D frames: frame {t}, camera {cameras[c]!r}: blobs must be "
                                           f"a list of [x, y], got shape {arr.shape}")
                counts[t, c] = len(arr)
                blocks.append(arr)
        xy = np.concatenate(blocks) if blocks else np.zeros((0, 2))
        return cls(tuple(cameras), xy, counts, rate)

    def select_cameras(self, names: Sequence[str]) -> Frames2D:
        """The same capture restricted to (and ordered as) ``names``."""
        try:
            idx = [self.cameras.index(n) for n in names]
        except ValueError:
            raise TrialFormatError(
                f"2D frames have cameras {list(self.cameras)}; asked for {list(names)}"
            ) from None
        rank = np.full(len(self.cameras), -1)
        rank[idx] = np.arange(len(idx))
        r = rank[self.camera_of_blobs()]
        keep = np.flatnonzero(r >= 0)
        order = keep[np.lexsort((r[keep], self.frame_of_blobs()[keep]))]
        truth = None if self.truth is None else self.truth[order]
        return Frames2D(tuple(names), self.xy[order], self.counts[:, idx], self.rate, truth, self.markers)


def frames2d_to_dict(frames: Frames2D) -> dict:
    return {
        "format": FORMAT, "version": VERSION, "rate": frames.rate, "units": "px",
        "cameras": list(frames.cameras),
        "frames": [{c: blobs.tolist() for c, blobs in zip(frames.cameras, frames.frame(t), strict=True)
                    if len(blobs)} for t in range(frames.n_frames)],
    }


def frames2d_from_dict(doc: object) -> Frames2D:
    if not isinstance(doc, Mapping) or doc.get("format") != FORMAT:
        raise TrialFormatError(f"not a 2D-frames document: 'format' must be {FORMAT!r}")
    if doc.get("version") != VERSION:
        raise TrialFormatError(f"2D-frames version {doc.get('version')!r} is not supported (want {VERSION})")
    cams = doc.get("cameras")
    frames = doc.get("frames")
    if not isinstance(cams, list) or not all(isinstance(c, str) for c in cams):
        raise TrialFormatError("2D frames: 'cameras' must be a list of camera names")
    if not isinstance(frames, list):
        raise TrialFormatError("2D frames: 'frames' must be a list of {camera: [[x, y], ...]} objects")
    rows = []
    for t, fr in enumerate(frames):
        if not isinstance(fr, Mapping):
            raise TrialFormatError(f"2D frames: frame {t} must be an object {{camera: [[x, y], ...]}}")
        unknown = set(fr) - set(cams)
        if unknown:
            raise TrialFormatError(f"2D frames: frame {t} names unknown cameras {sorted(unknown)}")
        rows.append([fr.get(c, []) for c in cams])
    return Frames2D.from_frames(rows, cams, float(doc.get("rate", 100.0)))


def read_frames2d(path: str | Path) -> Frames2D:
    """Read 2D frames from ``.json`` or ``.npz``."""
    path = Path(path)
    if not path.is_file():
        raise TrialFormatError(f"{path}: 2D-frames file not found")
    if path.suffix.lower() == ".json":
        try:
            return frames2d_from_dict(json.loads(path.read_text()))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise TrialFormatError(f"{path}: not valid JSON ({exc})") from None
    if path.suffix.lower() != ".npz":
        raise TrialFormatError(f"{path}: 2D frames must be .json or .npz")
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != FORMAT or int(z["version"]) != VERSION:
                raise TrialFormatError(f"{path}: not a {FORMAT} v{VERSION} file")
            truth = z["truth"] if "truth" in z.files else None
            markers = tuple(z["markers"].tolist()) if "markers" in z.files else ()
            return Frames2D(tuple(z["cameras"].tolist()), z["xy"], z["counts"], float(z["rate"]),
                            truth, markers)
    except (OSError, ValueError, KeyError) as exc:
        raise TrialFormatError(f"{path}: not a readable 2D-frames NPZ ({exc})") from None


def write_frames2d(frames: Frames2D, path: str | Path) -> Path:
    """Write 2D frames as ``.json`` or ``.npz`` (by extension)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        path.write_text(json.dumps(frames2d_to_dict(frames)))
        return path
    if path.suffix.lower() != ".npz":
        raise TrialFormatError(f"{path}: 2D frames must be written as .json or .npz")
    extra = {}
    if frames.truth is not None:
        extra["truth"] = frames.truth
        extra["markers"] = np.array(frames.markers, dtype=str)
    with path.open("wb") as fh:
        np.savez_compressed(fh, format=FORMAT, version=VERSION, cameras=np.array(frames.cameras, dtype=str),
                            rate=frames.rate, xy=frames.xy, counts=frames.counts, **extra)
    return path
