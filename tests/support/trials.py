"""Real trials as a capture would arrive: anonymous channels, everything else of the file kept."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mocaplabel.io import read_trial, write_labelled
from tests.conftest import HELD_OUT_TRIALS, data_path


def anonymous_walknorm(folder: Path, markers: Sequence[str], name: str = HELD_OUT_TRIALS[0]) -> Path:
    """walkNorm trial ``name`` with only ``markers``, as anonymous channels ``*0..``; its analogs, force
    plates, events and other groups kept. Written to ``folder/<name>``."""
    src = data_path("gait-walknorm", name)
    trial = read_trial(src)
    points = trial.points[:, [trial.labels.index(m) for m in markers]]
    out = folder / name
    write_labelled(out, marker_names=[], labelled=points[:, :0], extra=points, rate=trial.rate, source=src,
                   vertical_axis=trial.vertical_axis)
    return out
