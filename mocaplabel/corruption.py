"""The thesis' test protocol as data: shuffle candidates, hide markers, add ghosts.

Used for hard-negative mining, hit-rate estimation and evaluation; seeded so every figure reproduces.
Ghosts come in two kinds: *near* ghosts 40-200 mm from a real marker (what a wrong 2D match between
two cameras produces) and *uniform* ghosts anywhere in the body's box (reflections, stray blobs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Clouds:
    """A batch of anonymous clouds. Frame f is points[offsets[f]:offsets[f+1]] (canonical, mm);
    truth (F, n_model) is the candidate index of each marker within its frame, -1 where hidden.
    channels (len(points),) or None: each point's trajectory (the anonymous ``*N`` channel a capture
    system keeps a marker in across frames); None where clouds are independent frames."""

    points: np.ndarray
    offsets: np.ndarray
    truth: np.ndarray
    channels: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def frame(self, f: int) -> np.ndarray:
        return self.points[self.offsets[f] : self.offsets[f + 1]]


def corrupt(
    frames: np.ndarray,
    rng: np.random.Generator,
    *,
    n_occluded: int = 0,
    n_ghosts: int = 0,
    near_fraction: float = 0.5,
    markers: np.ndarray | None = None,
    extra: np.ndarray | None = None,
) -> Clouds:
    """Anonymous clouds from labelled frames (F, n_model, 3): per frame hide ``n_occluded`` random
    markers (on top of any NaN ones), add ``n_ghosts`` ghosts, shuffle. ``markers`` limits which model
    markers appear at all (the rest are dropped as if not worn). ``extra`` (F, k, 3): points that are in
    the cloud but are none of the model's markers (a capture's other markers; NaN rows are not seen)."""
    n_frames, n_model, _ = frames.shape
    keep_markers = np.arange(n_model) if markers is None else np.asarray(markers)
    chunks = []
    truth = np.full((n_frames, n_model), -1, dtype=np.int64)
    offsets = np.zeros(n_frames + 1, dtype=np.int64)
    for f in range(n_frames):
        present = keep_markers[np.isfinite(frames[f, keep_markers]).all(axis=1)]
        if n_occluded:
            k = min(n_occluded, len(present))
            present = np.setdiff1d(present, rng.choice(present, size=k, replace=False))
        pts = frames[f, present]
        ghosts = np.empty((n_ghosts, 3))
        if n_ghosts and len(pts):
            box_lo = pts.min(axis=0) - 100.0
            box_hi = pts.max(axis=0) + 100.0
            for g in range(n_ghosts):
                if rng.random() < near_fraction:
                    d = rng.normal(size=3)
                    d *= rng.uniform(40.0, 200.0) / np.linalg.norm(d)
                    ghosts[g] = pts[rng.integers(len(pts))] + d
                else:
                    ghosts[g] = rng.uniform(box_lo, box_hi)
        cloud = np.concatenate([pts, ghosts[: n_ghosts if len(pts) else 0]])
        if extra is not None:
            cloud = np.concatenate([cloud, extra[f][np.isfinite(extra[f]).all(axis=1)]])
        perm = rng.permutation(len(cloud))
        inv = np.argsort(perm)  # position of original row r in the shuffled cloud is inv[r]
        truth[f, present] = inv[: len(present)]
        chunks.append(cloud[perm])
        offsets[f + 1] = offsets[f] + len(cloud)
    points = np.concatenate(chunks) if chunks else np.zeros((0, 3))
    return Clouds(np.ascontiguousarray(points), offsets, truth)


def permuted_negatives(
    frames: np.ndarray, markers: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Wrong labellings by permuting labels (thesis §4.4.1): severity s in 2..len(markers) labels are
    moved so that exactly s are wrong. Returns (points (n, n_model, 3), severity (n,))."""
    k = len(markers)
    out = np.full((n, frames.shape[1], 3), np.nan)
    sev = rng.integers(2, k + 1, size=n)
    src = rng.integers(frames.shape[0], size=n)
    for i in range(n):
        chosen = rng.choice(markers, size=sev[i], replace=False)
        while True:  # a derangement of the chosen labels
            perm = rng.permutation(sev[i])
            if not np.any(perm == np.arange(sev[i])):
                break
        labelled = frames[src[i]].copy()
        labelled[chosen] = frames[src[i], chosen[perm]]
        out[i, markers] = labelled[markers]
    return out, sev
