"""Low coverage is explained in plain sentences, computed once in the core and carried by the summary."""

from __future__ import annotations

import dataclasses

import numpy as np

from mocaplabel.coverage import explain_coverage, looks_vertical
from mocaplabel.io import read_trial
from mocaplabel.labelling import Labeller
from mocaplabel.markers import load_marker_model
from mocaplabel.markers.auto import computed_channels
from mocaplabel.trial import Trial
from tests.conftest import HELD_OUT_TRIALS, data_path, walknorm_trial


def _held_out(frames: int = 60) -> Trial:
    t = walknorm_trial(HELD_OUT_TRIALS[0])
    return dataclasses.replace(t, points=t.points[:frames])


def _model_channels(t: Trial, swap_up: bool = False) -> Trial:
    mm = load_marker_model("helen-hayes-15")
    pts = t.points[:, [t.labels.index(m) for m in mm.markers]]
    return dataclasses.replace(t, labels=mm.markers, points=pts[:, :, [0, 2, 1]] if swap_up else pts)


def test_raw_export_says_the_frames_hold_far_more_points_than_the_model_knows(small_model) -> None:
    """The raw walkNorm export (156 channels seen a frame: 80 markers and 76 segment points, PELO...)
    through the small 15-marker full-solver model: nothing is labelled, and the summary says why, counting
    the 80 candidates label_trial saw (segment points are never candidates)."""
    labels = Labeller(small_model).label_trial(_held_out())
    assert labels.coverage.mean() < 0.2
    why = labels.summary()["explanation"]
    assert any("frames hold 80 points while the model knows 15 markers" in s for s in why), why
    assert not any("vertical" in s for s in why)  # the file's Z is up, and it looks it


def test_good_coverage_needs_no_explanation(small_model) -> None:
    labels = Labeller(small_model).label_trial(_model_channels(_held_out()))
    assert labels.coverage.mean() > 0.9 and labels.summary()["explanation"] == []


def test_a_capture_with_y_up_read_as_z_up_is_named(small_model) -> None:
    trial = _model_channels(_held_out(), swap_up=True)
    assert looks_vertical(trial.points) == 1
    labels = Labeller(small_model).label_trial(trial)
    assert labels.coverage.mean() < 0.2
    assert "the capture's vertical axis looks like Y, but it is read as Z" in " ".join(labels.explanation)
    # the same sentences straight from the core function
    assert list(labels.explanation) == explain_coverage(trial, small_model.marker_model, labels.assignment)


def test_a_processed_export_counts_its_markers_not_its_computed_channels() -> None:
    """pyCGM2's processed export shows 94 points a frame: 28 markers and 66 computed points (PELO...,
    PELVIS_CGM_2.4O...). label_trial never offers the computed ones, so the sentence names 28 points, not
    94: 28 is the clinic's larger marker set, which is what the sentence blames."""
    trial = read_trial(data_path("gait-other-labs", "pyCGM2_lower_limb_CGM24_Walking01.c3d"))
    seen = np.isfinite(trial.points).all(axis=2)
    computed = computed_channels(trial.labels)
    assert np.median(seen.sum(axis=1)) == 94 and np.median((seen & computed).sum(axis=1)) == 66
    mm = load_marker_model("helen-hayes-15")
    assignment = np.full((trial.n_frames, 15), -1)
    worn = [j for j, m in enumerate(mm.markers) if m in trial.labels][:8]  # half labelled, by the names
    for j in worn:
        assignment[:, j] = trial.labels.index(mm.markers[j])
    why = explain_coverage(trial, mm, assignment)
    assert "frames hold 28 points while the model knows 15 markers" in " ".join(why), why
