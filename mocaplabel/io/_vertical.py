"""Which axis of a file points up: read from the file when it says, estimated from the points when not.

Features such as heights and angles to the vertical depend on it, and files disagree (Vicon Z-up, OpenSim
TRC Y-up, ART '+Y', Qualisys '-Z'), so it is never assumed. The estimate needs no labels: a person is
taller than wide or deep, so along the vertical axis the per-frame extent of the marker cloud is largest.
The extent is the 10-90 % inter-percentile range, not max - min: a few far points (Plug-in Gait segment
axes, lab markers, ghosts) made max - min pick a horizontal axis on 23 of the 29 walkNorm trials. The
percentile range agrees with POINT:Y_SCREEN on all 29, and on 68 of the 78 distinct readable C3D files
of the shared data that state it; the 10 others are a person beside a box (Vicon.c3d), an all-zero and a
5 cm cloud (16bitanalog, evart), dance and golf captures and a 128-analog setup whose cloud is longest
along X, and four ART files that say '+Y' while their cloud is widest along Z (two) or X (two, one of
them two people). So the file wins when it speaks; the estimate is kept in ``meta['vertical_estimate']``.
"""

from __future__ import annotations

import numpy as np

_AXES = {"X": 0, "Y": 1, "Z": 2}
_MAX_FRAMES = 300  # frames sampled for the estimate; the median over more frames does not change
_MIN_EXTENT_MM = 1.0  # a cloud smaller than this (all points at one spot) says nothing about up


def axis_from_screen(value: str) -> tuple[int, int] | None:
    """(axis, sign) from a C3D POINT:Y_SCREEN such as '+Z' or '-Y'; None when it is not one."""
    v = value.strip().upper()
    sign = -1 if v.startswith("-") else 1
    v = v.lstrip("+-").strip()
    if v not in _AXES:
        return None
    return _AXES[v], sign


def estimate_vertical_axis(points: np.ndarray) -> int | None:
    """The axis along which the (T, N, 3) cloud (mm) is most extended in a typical frame, or None if no
    frame has at least three seen points or the cloud has no extent."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[0] == 0 or pts.shape[1] < 3:
        return None
    step = max(1, pts.shape[0] // _MAX_FRAMES)
    pts = pts[::step]
    seen = np.isfinite(pts).all(axis=2)
    frames = seen.sum(axis=1) >= 3
    if not frames.any():
        return None
    hi, lo = np.nanpercentile(pts[frames], [90, 10], axis=1)
    extent = np.median(hi - lo, axis=0)
    if not extent.max() >= _MIN_EXTENT_MM:
        return None
    return int(np.argmax(extent))
