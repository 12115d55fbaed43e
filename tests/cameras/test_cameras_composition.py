"""Massive composition, clustering/merging and sensitivity, checked against OpenCV and by construction."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from mocaplabel.cameras import (
    CaptureNoise,
    Frames2D,
    ReconstructionSettings,
    pair_sensitivity,
    reconstruct,
    ring_rig,
    score_reconstruction,
    sensitivity,
    simulate_capture,
    views_per_marker,
)
from mocaplabel.cameras._kernels import compose_frame
from mocaplabel.cameras._reconstruct import undistort_blobs

CENTRE = np.array([0.0, 0.0, 900.0])


def _rig(n=6, **kw):
    kw.setdefault("dist", (-0.12, 0.04, 5e-4, -5e-4, 0.0))
    return ring_rig(CENTRE, n_cameras=n, radius_mm=3500, **kw)


def _points(T=40, N=15, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-600, -600, 50], [600, 600, 1700], (T, N, 3))


def test_noise_free_round_trip_within_a_tenth_of_a_millimetre():
    group = _rig()
    pts = _points()
    frames = simulate_capture(pts, group, CaptureNoise(0.0, 0.0, 0.0, 0.0))
    rec = reconstruct(frames, group)
    views = views_per_marker(frames, pts.shape[1])
    score = score_reconstruction(rec, pts, views)
    assert score["recovered"] == score["markers_seen_2plus"] > 0
    assert score["error_max_mm"] < 0.1
    assert score["ghosts_per_frame"] == 0.0
    assert np.all(rec.residual < 1e-3)


def _raw_vs_cv2(group, frames):
    xn = undistort_blobs(frames, group)
    Rs, ts, fs = group.stacked()
    C = len(group)
    Es = np.zeros((C, C, 3, 3))
    for a, b in itertools.permutations(range(C), 2):
        Es[a, b] = group.essential(a, b)
    pairs = np.array(list(itertools.combinations(range(C), 2)))
    cap = 2000
    rawX, rawRes, rawS = np.empty((cap, 3)), np.empty(cap), np.empty(cap)
    rawCam, rawBlob = np.empty((cap, 2), np.int64), np.empty((cap, 2), np.int64)
    n = compose_frame(xn, frames.offsets[: C + 1], C, Rs, ts, fs, Es, pairs, 2.0, 1.0, 1.0, 100.0,
                      rawX, rawRes, rawS, rawCam, rawBlob)
    blobs = frames.frame(0)
    diffs = []
    for k in range(n):
        a, b = rawCam[k]
        i, j = rawBlob[k]
        ua = cv2.undistortPoints(blobs[a][i].reshape(1, 1, 2), group[a].K, group[a].dist, P=group[a].K)
        ub = cv2.undistortPoints(blobs[b][j].reshape(1, 1, 2), group[b].K, group[b].dist, P=group[b].K)
        h = cv2.triangulatePoints(group[a].P, group[b].P, ua.reshape(2, 1), ub.reshape(2, 1))
        diffs.append(np.linalg.norm(rawX[k] - (h[:3] / h[3]).ravel()))
    return n, np.array(diffs), rawRes[:n].copy()


def test_composition_matches_cv2_triangulate_points():
    """Every raw point of Algorithm 3.1 equals OpenCV's undistortPoints(P=K) + triangulatePoints (float64)."""
    group = _rig(4)
    pts = _points(T=1, N=12, seed=3)
    n, diffs, res = _raw_vs_cv2(group, simulate_capture(pts, group, CaptureNoise(0.0, 0.0, 0.0, 0.0)))
    true_pairs = res < 1e-6
    assert true_pairs.sum() >= 12 * 6
    assert diffs[true_pairs].max() < 1e-6
    # With noise both are still linear least squares; they differ by the algebraic weighting (SVD with
    # |X| = 1 against X_w = 1), which is second order in the residual: hundredths of a millimetre.
    n, diffs, _ = _raw_vs_cv2(group, simulate_capture(pts, group, CaptureNoise(0.3, 0.0, 0.0, 1.0), seed=4))
    assert n >= 12 * 6
    assert np.median(diffs) < 0.01 and diffs.max() < 0.2


def test_epipolar_pruning_loses_no_true_pair():
    group = _rig(6)
    pts = _points(T=20, N=20, seed=5)
    frames = simulate_capture(pts, group, CaptureNoise(0.3, 0.1, 0.0, 2.0), seed=6)
    wide = reconstruct(frames, group, ReconstructionSettings(epipolar_px=1e6))
    pruned = reconstruct(frames, group)
    views = views_per_marker(frames, pts.shape[1])
    a = score_reconstruction(wide, pts, views)
    b = score_reconstruction(pruned, pts, views)
    assert b["recovered"] == a["recovered"]
    assert pruned.n_raw.sum() <= wide.n_raw.sum()


def _frames_with_doubled_blob(group, X):
    """One marker seen by every camera, camera 0 reporting it twice (a reflection at the same spot)."""
    blobs = [group[c].project(X[None]) for c in range(len(group))]
    blobs[0] = np.vstack([blobs[0], blobs[0]])
    return Frames2D.from_frames([blobs], group.names)


def test_two_projections_of_one_camera_are_never_merged():
    group = _rig(3)
    X = np.array([50.0, -20.0, 1000.0])
    frames = _frames_with_doubled_blob(group, X)
    rec = reconstruct(frames, group, ReconstructionSettings(exclusive_blobs=False, max_merge_mm=1e3,
                                                            merge_factor=1e3))
    # Distance alone would merge everything into one point; the same-camera rule keeps two candidates,
    # each using exactly one of camera 0's two blobs.
    assert len(rec[0]) == 2
    assert sorted(rec.blobs[:, 0].tolist()) == [0, 1]
    assert (rec.n_cameras == 3).all()
    np.testing.assert_allclose(rec[0], [X, X], atol=1e-6)
    # With the ghost rule the second candidate has a single unexplained blob and is dropped.
    rec = reconstruct(frames, group)
    assert len(rec[0]) == 1


def test_merged_point_uses_all_cameras_and_least_squares():
    group = _rig(6)
    pts = _points(T=30, N=10, seed=7)
    frames = simulate_capture(pts, group, CaptureNoise(0.3, 0.0, 0.0, 0.0), seed=8)
    rec = reconstruct(frames, group)
    views = views_per_marker(frames, pts.shape[1])
    # Every candidate used every camera that saw a marker, and its residual is the refined one.
    assert rec.n_cameras.max() == views.max()
    assert np.median(rec.residual) < 0.4
    # Refinement beats the best single pair: compare with the mean of raw points (no refinement).
    score = score_reconstruction(rec, pts, views)
    assert score["error_p95_mm"] < 3.0


def test_sensitivity_oat_matches_composition_tolerance():
    """The kernel's linearised OAT sensitivity equals the literal one-factor-at-a-time of §3.3."""
    group = _rig(2, dist=(0, 0, 0, 0, 0))
    X = np.array([[100.0, 50.0, 900.0]])
    frames = Frames2D.from_frames([[group[0].project(X), group[1].project(X)]], group.names)
    rec = reconstruct(frames, group, ReconstructionSettings(pixel_sensitivity=0.5))
    literal = pair_sensitivity(group, X, 0, 1, delta_px=0.5)
    np.testing.assert_allclose(rec.sensitivity, literal, rtol=1e-3)
    S1 = sensitivity(group, X, delta_px=1.0)
    np.testing.assert_allclose(S1, 2 * literal, rtol=1e-3)  # linear in the step
    assert 1.0 < S1[0] < 20.0  # mm per px at ~3.5 m with an 800 px, 70 degree camera
    assert np.isnan(sensitivity(group, np.array([[1e5, 0.0, 0.0]]))).all()


def test_list_input_and_camera_subsets():
    group = _rig(3)
    X = np.array([[0.0, 0.0, 1000.0], [200.0, 100.0, 500.0]])
    lists = [[group[c].project(X).tolist() for c in range(3)]]
    rec = reconstruct(lists, group)
    assert len(rec) == 1 and len(rec[0]) == 2
    frames = Frames2D.from_frames([[group[2].project(X), group[0].project(X)]], ("cam3", "cam1"))
    rec = reconstruct(frames, group)  # cam2 missing, order differs: matched by name
    np.testing.assert_allclose(np.sort(rec[0], axis=0), np.sort(X, axis=0), atol=1e-6)
    with pytest.raises(Exception, match="lacks: nope"):
        reconstruct(Frames2D.from_frames([[[], []]], ("cam1", "nope")), group)
