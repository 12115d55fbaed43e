"""A camera-rig simulator, because no public raw 2D capture with its calibration exists.

``ring_rig`` places N cameras evenly on a ring around the capture volume (thesis §3.2, Figure 3.6),
mounted 2.2-2.6 m above the floor and aimed at the volume centre; ``simulate_capture`` projects a real
3D trial through them with pixel noise, blob dropouts, whole-camera dropouts, markers out of view and
spurious blobs (reflections), and shuffles each camera's list, since cameras report anonymous centroids.
Ghosts then arise from the geometry as in real systems (§3.3, Figure 3.10).

Not simulated: occlusion by the body (there is no body surface, only markers), blob merging of markers
that overlap in an image, and lens vignetting. Everything is seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._camera import Camera, CameraGroup
from ._frames2d import Frames2D
from ._reconstruct import Reconstruction


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World->camera R, t of a camera at ``position`` looking at ``target`` (x right, y down the image)."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera looks straight along the vertical; move it or the target")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ np.asarray(position, float)


def ring_rig(
    centre: np.ndarray,
    n_cameras: int = 6,
    radius_mm: float = 4000.0,
    heights_mm: tuple[float, float] = (2200.0, 2600.0),
    size: tuple[int, int] = (800, 800),
    fov_deg: float = 70.0,
    dist: tuple[float, ...] = (-0.08, 0.02, 0.0, 0.0, 0.0),
    vertical_axis: int = 2,
    seed: int = 0,
) -> CameraGroup:
    """N cameras evenly on a horizontal ring of ``radius_mm`` around ``centre`` (world mm, the floor is 0
    on ``vertical_axis``), heights spread over ``heights_mm``, aimed at ``centre``; ``fov_deg`` is the
    horizontal field of view, ``dist`` OpenCV coefficients. A seeded jitter of a few degrees in azimuth
    keeps camera pairs from being exactly symmetric."""
    rng = np.random.default_rng(seed)
    centre = np.asarray(centre, dtype=np.float64)
    up = np.zeros(3)
    up[vertical_axis] = 1.0
    h1, h2 = (0, 1, 2)[vertical_axis - 2], (0, 1, 2)[vertical_axis - 1]  # the two horizontal axes
    w, h = size
    f = 0.5 * w / np.tan(np.radians(fov_deg) / 2)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    heights = np.linspace(heights_mm[0], heights_mm[1], n_cameras)
    heights = heights[rng.permutation(n_cameras)]
    cams = []
    for i in range(n_cameras):
        az = 2 * np.pi * i / n_cameras + np.radians(rng.uniform(-4, 4))
        pos = centre.copy()
        pos[h1] += radius_mm * np.cos(az)
        pos[h2] += radius_mm * np.sin(az)
        pos[vertical_axis] = heights[i]
        R, t = look_at(pos, centre, up)
        cams.append(Camera(name=f"cam{i + 1}", size=(w, h), K=K, dist=np.array(dist, float), R=R, t=t))
    return CameraGroup(tuple(cams), metadata={"simulated": True, "fov_deg": fov_deg, "radius_mm": radius_mm})


def rig_for_trial(points: np.ndarray, vertical_axis: int = 2, **kwargs) -> CameraGroup:
    """``ring_rig`` centred on the trial's mean marker position (where the subject walks)."""
    centre = np.nanmean(np.asarray(points, float).reshape(-1, 3), axis=0)
    return ring_rig(centre, vertical_axis=vertical_axis, **kwargs)


@dataclass(frozen=True)
class CaptureNoise:
    """noise_px: std of Gaussian centroid noise per axis. blob_dropout: probability that a camera misses a
    marker it sees. camera_dropout: probability that a camera delivers nothing in a frame. spurious: mean
    of the Poisson count of spurious blobs per camera and frame, uniform over the image."""

    noise_px: float = 0.3
    blob_dropout: float = 0.1
    camera_dropout: float = 0.0
    spurious: float = 2.0


def simulate_capture(
    points: np.ndarray,
    group: CameraGroup,
    noise: CaptureNoise | None = None,
    rate: float = 100.0,
    markers: tuple[str, ...] = (),
    seed: int = 0,
) -> Frames2D:
    """Project (T, N, 3) mm points (NaN gaps) through ``group``; returns the 2D frames with ``truth`` (the
    marker index of each blob, -1 for spurious ones)."""
    noise = noise or CaptureNoise()
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, dtype=np.float64)
    T, N, _ = pts.shape
    C = len(group)
    flat = pts.reshape(-1, 3)
    parts_t, parts_c, parts_xy, parts_truth = [], [], [], []
    cam_off = rng.random((T, C)) < noise.camera_dropout
    for c, cam in enumerate(group):
        vis = cam.in_view(flat)
        vis &= rng.random(len(flat)) >= noise.blob_dropout
        idx = np.flatnonzero(vis)
        t_idx, m_idx = np.divmod(idx, N)
        keep = ~cam_off[t_idx, c]
        idx, t_idx, m_idx = idx[keep], t_idx[keep], m_idx[keep]
        xy = cam.project(flat[idx]) + rng.normal(0, noise.noise_px, (len(idx), 2))
        n_sp = rng.poisson(noise.spurious, T) * ~cam_off[:, c]
        t_sp = np.arange(T).repeat(n_sp)
        w, h = cam.size
        xy_sp = rng.uniform((0, 0), (w - 1, h - 1), (len(t_sp), 2))
        parts_t += [t_idx, t_sp]
        parts_c += [np.full(len(t_idx) + len(t_sp), c)]
        parts_xy += [xy, xy_sp]
        parts_truth += [m_idx, np.full(len(t_sp), -1)]
    t_all = np.concatenate(parts_t)
    c_all = np.concatenate(parts_c)
    xy_all = np.concatenate(parts_xy)
    truth = np.concatenate(parts_truth)
    order = np.lexsort((rng.random(len(t_all)), c_all, t_all))  # anonymous: random order per camera
    counts = np.bincount(t_all * C + c_all, minlength=T * C).reshape(T, C)
    return Frames2D(group.names, xy_all[order], counts, rate, truth[order], markers)


def views_per_marker(frames: Frames2D, n_markers: int) -> np.ndarray:
    """(T, N) number of cameras that reported each marker (from the simulator's ``truth``)."""
    if frames.truth is None:
        raise ValueError("these 2D frames carry no truth (only simulator output does)")
    real = frames.truth >= 0
    t = frames.frame_of_blobs()[real]
    m = frames.truth[real]
    out = np.zeros((frames.n_frames, n_markers), dtype=np.int64)
    np.add.at(out, (t, m), 1)
    return out


def score_reconstruction(rec: Reconstruction, points: np.ndarray, views: np.ndarray,
                         match_mm: float = 10.0) -> dict:
    """Compare candidates with the true (T, N, 3) points. A marker seen by >= 2 cameras is recovered when
    a candidate lies within ``match_mm`` (one-to-one, nearest first); unmatched candidates are ghosts."""
    T = len(rec)
    errors, ghosts = [], np.zeros(T, dtype=np.int64)
    n_seen = n_rec = 0
    for t in range(T):
        cand = rec[t]
        truth = points[t]
        ok = np.isfinite(truth).all(axis=1)
        seen2 = views[t] >= 2
        n_seen += int(seen2.sum())
        if len(cand) == 0:
            continue
        idx = np.flatnonzero(ok)
        d = np.linalg.norm(cand[:, None, :] - truth[idx][None], axis=2)  # (m, n_ok)
        used_c = np.zeros(len(cand), bool)
        used_m = np.zeros(len(idx), bool)
        for flat in np.argsort(d, axis=None):
            ci, mi = divmod(int(flat), len(idx))
            if d[ci, mi] > match_mm:
                break
            if used_c[ci] or used_m[mi]:
                continue
            used_c[ci] = used_m[mi] = True
            if seen2[idx[mi]]:
                n_rec += 1
            errors.append(d[ci, mi])
        ghosts[t] = int((~used_c).sum())
    err = np.asarray(errors)
    return {
        "frames": T,
        "markers_seen_2plus": n_seen,
        "recovered": n_rec,
        "recovered_pct": 100.0 * n_rec / max(n_seen, 1),
        "error_median_mm": float(np.median(err)) if len(err) else float("nan"),
        "error_p95_mm": float(np.percentile(err, 95)) if len(err) else float("nan"),
        "error_max_mm": float(err.max()) if len(err) else float("nan"),
        "ghosts_per_frame": float(ghosts.mean()) if T else 0.0,
        "candidates_per_frame": float(len(rec.points) / max(T, 1)),
    }
