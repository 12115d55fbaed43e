"""From labelled trials to training frames: marker-model extraction, canonical axes, subject groups.

Subjects, not frames, are the unit of generalisation: every split and every margin is by subject id.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .geometry import to_canonical
from .markers import MarkerModel
from .trial import Trial

_SUBJECT = re.compile(r"(NP\d{4}|RBDS\d{3})", re.IGNORECASE)


def subject_id(trial: Trial) -> str:
    """Subject of a trial: ``meta['subject']``, else an id in the file name (walkNorm NP10xx, RBDSxxx),
    else the file stem (one trial = one subject, the cautious assumption)."""
    if trial.meta.get("subject"):
        return str(trial.meta["subject"])
    name = Path(trial.source or "trial").name
    m = _SUBJECT.search(name)
    return m.group(1).upper() if m else Path(name).stem


def labelled_frames(
    trials: Sequence[Trial], marker_model: MarkerModel, step: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Canonical labelled frames (F, n, 3) of every ``step``-th frame, and their subject ids (F,).

    Frames keep NaN for markers missing in that frame; solvers drop the frames they cannot use.
    """
    frames, groups = [], []
    for trial in trials:
        pts, vertical = marker_model.extract(trial)
        pts = to_canonical(pts[::step], vertical)
        frames.append(pts)
        groups.extend([subject_id(trial)] * len(pts))
    if not frames:
        return np.zeros((0, marker_model.n, 3)), np.zeros(0, dtype=object)
    return np.concatenate(frames), np.array(groups)
