"""`--temporal` on a whole capture never withdraws correct labels en masse.

The case of issue 15: a walkNorm trial's 43 lower-body markers, anonymised, where the labeller answered
only some frames (840 labels, all correct): consolidation withdrew every one of them, because a marker's
trajectory carried its label in under half of the frames it was seen, most of which had no labelling."""

from __future__ import annotations

import numpy as np
import pytest

from mocaplabel.labelling import TrialLabels
from mocaplabel.labelling.consolidate import consolidate_trial
from mocaplabel.markers import load_marker_model
from mocaplabel.markers.auto import physical_markers
from mocaplabel.trial import Trial
from tests.conftest import walknorm_trial

UPPER = {"LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "LBAK", "LSHO", "LELB", "LWRA", "LWRB",
         "LFIN", "RSHO", "RELB", "RWRA", "RWRB", "RFIN"}


def _lower_body_43() -> tuple[Trial, np.ndarray]:
    """(anonymous trial of the 43 lower-body markers in shuffled channels, channel of each HH15 marker)."""
    t = walknorm_trial("walkNorm_NP1002a07.c3d")
    low = [x for x in physical_markers(t) if x not in UPPER]
    assert len(low) == 43
    perm = np.random.default_rng(0).permutation(len(low))
    names = [low[i] for i in perm]
    idx = np.array([t.labels.index(x) for x in names])
    anon = Trial(tuple(f"*{k}" for k in range(len(idx))), t.points[:, idx], t.rate, t.units, t.vertical_axis)
    return anon, np.array([names.index(m) for m in load_marker_model("helen-hayes-15").markers])


@pytest.mark.parametrize("answered_frames", [56, 150])
def test_sparse_correct_labels_survive_and_spread(answered_frames: int) -> None:
    trial, truth = _lower_body_43()
    seen = np.isfinite(trial.points).all(axis=2)
    a = np.full((trial.n_frames, len(truth)), -1)
    frames = np.random.default_rng(1).choice(trial.n_frames, answered_frames, replace=False)
    a[frames] = truth
    a[~seen[:, truth]] = -1
    if answered_frames == 56:
        assert (a >= 0).sum() == 840  # the count
    labels = TrialLabels(load_marker_model("helen-hayes-15").markers, a, np.where(a >= 0, 0.9, 0.0))
    out = consolidate_trial(trial, labels)
    assert out.removed.sum() == 0
    on = out.assignment >= 0
    assert (out.assignment[on] == np.broadcast_to(truth, a.shape)[on]).all()  # nothing wrong added
    assert on.sum() > 0.9 * seen[:, truth].sum()  # the trajectories carry the labels to nearly every frame


def test_a_ghost_taking_a_hidden_marker_is_still_withdrawn() -> None:
    """The rule still does its job inside the capture: LTHI's point also labelled LKNE in a few frames of
    an otherwise correct labelling loses those labels (rivals and rare label)."""
    trial, truth = _lower_body_43()
    seen = np.isfinite(trial.points).all(axis=2)
    a = np.where(seen[:, truth], truth[None], -1)
    mm = load_marker_model("helen-hayes-15")
    knee, thigh = mm.markers.index("LKNE"), mm.markers.index("LTHI")
    wrong = np.arange(10, 400, 40)
    a[wrong, knee] = truth[thigh]
    labels = TrialLabels(mm.markers, a, np.where(a >= 0, 0.9, 0.0))
    out = consolidate_trial(trial, labels, interpolate=False)
    assert (out.assignment[wrong, knee] != truth[thigh]).all()
    assert out.removed.sum() <= 2 * len(wrong)
