"""Temporal consolidation on a real walkNorm trajectory, clouds re-shuffled every frame."""

from __future__ import annotations

import numpy as np

from mocaplabel.corruption import corrupt
from mocaplabel.temporal import consolidate, tracklets_from_channels, tracklets_from_clouds
from tests.conftest import data_path


def _clouds():
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    frames, _ = labelled_frames([read_trial(data_path("gait-walknorm", "walkNorm_NP1003a09.c3d"))], mm, 1)
    return corrupt(frames[:300], np.random.default_rng(0), n_occluded=2, n_ghosts=2)


def test_gaps_are_filled_from_agreeing_neighbours_and_mistakes_do_not_spread() -> None:
    cl = _clouds()
    rng = np.random.default_rng(1)
    per_frame = cl.truth.copy()
    per_frame[rng.random(per_frame.shape) < 0.4] = -1  # the ensemble left 40 % unlabelled
    wrong_at = (150, 3)
    per_frame[wrong_at] = (cl.truth[wrong_at] + 1) % len(cl.frame(150))  # and made one mistake
    ids = tracklets_from_clouds([cl.frame(f) for f in range(cl.n_frames)], gate=20.0)
    out = consolidate(ids, per_frame)
    filled = (per_frame < 0) & (out >= 0)
    gaps = (per_frame < 0) & (cl.truth >= 0)
    assert filled.sum() > 0.5 * gaps.sum()
    assert (out[filled] == cl.truth[filled]).mean() > 0.995
    # a frame's own answer is never overridden, and the one mistake is not spread along its tracklet
    assert (out[per_frame >= 0] == per_frame[per_frame >= 0]).all()
    assert (out[filled] != cl.truth[filled]).sum() <= 2


def test_channel_tracklets_break_at_gaps() -> None:
    present = np.array([[1, 1], [1, 0], [0, 1], [1, 1]], dtype=bool)
    ids = tracklets_from_channels(present)
    assert ids[0, 0] == ids[1, 0] != ids[3, 0] and ids[2, 0] == -1
    assert ids[0, 1] != ids[2, 1] == ids[3, 1]
