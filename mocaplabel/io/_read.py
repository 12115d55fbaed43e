"""One entry point for every trial file: the format is taken from the content, not the name."""

from __future__ import annotations

from pathlib import Path

from ..trial import Trial
from ._c3d import read_c3d
from ._sniff import sniff
from ._trc import read_trc


def read_trial(path: Path | str, *, timeout: float = 60.0) -> Trial:
    """Read a C3D or TRC file into a Trial (points in mm, NaN gaps, model outputs removed).

    ``timeout`` bounds the C3D parser child in seconds. Any unreadable, unknown, empty, truncated or
    parser-crashing file raises TrialFormatError with one line naming the file and the problem.

    ``trial.meta`` always holds ``format`` ('c3d' | 'trc'), ``path``, ``units_source`` ('file' |
    'default'), ``vertical_source`` ('file' | 'estimated' for C3D, 'convention' for TRC; 'default', i.e.
    axis 2, only when a C3D is silent and its cloud too degenerate to estimate), ``vertical_sign``
    (-1 for a '-Z' style Y_SCREEN) and ``vertical_estimate`` (the label-free estimate, or None).
    C3D adds ``dropped_model_outputs``, ``groups``, ``first_frame``, ``analog_rate`` and
    ``n_analog_channels``; TRC adds its ``header``. The writer needs only ``path``: it re-reads the
    source for everything it preserves.
    """
    path = Path(path)
    if sniff(path) == "c3d":
        return read_c3d(path, timeout=timeout)
    return read_trc(path)
