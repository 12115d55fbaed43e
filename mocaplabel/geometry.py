"""Geometric functions of thesis Table 4.1, for one point set (numba) and vectorised over frames (numpy).

All inputs are in the *canonical frame*: the file's axes cyclically permuted so the vertical axis is the
last one (index 2). A cyclic permutation keeps handedness, so the sign of g9 (a cross product) survives.

=====  ======  =====================================================  ===========
kind   points  value                                                  scale-free
=====  ======  =====================================================  ===========
g1     A B C   angle at A between AB and AC (rad)                     yes
g2     A B     |AB| (mm)                                              no
g3     A B C D 2(|AB|-|CD|)/(|AB|+|CD|)                               yes
g4     A B     A_z - B_z, height difference (mm)                      no
g5     A B C   |AB| / |AC|                                            yes
g6     A B C D angle between AB and CD (rad)                          yes
g7     A B     angle between AB and the vertical (rad)                yes
g8     A B C   triangle area 1/2 |AB x AC| (mm^2)                     no
g9     A B C   vertical component of AB x AC (mm^2)                   no
=====  ======  =====================================================  ===========
"""

from __future__ import annotations

import numpy as np

from .kernels import FeatureKind, feature_value  # noqa: F401  (feature_value re-exported: the compiled g_k)

N_POINTS = np.array([0, 3, 2, 4, 2, 3, 4, 2, 3, 3], dtype=np.int64)  # indexed by FeatureKind (0 unused)
SCALE_FREE = np.array([False, True, False, True, False, True, True, True, False, False])  # by FeatureKind


def to_canonical(points: np.ndarray, vertical_axis: int) -> np.ndarray:
    """Cyclically permute the last axis so that ``vertical_axis`` becomes index 2."""
    shift = (vertical_axis + 1) % 3
    order = [(shift + k) % 3 for k in range(3)]
    return points[..., order]


def orient_up(points: np.ndarray, vertical_axis: int, sign: int) -> np.ndarray:
    """Points of a file whose up is ``sign`` times ``vertical_axis``, turned so up is positive: for
    sign -1 a half turn about the next axis (negating two axes keeps handedness, so g9 keeps its sign)."""
    if sign != -1:
        return points
    out = points.copy()
    out[..., vertical_axis] *= -1.0
    out[..., (vertical_axis + 1) % 3] *= -1.0
    return out


def from_canonical(points: np.ndarray, vertical_axis: int) -> np.ndarray:
    """Inverse of :func:`to_canonical`."""
    shift = (vertical_axis + 1) % 3
    order = [(shift + k) % 3 for k in range(3)]
    inv = np.argsort(order)
    return points[..., inv]


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    nu = np.linalg.norm(u, axis=-1)
    nv = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.einsum("...k,...k->...", u, v) / (nu * nv)
    return np.arccos(np.clip(c, -1.0, 1.0))


def feature_values(kind: int, pts: tuple[np.ndarray, ...]) -> np.ndarray:
    """Vectorised g_kind over any leading shape; ``pts`` holds the A, B, (C, D) arrays (..., 3)."""
    a = pts[0]
    if kind == FeatureKind.ANGLE:
        return _angle(pts[1] - a, pts[2] - a)
    if kind == FeatureKind.DIST:
        return np.linalg.norm(pts[1] - a, axis=-1)
    if kind == FeatureKind.SEG_RATIO:
        ab = np.linalg.norm(pts[1] - a, axis=-1)
        cd = np.linalg.norm(pts[3] - pts[2], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return 2.0 * (ab - cd) / (ab + cd)
    if kind == FeatureKind.HEIGHT_DIFF:
        return a[..., 2] - pts[1][..., 2]
    if kind == FeatureKind.DIST_RATIO:
        den = np.linalg.norm(pts[2] - a, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(den > 0, np.linalg.norm(pts[1] - a, axis=-1) / den, np.nan)
    if kind == FeatureKind.SEG_ANGLE:
        return _angle(pts[1] - a, pts[3] - pts[2])
    if kind == FeatureKind.VERT_ANGLE:
        d = pts[1] - a
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.arccos(np.clip(d[..., 2] / np.linalg.norm(d, axis=-1), -1.0, 1.0))
    if kind == FeatureKind.TRI_AREA:
        return 0.5 * np.linalg.norm(np.cross(pts[1] - a, pts[2] - a), axis=-1)
    if kind == FeatureKind.TRI_NORMAL_Z:
        return np.cross(pts[1] - a, pts[2] - a)[..., 2]
    raise ValueError(f"unknown geometric function g{kind}")
