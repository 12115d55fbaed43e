"""2D blobs + calibration -> candidate clouds: the entry point the labeller and the CLI call.

``reconstruct(frames2d, calibration, settings)`` undistorts every blob of each camera once, then runs
massive composition and clustering/merging (``_kernels``) over all frames in compiled code.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import TrialFormatError
from ..trial import MAX_CANDIDATES
from ._camera import CameraGroup
from ._frames2d import Frames2D
from ._kernels import reconstruct_trial


@dataclass(frozen=True)
class ReconstructionSettings:
    """Tolerances of composition and merging (pixels are image pixels, lengths mm).

    pixel_sensitivity: Δp of §3.3, the 2D measurement sensitivity; the OAT step of the merge tolerance.
    max_residual_px: a raw or merged point is kept when its RMS reprojection error is below this.
    epipolar_px: a blob pair farther than this from each other's epipolar line is never triangulated.
    merge_factor: raw points closer than merge_factor * S(P) are the same marker (Algorithm 3.2),
        with the tolerance clamped to [min_merge_mm, max_merge_mm].
    min_cameras: a candidate needs this many cameras (>= 2).
    refine_iterations: Gauss-Newton steps of the least-squares refinement.
    exclusive_blobs: drop candidates with fewer than 2 blobs that no better candidate explains (ghosts).
    min_depth_mm: a point must be this far in front of both cameras.
    max_candidates: per frame, best first (the labeller refuses larger clouds).
    """

    pixel_sensitivity: float = 1.0
    max_residual_px: float = 1.0
    epipolar_px: float = 2.0
    merge_factor: float = 3.0
    min_merge_mm: float = 2.0
    max_merge_mm: float = 20.0
    min_cameras: int = 2
    refine_iterations: int = 3
    exclusive_blobs: bool = True
    min_depth_mm: float = 100.0
    max_candidates: int = MAX_CANDIDATES

    def __post_init__(self) -> None:
        for name in ("pixel_sensitivity", "max_residual_px", "epipolar_px", "merge_factor", "max_merge_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ReconstructionSettings.{name} must be > 0, got {getattr(self, name)!r}")
        if self.min_cameras < 2:
            raise ValueError(f"ReconstructionSettings.min_cameras must be >= 2, got {self.min_cameras}")


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """Candidate clouds of a capture; behaves as a sequence of (m, 3) mm clouds, one per frame.

    Flat over all candidates of all frames (frame t owns rows ``frame_starts[t]:frame_starts[t + 1]``):
    points (M, 3) mm; residual (M,) RMS reprojection error px (the C3D residual); n_cameras (M,) int;
    sensitivity (M,) mm, the OAT sensitivity S used as merge tolerance; blobs (M, C) index of the blob
    each camera contributed within its frame (-1: not used). n_raw (T,) raw points of composition.
    """

    cameras: tuple[str, ...]
    points: np.ndarray
    residual: np.ndarray
    n_cameras: np.ndarray
    sensitivity: np.ndarray
    blobs: np.ndarray
    frame_starts: np.ndarray
    n_raw: np.ndarray
    rate: float = 100.0

    def __len__(self) -> int:
        return len(self.frame_starts) - 1

    def _rows(self, t: int) -> slice:
        if not -len(self) <= t < len(self):
            raise IndexError(f"frame {t} out of range (0..{len(self) - 1})")
        t %= len(self)
        return slice(int(self.frame_starts[t]), int(self.frame_starts[t + 1]))

    def __getitem__(self, t: int) -> np.ndarray:
        return self.points[self._rows(t)]

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[t] for t in range(len(self)))

    @property
    def clouds(self) -> list[np.ndarray]:
        return list(self)

    def frame_residual(self, t: int) -> np.ndarray:
        return self.residual[self._rows(t)]

    def frame_cameras(self, t: int) -> np.ndarray:
        return self.n_cameras[self._rows(t)]

    def padded(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, m_max, 3) points with NaN padding and (T, m_max) residuals (-1 padding), for C3D output."""
        counts = np.diff(self.frame_starts)
        m = int(counts.max()) if len(counts) else 0
        pts = np.full((len(self), m, 3), np.nan)
        res = np.full((len(self), m), -1.0)
        frame = np.arange(len(self)).repeat(counts)
        col = np.arange(len(self.points)) - self.frame_starts[frame]
        pts[frame, col] = self.points
        res[frame, col] = self.residual
        return pts, res


def _as_frames(frames2d: Frames2D | Sequence[Sequence[object]], group: CameraGroup) -> Frames2D:
    if not isinstance(frames2d, Frames2D):
        frames2d = Frames2D.from_frames(frames2d, group.names)
    unknown = [c for c in frames2d.cameras if c not in group.names]
    if unknown:
        raise TrialFormatError(f"2D frames name cameras the calibration lacks: {', '.join(unknown)} "
                               f"(calibration has {', '.join(group.names)})")
    if frames2d.cameras == group.names:
        return frames2d
    # Cameras of the calibration absent from the frames simply saw nothing.
    missing = [c for c in group.names if c not in frames2d.cameras]
    if missing:
        frames2d = Frames2D(frames2d.cameras + tuple(missing), frames2d.xy,
                            np.hstack([frames2d.counts, np.zeros((frames2d.n_frames, len(missing)), int)]),
                            frames2d.rate, frames2d.truth, frames2d.markers)
    return frames2d.select_cameras(group.names)


def undistort_blobs(frames2d: Frames2D, group: CameraGroup) -> np.ndarray:
    """(P, 2) normalised undistorted coordinates of every blob, one OpenCV call per camera."""
    xn = np.empty_like(frames2d.xy)
    cam = frames2d.camera_of_blobs()
    for c, camera in enumerate(group):
        sel = cam == c
        if sel.any():
            xn[sel] = camera.undistort(frames2d.xy[sel])
    return xn


def reconstruct(
    frames2d: Frames2D | Sequence[Sequence[object]],
    calibration: CameraGroup,
    settings: ReconstructionSettings | None = None,
) -> Reconstruction:
    """Candidate clouds from 2D blobs: massive composition (Algorithm 3.1) with epipolar pruning, then
    clustering and merging (Algorithm 3.2) with least-squares refinement over every camera.

    frames2d: a ``Frames2D`` or ``frames[t][c]`` = (k, 2) px blobs of camera c (calibration order).
    Returns a ``Reconstruction``: ``rec[t]`` is frame t's (m, 3) mm cloud (best candidates first),
    ``rec.frame_residual(t)`` / ``rec.frame_cameras(t)`` its per-point residual px and camera count.
    """
    s = settings or ReconstructionSettings()
    frames = _as_frames(frames2d, calibration)
    C = len(calibration)
    xn = undistort_blobs(frames, calibration)
    Rs, ts, fs = calibration.stacked()
    Es = np.zeros((C, C, 3, 3))
    for a, b in itertools.permutations(range(C), 2):
        Es[a, b] = calibration.essential(a, b)
    pairs = np.array(list(itertools.combinations(range(C), 2)), dtype=np.int64)
    X, res, n, S, blobs, starts, nraw = reconstruct_trial(
        np.ascontiguousarray(xn), frames.offsets.astype(np.int64), frames.n_frames, C, Rs, ts, fs, Es, pairs,
        float(s.epipolar_px), float(s.max_residual_px), float(s.pixel_sensitivity), float(s.min_depth_mm),
        float(s.merge_factor), float(s.min_merge_mm), float(s.max_merge_mm), int(s.min_cameras),
        int(s.refine_iterations), bool(s.exclusive_blobs), int(s.max_candidates),
    )
    return Reconstruction(calibration.names, X, res, n, S, blobs, starts, nraw, frames.rate)
