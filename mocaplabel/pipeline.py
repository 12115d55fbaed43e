"""Whole files: anonymous candidates in, a labelled C3D out (a :class:`~mocaplabel.labelling.Labeller`
labels them). Shared by the CLI and the workers.

The input's point channels are the candidates of each frame (its names are ignored: a labelled file is
labelled again from scratch). Each input channel that is not given to a marker in some frame keeps its
identity in the output as an extra channel ``*k``, so anonymous trajectories stay continuous.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .cameras import ReconstructionSettings, read_calibration, read_frames2d, reconstruct
from .io import read_trial, write_labelled
from .labelling import Labeller, TrialLabels
from .labelling.labeller import Progress
from .trial import Trial


def labelled_points(trial: Trial, labels: TrialLabels) -> tuple[np.ndarray, np.ndarray]:
    """(labelled (T, n, 3), extra (T, k, 3)): marker channels, and the input channels' leftovers."""
    t_count, n = labels.assignment.shape
    labelled = np.full((t_count, n, 3), np.nan)
    rest = trial.points.copy()
    rows = np.arange(t_count)
    for j in range(n):
        a = labels.assignment[:, j]
        ok = a >= 0
        labelled[rows[ok], j] = trial.points[rows[ok], a[ok]]
        rest[rows[ok], a[ok]] = np.nan
    keep = np.isfinite(rest).all(axis=2).any(axis=0)
    return labelled, rest[:, keep]


def label_file(in_path: str | Path, out_path: str | Path, labeller: Labeller,
               progress: Progress | None = None, trial: Trial | None = None) -> TrialLabels:
    """Read a C3D/TRC (parsed in a child process), label it (``Labeller.label_trial``), write the
    labelled C3D (or TRC, by ``out_path``'s suffix) atomically, with each label's confidence.
    ``trial``: ``in_path`` already read (a caller that chose the model from it reads it once)."""
    trial = read_trial(in_path) if trial is None else trial
    labels = labeller.label_trial(trial, progress)
    labelled, extra = labelled_points(trial, labels)
    write_labelled(
        out_path, marker_names=labeller.markers, labelled=labelled, extra=extra,
        rate=trial.rate, source=in_path, vertical_axis=trial.vertical_axis, confidence=labels.confidence,
    )
    return labels


def reconstructed_trial(
    frames2d_path: str | Path, calibration_path: str | Path, vertical_axis: int = 2
) -> Trial:
    """2D blobs + calibration -> a Trial of anonymous candidate channels (chapter 3 of the thesis)."""
    group = read_calibration(calibration_path)
    frames = read_frames2d(frames2d_path)
    rec = reconstruct(frames, group, ReconstructionSettings())
    points, _residual = rec.padded()
    labels = tuple(f"*{k}" for k in range(points.shape[1]))
    return Trial(labels, points, float(frames.rate), "mm", vertical_axis, str(frames2d_path),
                 {"calibration": str(calibration_path)})


def label_2d_file(frames2d_path: str | Path, calibration_path: str | Path, out_path: str | Path,
                  labeller: Labeller, vertical_axis: int = 2, progress: Progress | None = None,
                  ) -> TrialLabels:
    """2D frames + calibration -> labelled C3D in one call: reconstruct, label, write."""
    trial = reconstructed_trial(frames2d_path, calibration_path, vertical_axis)
    labels = labeller.label_trial(trial, progress)
    labelled, extra = labelled_points(trial, labels)
    write_labelled(out_path, marker_names=labeller.markers, labelled=labelled, extra=extra,
                   rate=trial.rate, source=None, vertical_axis=vertical_axis, confidence=labels.confidence)
    return labels
