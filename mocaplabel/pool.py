"""The pool of candidate features: every geometric function applied to every marker subset it fits.

A feature is (kind, indices): ``kind`` a ``FeatureKind`` (thesis Table 4.1), ``indices`` (4,) model-marker
indices, unused slots repeating the first so the solver can read them without a branch.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from .geometry import N_POINTS, feature_values
from .kernels import PAIR_KINDS, FeatureKind

ALL_KINDS = tuple(FeatureKind)
_TRIANGLE_KINDS = (FeatureKind.TRI_AREA, FeatureKind.TRI_NORMAL_Z)
_VERTEX_KINDS = (FeatureKind.ANGLE, FeatureKind.DIST_RATIO)  # vertex A, unordered {B, C}
_SEGMENT_PAIR_KINDS = (FeatureKind.SEG_RATIO, FeatureKind.SEG_ANGLE)  # two distinct segments


@dataclass(frozen=True, eq=False)
class FeaturePool:
    """kinds (P,) int64, idx (P, 4) int64 into the solver's marker list (model indices)."""

    kinds: np.ndarray
    idx: np.ndarray

    def __len__(self) -> int:
        return int(self.kinds.shape[0])

    def subset(self, keep: np.ndarray) -> FeaturePool:
        return FeaturePool(self.kinds[keep], self.idx[keep])


def _tuples(kind: int, markers: list[int]) -> list[tuple[int, ...]]:
    pairs = list(combinations(markers, 2))
    if kind in PAIR_KINDS:
        return pairs
    if kind in _TRIANGLE_KINDS:
        return list(combinations(markers, 3))
    if kind in _VERTEX_KINDS:
        return [(a, b, c) for a in markers for b, c in combinations([x for x in markers if x != a], 2)]
    if kind in _SEGMENT_PAIR_KINDS:
        return [p + q for p, q in combinations(pairs, 2)]
    raise ValueError(f"unknown geometric function g{kind}")


def build_pool(
    markers: list[int] | range,
    kinds: tuple[int, ...] = ALL_KINDS,
    max_per_kind: int | None = None,
    seed: int = 0,
) -> FeaturePool:
    """All features over ``markers``; ``max_per_kind`` subsamples the big 4-point families reproducibly."""
    rng = np.random.default_rng(seed)
    all_kinds: list[int] = []
    all_idx: list[tuple[int, ...]] = []
    for kind in kinds:
        tuples = _tuples(kind, list(markers))
        if max_per_kind is not None and len(tuples) > max_per_kind:
            pick = np.sort(rng.choice(len(tuples), size=max_per_kind, replace=False))
            tuples = [tuples[i] for i in pick]
        for t in tuples:
            all_kinds.append(kind)
            all_idx.append(tuple(t) + (t[0],) * (4 - len(t)))
    return FeaturePool(np.array(all_kinds, dtype=np.int64), np.array(all_idx, dtype=np.int64).reshape(-1, 4))


def evaluate_pool(pool: FeaturePool, points: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Feature values (F, P) float32 of labelled frames ``points`` (F, n_model, 3), canonical frame.

    NaN where a point is missing; vectorised per kind over frames and features.
    """
    n_frames = points.shape[0]
    out = np.empty((n_frames, len(pool)), dtype=np.float32)
    for kind in np.unique(pool.kinds):
        cols = np.flatnonzero(pool.kinds == kind)
        k = int(N_POINTS[kind])
        for start in range(0, len(cols), chunk):
            c = cols[start : start + chunk]
            pts = tuple(points[:, pool.idx[c, s]] for s in range(k))
            out[:, c] = feature_values(int(kind), pts)
    return out
