"""Sensitivity of the camera system at a point (thesis §3.3), by one-factor-at-a-time.

For a camera pair <a, b> that sees P, each of the four image coordinates (x_a, y_a, x_b, y_b) is moved by
±``delta_px`` (the 2D measurement sensitivity: a camera spec, or the observed centroid noise) while the
others stay, the pair is re-triangulated (``cv2.triangulatePoints``, float64) and the 12 absolute changes
|f_axis(p + Δ) - f_axis(p - Δ)| are averaged. The system's sensitivity S(X, Y, Z) is that average over the
pairs that see P. Composition uses the same quantity, linearised, as its merge tolerance.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np

from ._camera import CameraGroup


def _undistorted_px(group: CameraGroup, c: int, pts: np.ndarray) -> np.ndarray:
    cam = group[c]
    h = (cam.P @ np.c_[pts, np.ones(len(pts))].T).T
    return h[:, :2] / h[:, 2:3]


def pair_sensitivity(
    group: CameraGroup, points: np.ndarray, a: int, b: int, delta_px: float = 1.0
) -> np.ndarray:
    """(n,) OAT sensitivity in mm of the pair <a, b> at (n, 3) world points (visibility not checked)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pa = _undistorted_px(group, a, pts)
    pb = _undistorted_px(group, b, pts)
    Pa, Pb = group[a].P, group[b].P
    total = np.zeros(len(pts))
    for k in range(4):
        spread = []
        for sign in (1.0, -1.0):
            qa, qb = pa.copy(), pb.copy()
            (qa if k < 2 else qb)[:, k % 2] += sign * delta_px
            h = cv2.triangulatePoints(Pa, Pb, qa.T.copy(), qb.T.copy())
            spread.append((h[:3] / h[3]).T)
        total += np.abs(spread[0] - spread[1]).sum(axis=1)
    return total / 12.0


def sensitivity(group: CameraGroup, points: np.ndarray, delta_px: float = 1.0) -> np.ndarray:
    """(n,) system sensitivity S in mm at (n, 3) world points: the mean pair OAT sensitivity over the
    camera pairs that have the point in view; NaN where fewer than 2 cameras see it."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    seen = np.stack([cam.in_view(pts) for cam in group])
    acc = np.zeros(len(pts))
    n = np.zeros(len(pts))
    for a, b in itertools.combinations(range(len(group)), 2):
        both = seen[a] & seen[b]
        if both.any():
            acc[both] += pair_sensitivity(group, pts[both], a, b, delta_px)
            n[both] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, acc / n, np.nan)
