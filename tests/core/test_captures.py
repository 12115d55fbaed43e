"""Whole captures: the model's markers inside clouds that hold every physical marker of the lab."""

from __future__ import annotations

import numpy as np

from mocaplabel.captures import capture_clouds, capture_frames, other_markers
from mocaplabel.dataset import labelled_frames
from mocaplabel.markers import load_marker_model
from mocaplabel.markers.auto import physical_markers
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, walknorm_trial


def test_capture_clouds_keep_every_physical_marker_and_hide_only_model_markers() -> None:
    trial = walknorm_trial(HELD_OUT_TRIALS[0])
    mm = load_marker_model("helen-hayes-15")
    model_pts, others = capture_frames(trial, mm)
    n_phys = len(physical_markers(trial))
    assert others.shape[1] == n_phys - mm.n  # SACR is in the file: both PSIS are other markers here
    cl = capture_clouds(trial, mm, 0, occlusions=4, ghosts=2, first=50)
    seen_model = np.isfinite(model_pts[:50]).all(axis=2).sum(axis=1)
    seen_other = np.isfinite(others[:50]).all(axis=2).sum(axis=1)
    assert (np.diff(cl.offsets) == seen_model - 4 + seen_other + 2).all()
    assert ((cl.truth >= 0).sum(axis=1) == seen_model - 4).all()
    for f in range(cl.n_frames):  # truth points are the model markers' own positions
        on = cl.truth[f] >= 0
        assert np.allclose(cl.frame(f)[cl.truth[f, on]], model_pts[f, on])


def test_other_markers_align_with_the_training_frames() -> None:
    trials = [walknorm_trial(n) for n in TRAIN_TRIALS[:2]]
    mm = load_marker_model("helen-hayes-15")
    frames, _ = labelled_frames(trials, mm, 8)
    extra = other_markers(trials, mm, 8)
    assert extra.shape[:2] == (len(frames), 80 - 15)  # NP1001: 80 physical markers, the most
    # a real neighbouring marker sits where the file says, never on a model marker
    d = np.linalg.norm(extra[:, :, None] - frames[:, None], axis=3)
    assert np.nanmin(d) > 5.0



def test_mined_clouds_carry_the_other_markers() -> None:
    """What capture mining corrupts: the model's markers hidden and ghosted as before, the trial's other
    markers added as candidates no marker owns."""
    from mocaplabel.corruption import corrupt

    trials = [walknorm_trial(TRAIN_TRIALS[1])]
    mm = load_marker_model("helen-hayes-15")
    frames, _ = labelled_frames(trials, mm, 20)
    extra = other_markers(trials, mm, 20)
    keep = np.isfinite(frames).all(axis=(1, 2))
    frames, extra = frames[keep], extra[keep]
    cl = corrupt(frames, np.random.default_rng(0), n_occluded=2, n_ghosts=1, extra=extra)
    n_extra = np.isfinite(extra).all(axis=2).sum(axis=1)
    assert (np.diff(cl.offsets) == 15 - 2 + 1 + n_extra).all() and n_extra.min() >= 40
    for f in range(cl.n_frames):
        pts = cl.frame(f)
        on = cl.truth[f] >= 0
        assert np.allclose(pts[cl.truth[f, on]], frames[f, on])
        seen = extra[f][np.isfinite(extra[f]).all(axis=1)]
        assert np.isclose(np.linalg.norm(pts[:, None] - seen[None], axis=2).min(axis=0), 0).all()
