"""Which of a motion's marker models a whole capture is for, when the upload does not say.

The production model of a motion labels every upload that names no marker model. A capture system hands
over every marker it sees, so a full-body capture (Plug-in Gait full body, 35-80 points a frame) sent to
a 15-marker production model gets its 15 labelled and nothing else, although the store has a full-body
model. The rule is deliberately plain, from the one thing an anonymous capture shows: how many points its
frames hold. Production keeps the upload unless its frames hold more than ``CAPTURE_RATIO`` times its
markers; then the largest marker model the frames can hold (its required markers at most the median
points a frame, and more than ``CAPTURE_RATIO`` times production's) labels it. Only a much larger set
is picked: a cloud's size cannot tell Helen Hayes (SACR) from Plug-in Gait lower body (both PSIS), nor a
lab's extra wands from ghosts. A lab's own marker model (not built in) is never picked by this rule.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import MarkerModelError
from ..trial import Trial
from . import load_marker_model
from .auto import computed_channels

# as trajectory voting's whole-capture test (labelling.trajectories._CAPTURE_RATIO)
CAPTURE_RATIO = 1.5


def points_per_frame(trial: Trial) -> float:
    """Median points a frame of ``trial`` (frames with none left out; computed channels are no points)."""
    seen = np.isfinite(trial.points).all(axis=2) & ~computed_channels(trial.labels)
    counts = seen.sum(axis=1)
    counts = counts[counts > 0]
    return float(np.median(counts)) if len(counts) else 0.0


def _required(name: str) -> int | None:
    """Required markers of a built-in marker model (optional ones a lab may not use), None otherwise."""
    try:
        mm = load_marker_model(name)
    except MarkerModelError:
        return None
    return mm.n - len(mm.optional)


def choose_marker_model(trial: Trial, production: str, available: Sequence[str]) -> tuple[str, str | None]:
    """(marker model, why or None): ``production`` unless the capture is far larger and a larger
    built-in marker model of ``available`` fits it (module docstring); ``why`` says so in words."""
    size = points_per_frame(trial)
    own = _required(production)
    if own is None or size <= CAPTURE_RATIO * own:
        return production, None
    sizes = {name: _required(name) for name in available}
    fits = [(n, name) for name, n in sizes.items() if n is not None and CAPTURE_RATIO * own < n <= size]
    if not fits:
        return production, None
    n, name = max(fits)
    return name, (f"frames hold {size:.0f} points, more than {production} knows ({own} markers): "
                  f"labelled with {name} ({n} markers)")
