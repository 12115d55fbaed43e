"""A marker model from the training trials' own physical markers (``mocaplabel train --markers auto``).

A capture file holds more than markers: Vicon, Nexus and pyCGM2 write the model's outputs as POINT
channels too. Angles, forces, moments and powers are removed by the reader (their C3D groups say what
they are); what is left and is not a marker is named here:
- virtual segment points: a segment's origin and its three axis points, written as a quadruple
  ``<segment>O``, ``<segment>A``, ``<segment>L`` (and ``<segment>P``): PELO/PELA/PELL/PELP,
  LFEO..., ``PELVIS_CGM_2.4O``...;
- joint centres and the centre of mass (``LHJC``, ``RKJC``, ``CentreOfMass``, ``CentreOfMassFloor``);
- unnamed trajectories (``*12``): a capture system's unlabelled points, ghosts among them.
A lab with its own extended marker set trains without writing JSON; the markers every training trial
carries (in at least half of its frames) become the model, in the first trial's channel order.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from ..errors import MarkerModelError
from ..trial import Trial
from . import MarkerModel, _norm

_AXIS_SUFFIXES = ("o", "a", "l")  # P (the fourth point) is not always written
_COMPUTED = re.compile(r"^([lr]?[a-z]*jc|centreofmass\w*|centerofmass\w*|com|comfloor)$")


def model_outputs(labels: Sequence[str]) -> set[str]:
    """The channel names of ``labels`` that a biomechanical model computed (normalised names)."""
    names = {_norm(x) for x in labels}
    out = set()
    for name in names:
        if name.startswith("*") or _COMPUTED.match(name):
            out.add(name)
            continue
        base = name[:-1]
        if len(name) >= 3 and name[-1] in (*_AXIS_SUFFIXES, "p") \
                and all(base + s in names for s in _AXIS_SUFFIXES):
            out.add(name)
    return out


def computed_channels(labels: Sequence[str]) -> np.ndarray:
    """(channels,) bool: the channels a biomechanical model computed (virtual segment points, joint
    centres): never a candidate for a marker, so a processed export labels as its raw capture would.
    Unnamed trajectories (``*12``) are the capture's own points and stay candidates."""
    out = model_outputs(labels)
    return np.array([_norm(x) in out and not x.strip().startswith("*") for x in labels], dtype=bool)


def physical_markers(trial: Trial, min_share: float = 0.5) -> tuple[str, ...]:
    """The trial's physical marker channels (its own spelling), seen in at least ``min_share`` of frames
    and not standing still at one place (a constant channel is a reference point, not a marker)."""
    computed = model_outputs(trial.labels)
    seen = np.isfinite(trial.points).all(axis=2)
    out = []
    for j, label in enumerate(trial.labels):
        if _norm(label) in computed or not label.strip() or seen[:, j].mean() < min_share:
            continue
        pts = trial.points[seen[:, j], j]
        if len(pts) > 1 and np.ptp(pts, axis=0).max() < 1e-6:
            continue
        out.append(label)
    return tuple(out)


def auto_marker_model(trials: Sequence[Trial], name: str | None = None) -> MarkerModel:
    """The marker model of the physical markers every trial of ``trials`` carries.

    Raises MarkerModelError (which the CLI shows as one line) when the trials share fewer than 3."""
    if not trials:
        raise MarkerModelError("--markers auto needs at least one labelled trial")
    per_trial = [physical_markers(t) for t in trials]
    common = set.intersection(*({_norm(m) for m in p} for p in per_trial))
    markers = tuple(m.split(":")[-1].strip() for m in per_trial[0] if _norm(m) in common)
    if len(markers) < 3:
        raise MarkerModelError(
            f"the training trials share {len(markers)} physical marker(s); --markers auto needs 3 or more "
            "(are they labelled? pass a marker model with --markers instead)")
    return MarkerModel(
        name=name or f"auto-{len(markers)}", markers=markers,
        description=f"the {len(markers)} physical markers shared by {len(trials)} training trial(s)")
