"""Trajectory voting (issue 15): the 15-marker model labels its markers inside a whole capture.

A held-out subject's walkNorm trial with every physical marker anonymised (75-78 points a frame, 60+ of
them markers the model does not know) goes through the one Labeller's trial method as an upload does;
the model is the small test model with a verifier and a subject prior (as tests/core/test_subject.py
builds it). Per frame such clouds hold thousands of complete labellings; the trial's channels decide
(:mod:`mocaplabel.labelling.trajectories`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.captures import capture_clouds
from mocaplabel.evaluation import score
from mocaplabel.io import read_trial
from mocaplabel.labelling import Labeller
from mocaplabel.labelling.trajectories import voting_pays
from mocaplabel.markers import load_marker_model
from mocaplabel.markers.auto import physical_markers
from mocaplabel.trial import Trial
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, complete_frames, data_path
from tests.support.occlusion_models import make_occlusion_capable

FRAMES = 300


@pytest.fixture(scope="module")
def model(small_model_path: Path):
    """The small model with pair classifiers, a verifier and a subject prior, the occlusion search on
    (thresholds of tests/core/test_subject.py)."""
    m = model_io.load(small_model_path)
    frames, groups = complete_frames(TRAIN_TRIALS, 4)
    return make_occlusion_capable(m, frames, groups)


def _anonymous_capture(name: str, frames: int) -> tuple[Trial, np.ndarray]:
    """(the first ``frames`` of trial ``name`` with every physical marker in a shuffled ``*N`` channel,
    the channel of each Helen Hayes marker)."""
    t = read_trial(data_path("gait-walknorm", name))
    names = list(physical_markers(t))
    perm = np.random.default_rng(0).permutation(len(names))
    names = [names[i] for i in perm]
    idx = np.array([t.labels.index(x) for x in names])
    anon = Trial(tuple(f"*{k}" for k in range(len(idx))), t.points[:frames, idx], t.rate, t.units,
                 t.vertical_axis)
    return anon, np.array([names.index(m) for m in load_marker_model("helen-hayes-15").markers])


def test_the_subset_model_labels_its_markers_inside_a_whole_upload(model) -> None:
    trial, truth = _anonymous_capture(HELD_OUT_TRIALS[0], FRAMES)
    assert trial.points.shape[1] >= 70  # the whole capture, not the model's 15
    labels = Labeller(model).label_trial(trial)
    a = labels.assignment
    seen = np.isfinite(trial.points[:, truth]).all(axis=2)
    on = a >= 0
    assert (a[on] == np.broadcast_to(truth, a.shape)[on]).all()  # no wrong label
    assert on.sum() >= 0.6 * seen.sum()  # measured: 80 % (12 of 15 markers' channels found)
    assert labels.subject is not None and labels.subject["vote_frames"] > 0


def test_hidden_markers_and_ghosts_in_kept_channels(model) -> None:
    """4 of the model's markers hidden a frame (gaps in their channels) and 2 ghosts a frame."""
    cl = capture_clouds(read_trial(data_path("gait-walknorm", HELD_OUT_TRIALS[1])), model.marker_model, 0,
                        occlusions=4, ghosts=2, first=FRAMES)
    labeller = Labeller(model)
    assert voting_pays(model, cl.offsets, labeller.rules)
    a, _, summary = labeller.label_sequence(cl.points, cl.offsets, channels=cl.channels)
    counts = score(a, cl.truth)["total"]
    assert counts["wrong"] == 0
    assert counts["correct"] >= 0.6 * counts["present"]  # measured: 72 %
    assert summary["mapped_markers"] >= 9  # measured: 11


def test_clouds_of_the_models_size_keep_the_per_frame_strategy(model) -> None:
    """Voting is for whole captures: 15 markers and 2 ghosts a frame stay with the per-frame search."""
    from mocaplabel.evaluation import make_clouds

    frames, _ = complete_frames(HELD_OUT_TRIALS, 8)
    cl = make_clouds(frames, occlusions=4, ghosts=2, seed=0)
    assert not voting_pays(model, cl.offsets, model.rules)


def test_a_capture_no_vote_frame_can_vote_on_falls_back_to_the_per_frame_answer(model, monkeypatch) -> None:
    """Every vote search out of nodes (a capture harder than the budget): no channel map, the trial is
    labelled per frame with adaptation instead, and nothing crashes."""
    from mocaplabel.labelling import trajectories

    real = trajectories.channel_votes
    monkeypatch.setattr(trajectories, "channel_votes", lambda *a, **k: real(*a, **{**k, "nodes": 1}))
    cl = capture_clouds(read_trial(data_path("gait-walknorm", HELD_OUT_TRIALS[1])), model.marker_model, 0,
                        occlusions=4, ghosts=2, first=60)
    a, _, summary = Labeller(model).label_sequence(cl.points, cl.offsets, channels=cl.channels)
    assert a.shape == (60, model.marker_model.n) and "vote_frames" not in summary
    assert score(a, cl.truth)["total"]["wrong"] == 0


def test_pinned_and_checked_rounds_map_channels_the_first_vote_left_open(model) -> None:
    """After the first channel map, the vote frames searched again with the mapped markers pinned, and
    the channels the vote cannot choose between tried through the frames' checks, map more of the
    model's markers (the first vote leaves knees and feet open beside the thigh cluster and the foot
    model), every one on its own channel (in these clouds marker m's channel is m)."""
    from mocaplabel.labelling.trajectories import label_trajectories

    cl = capture_clouds(read_trial(data_path("gait-walknorm", HELD_OUT_TRIALS[0])), model.marker_model, 0,
                        occlusions=4, ghosts=2, first=FRAMES)
    rules = Labeller(model).rules
    a, _, _, summary = label_trajectories(model, cl.points, cl.offsets, cl.channels, rules)
    cmap = np.array(summary["channel_map"])
    assert ((cmap == np.arange(len(cmap))) | (cmap < 0)).all()  # no wrong channel
    assert summary["mapped_markers"] > summary["first_round_markers"]  # measured: 7 against 6 (LKNE)
    counts = score(a, cl.truth)["total"]
    assert counts["wrong"] == 0  # measured: 1,544 of 3,300 present right (first vote alone: 1,325)


def test_a_capture_the_vote_cannot_settle_is_given_up_after_one_batch() -> None:
    """Corpus sample_34 (64 points a frame, not gait) with the shipped plug-in-gait-39's lower body:
    every vote frame's exhaustive search runs out of its 2 M nodes. The vote gives up after its first
    batch of frames spread over the trial instead of searching all 24, and the trial comes back
    unlabelled with the reason, not searched frame by frame (before, that fallback searched all 4,921
    frames and labelled none of them), once the per-frame search has labelled nothing in 48 other frames
    spread over the trial. A capture the per-frame search does label is never given up: a walkNorm
    full capture's frames get labels from it."""
    from mocaplabel.labelling import trajectories

    shipped = model_io.load(Path(__file__).resolve().parents[2] / "mocaplabel" / "data"
                            / "gait-plug-in-gait-39.model")
    lower = next(p for p in shipped.parts if p.marker_model.name.endswith("lower"))
    labels = Labeller(lower).label_trial(read_trial(data_path("c3d-corpus", "sample_34__AlbertoREAL.c3d")))
    subject = labels.subject
    assert subject is not None and subject["vote_frames"] == 0
    assert subject["vote_searched"] == trajectories._VOTE_BATCH < trajectories._VOTE_FRAMES
    assert subject["vote_cut_short"] == subject["vote_searched"]
    assert "cut short" in subject["gave_up"]
    assert (labels.assignment < 0).all()
    assert any("the search gave up on this capture" in w for w in labels.explanation), labels.explanation
    cl = capture_clouds(read_trial(data_path("gait-walknorm", HELD_OUT_TRIALS[0])),
                        shipped.parts[0].marker_model, 0, occlusions=4, ghosts=2, first=FRAMES)
    rules = Labeller(shipped.parts[0]).settings
    assert trajectories.labels_per_frame(shipped.parts[0], cl.points, cl.offsets, rules.rules,
                                         rules.node_budget) > 0
