"""A processed export (Nexus, pyCGM2) holds what the biomechanical model computed beside the markers:
virtual segment points (PELO, LFEA...) and joint centres. They sit on the body, near markers, and are no
candidate for any: ``label_trial`` leaves them out, so such a file labels as its raw capture would."""

from __future__ import annotations

import numpy as np

from mocaplabel.labelling import Labeller
from mocaplabel.markers.auto import computed_channels, model_outputs
from mocaplabel.trial import Trial
from tests.conftest import HELD_OUT_TRIALS, walknorm_trial


def _export(trial: Trial, markers: tuple[str, ...], frames: int) -> tuple[Trial, np.ndarray]:
    """The model's markers as anonymous ``*N`` channels (shuffled) beside the trial's computed channels
    under their own names; the permutation gives each marker's channel."""
    computed = [j for j, x in enumerate(trial.labels) if computed_channels(trial.labels)[j]]
    own = [trial.labels.index(m) for m in markers]
    order = np.random.default_rng(0).permutation(len(own))
    points = np.concatenate([trial.points[:frames, own][:, order], trial.points[:frames, computed]], axis=1)
    labels = tuple(f"*{k}" for k in range(len(own))) + tuple(trial.labels[j] for j in computed)
    return Trial(labels, points, trial.rate, vertical_axis=trial.vertical_axis), np.argsort(order)


def test_computed_channels_are_the_model_outputs_but_not_unnamed_trajectories() -> None:
    labels = ("LASI", "PELO", "PELA", "PELL", "PELP", "LHJC", "*3", "LKNE", "CentreOfMass")
    assert computed_channels(labels).tolist() == [False, True, True, True, True, True, False, False, True]
    assert "*3" in model_outputs(labels)  # ... which `--markers auto` does leave out of a marker model


def test_a_processed_export_labels_its_markers_and_never_a_computed_point(small_model) -> None:
    trial = walknorm_trial(HELD_OUT_TRIALS[1])
    markers = small_model.marker_model.markers
    export, channel_of = _export(trial, markers, 200)
    n_computed = int(computed_channels(export.labels).sum())
    assert n_computed >= 40, "walkNorm exports carry the Plug-in Gait model's outputs"
    labels = Labeller(small_model).label_trial(export)
    on = labels.assignment >= 0
    assert (labels.assignment[on] < len(markers)).all(), "a computed point was given a marker"
    right = labels.assignment == channel_of[None, :]
    assert right[on].all() and on.mean() > 0.9, on.mean()
