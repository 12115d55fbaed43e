"""The one data model every transport shares: a trial of 3D points, a cloud of candidates, a labelling.

Shapes and units are fixed here so that readers, the labeller, REST, gRPC and the workers never guess:
points are float64 millimetres in the file's own axes; ``vertical_axis`` says which axis points up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidFrameError

MAX_CANDIDATES = 256  # a frame with more points than this is not a body; refuse rather than search


@dataclass(frozen=True, eq=False)
class Trial:
    """A capture read from a file.

    labels: N channel names as in the file (model outputs such as joint angles already removed).
    points: (T, N, 3) float64 in mm; NaN where the sample is a gap or its residual is negative.
    rate: frames per second. units: the file's own point unit before conversion to mm.
    vertical_axis: 0, 1 or 2, the axis of the file that points up (from the file or estimated).
    """

    labels: tuple[str, ...]
    points: np.ndarray
    rate: float
    units: str = "mm"
    vertical_axis: int = 2
    source: str | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 3 or pts.shape[2] != 3 or pts.shape[1] != len(self.labels):
            raise InvalidFrameError(
                f"trial points must be (T, {len(self.labels)}, 3), got {tuple(pts.shape)}"
            )
        if self.vertical_axis not in (0, 1, 2):
            raise InvalidFrameError(f"vertical_axis must be 0, 1 or 2, got {self.vertical_axis}")
        object.__setattr__(self, "points", pts)

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    def channel(self, name: str) -> np.ndarray:
        """(T, 3) points of one channel by exact name."""
        return self.points[:, self.labels.index(name)]


def as_cloud(points: object, max_candidates: int = MAX_CANDIDATES) -> np.ndarray:
    """Validate one frame's candidates: (m, 3) finite float64 mm. Rows with NaN are refused, not dropped,
    because a silently dropped point would shift every candidate index the caller relies on."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidFrameError(f"candidates must be numbers: {exc}") from None
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidFrameError(f"candidates must be an (m, 3) array of x, y, z in mm, got {arr.shape}")
    if arr.shape[0] > max_candidates:
        raise InvalidFrameError(f"{arr.shape[0]} candidates in one frame; the limit is {max_candidates}")
    if not np.isfinite(arr).all():
        raise InvalidFrameError("candidates contain NaN or infinity; send only the points that were seen")
    return arr


@dataclass(frozen=True, eq=False)
class FrameLabels:
    """The labelling of one cloud.

    assignment: (n_markers,) int, the candidate index given to each marker, -1 where occluded/unknown.
    confidence: (n_markers,) float in [0, 1]; 0 where unassigned.
    """

    assignment: np.ndarray
    confidence: np.ndarray

    @property
    def candidate_marker(self) -> dict[int, int]:
        """candidate index -> marker index for every assigned marker."""
        return {int(c): i for i, c in enumerate(self.assignment) if c >= 0}

    def marker_of_candidates(self, n_candidates: int) -> np.ndarray:
        """(m,) marker index of each candidate, -1 for ghosts/unlabelled."""
        out = np.full(n_candidates, -1, dtype=np.int64)
        for i, c in enumerate(self.assignment):
            if c >= 0:
                out[c] = i
        return out
