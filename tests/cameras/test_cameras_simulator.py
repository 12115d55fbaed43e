"""2D-frame formats, the ring-rig simulator on a real trial, and the triangulate CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from apps.cli import main
from mocaplabel.cameras import (
    CaptureNoise,
    Frames2D,
    frames2d_from_dict,
    read_calibration,
    read_frames2d,
    reconstruct,
    rig_for_trial,
    ring_rig,
    score_reconstruction,
    simulate_capture,
    views_per_marker,
    write_calibration,
    write_frames2d,
)
from mocaplabel.errors import TrialFormatError
from tests.conftest import data_path

PIG_LOWER = ("LASI", "RASI", "LPSI", "RPSI", "LTHI", "RTHI", "LKNE", "RKNE", "LTIB", "RTIB", "LANK", "RANK",
             "LHEE", "RHEE", "LTOE", "RTOE")


def _walk_markers(name: str = "walkNorm_NP1025a16.c3d", frames: slice = slice(None)) -> np.ndarray:
    """(T, 16, 3) mm Plug-in Gait lower-body markers of a real walkNorm trial (Z up), NaN gaps."""
    ezc3d = pytest.importorskip("ezc3d")
    c3d = ezc3d.c3d(str(data_path("gait-walknorm", name)))
    labels = c3d["parameters"]["POINT"]["LABELS"]["value"]
    idx = [labels.index(m) for m in PIG_LOWER]
    pts = c3d["data"]["points"][:3, idx].transpose(2, 1, 0).astype(np.float64)
    pts[c3d["data"]["meta_points"]["residuals"][0, idx].T < 0] = np.nan
    return pts[frames]


def _small_capture(seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform([-400, -400, 100], [400, 400, 1600], (5, 8, 3))
    group = ring_rig(np.array([0.0, 0.0, 900.0]), n_cameras=4)
    return pts, group, simulate_capture(pts, group, CaptureNoise(0.2, 0.1, 0.0, 1.0), rate=150.0, seed=seed)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_frames2d_round_trip(tmp_path, suffix):
    _, _, frames = _small_capture()
    back = read_frames2d(write_frames2d(frames, tmp_path / f"f{suffix}"))
    assert back.cameras == frames.cameras and back.rate == 150.0
    np.testing.assert_array_equal(back.counts, frames.counts)
    np.testing.assert_array_equal(back.xy, frames.xy)
    for t in range(frames.n_frames):
        for a, b in zip(back.frame(t), frames.frame(t), strict=True):
            np.testing.assert_array_equal(a, b)
    if suffix == ".npz":
        np.testing.assert_array_equal(back.truth, frames.truth)


def test_frames2d_rejects_bad_documents():
    doc = {"format": "mocaplabel-frames2d", "version": 1, "cameras": ["a", "b"], "frames": [{"a": [[1, 2]]}]}
    fr = frames2d_from_dict(doc)
    assert fr.counts.tolist() == [[1, 0]]
    for bad, msg in [
        ({**doc, "frames": [{"c": [[1, 2]]}]}, "unknown cameras"),
        ({**doc, "frames": [{"a": [[1, 2, 3]]}]}, "list of \\[x, y\\]"),
        ({**doc, "frames": [{"a": [[1, float("nan")]]}]}, "NaN"),
        ({**doc, "format": "x"}, "format"),
        ({**doc, "version": 2}, "version"),
    ]:
        with pytest.raises(TrialFormatError, match=msg):
            frames2d_from_dict(bad)
    with pytest.raises(TrialFormatError, match="add up"):
        Frames2D(("a",), np.zeros((3, 2)), np.array([[2]]))


def test_simulator_is_seeded_and_anonymous():
    pts, group, a = _small_capture(seed=3)
    b = simulate_capture(pts, group, CaptureNoise(0.2, 0.1, 0.0, 1.0), rate=150.0, seed=3)
    np.testing.assert_array_equal(a.xy, b.xy)
    # Blob order within a camera is shuffled: not sorted by marker index.
    t0 = a.truth[: a.counts[0, 0]]
    assert len(t0) > 3 and not np.all(np.diff(t0[t0 >= 0]) > 0)
    assert (a.truth == -1).any()  # spurious blobs
    cams = a.camera_of_blobs()
    for c, cam in enumerate(group):
        assert (a.xy[cams == c] >= -1).all() and (a.xy[cams == c] <= np.array(cam.size)).all()


def test_rig_geometry():
    group = ring_rig(np.array([500.0, 1000.0, 900.0]), n_cameras=8)
    heights = np.array([c.center[2] for c in group])
    assert heights.min() >= 2200 - 1e-6 and heights.max() <= 2600 + 1e-6
    r = np.array([np.hypot(*(c.center[:2] - [500, 1000])) for c in group])
    np.testing.assert_allclose(r, 4000.0)
    for cam in group:  # the volume centre is in the middle of every image
        centre_px = cam.project(np.array([[500.0, 1000.0, 900.0]]))
        np.testing.assert_allclose(centre_px, [[399.5, 399.5]], atol=1e-6)


def test_real_trial_round_trip_through_the_simulator():
    pts = _walk_markers(frames=slice(0, 200))
    group = rig_for_trial(pts, n_cameras=6)
    clean = simulate_capture(pts, group, CaptureNoise(0.0, 0.0, 0.0, 0.0))
    views = views_per_marker(clean, pts.shape[1])
    score = score_reconstruction(reconstruct(clean, group), pts, views)
    assert score["markers_seen_2plus"] > 0.9 * np.isfinite(pts[..., 0]).sum()
    assert score["recovered"] == score["markers_seen_2plus"]
    assert score["error_max_mm"] < 0.1

    noisy = simulate_capture(pts, group, CaptureNoise(0.3, 0.1, 0.0, 2.0), seed=1)
    views = views_per_marker(noisy, pts.shape[1])
    score = score_reconstruction(reconstruct(noisy, group), pts, views)
    assert score["recovered_pct"] >= 99.5
    assert score["error_median_mm"] < 3.0
    assert score["ghosts_per_frame"] < 1.0


def test_triangulate_cli(tmp_path):
    _, group, frames = _small_capture(seed=5)
    write_calibration(group, tmp_path / "calibration.toml")
    write_frames2d(frames, tmp_path / "frames.json")
    out = tmp_path / "cloud.c3d"
    res = CliRunner().invoke(main, ["triangulate", "--calibration", str(tmp_path / "calibration.toml"),
                                    str(tmp_path / "frames.json"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    report = json.loads(res.output)
    assert report["frames"] == 5 and out.is_file()
    ezc3d = pytest.importorskip("ezc3d")
    c3d = ezc3d.c3d(str(out))
    assert c3d["data"]["points"].shape[2] == 5
    assert c3d["parameters"]["POINT"]["RATE"]["value"][0] == 150.0
    resid = c3d["data"]["meta_points"]["residuals"][0]
    assert (resid[resid >= 0] < 1.0).all()

    bad = CliRunner().invoke(main, ["triangulate", "--calibration", str(tmp_path / "nope.json"),
                                    str(tmp_path / "frames.json"), "-o", str(out)])
    assert bad.exit_code == 2 and "calibration file not found" in bad.output
    assert read_calibration(tmp_path / "calibration.toml").names == group.names
