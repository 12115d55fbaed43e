"""Why a labelling covers little of a trial, in plain sentences a clinician can act on.

Computed once here from the trial, the marker model and the labels, and carried in the result summary
(``TrialLabels.summary()["explanation"]``), so the CLI summary, the job result and the report say the
same thing. Each sentence names a cause the data shows, never a guess about the software.
"""

from __future__ import annotations

import numpy as np

from .markers import MarkerModel
from .markers.auto import computed_channels
from .trial import Trial

LOW_COVERAGE = 0.8  # below this share of marker-frames labelled, the result says why
_AXES = "XYZ"
_PELVIS = ("LASI", "RASI", "SACR", "LPSI", "RPSI")


def looks_vertical(points: np.ndarray) -> int | None:
    """The axis the body is tallest along (median per-frame 5-95 % extent, so a stray reflection across
    the room does not count), or None without 5 points a frame or a clear winner: a standing or walking
    person is taller than wide or deep, whatever the file's axes say."""
    seen = np.isfinite(points).all(axis=2)
    frames = [t for t in range(0, len(points), max(1, len(points) // 100)) if seen[t].sum() >= 5]
    extents = [np.subtract(*np.percentile(points[t, seen[t]], [95, 5], axis=0)) for t in frames]
    if not extents:
        return None
    ext = np.median(extents, axis=0)
    top = int(np.argmax(ext))
    return top if ext[top] > 1.3 * np.sort(ext)[-2] else None


def explain_coverage(trial: Trial, marker_model: MarkerModel, assignment: np.ndarray,
                     vertical_axis: int | None = None, threshold: float = LOW_COVERAGE) -> list[str]:
    """Sentences on why ``assignment`` (T, n: input channel per model marker, -1 none) labels less than
    ``threshold`` of the marker-frames of ``trial``; empty when coverage is fine."""
    n_frames, n = assignment.shape
    if n_frames == 0:
        return ["the trial holds no frames"]
    labelled = assignment >= 0
    coverage = float(labelled.mean())
    if coverage >= threshold:
        return []
    out = [f"{100 * coverage:.0f} % of the model's marker positions were labelled"]
    # the candidates label_trial saw: a processed export's computed channels (PELO, LKJC...) are none,
    # so counting them would blame 'markers of a larger set or ghosts' for points nobody labels
    seen = np.isfinite(trial.points).all(axis=2) & ~computed_channels(trial.labels)
    counts = seen.sum(axis=1)
    empty = float((counts == 0).mean())
    if empty > 0.05:
        out.append(f"{100 * empty:.0f} % of frames hold no points at all")
    busy = counts[counts > 0]
    if len(busy):
        median = int(np.median(busy))
        if median > 1.5 * n:
            out.append(f"frames hold {median} points while the model knows {n} markers: the other points "
                       "are markers of a larger set or ghosts, which makes each marker harder to single out")
        elif median < n:
            out.append(f"frames hold {median} points while the model knows {n} markers: many markers are "
                       "hidden or not worn")
    nothing = (~labelled.any(axis=1)) & (counts > 0)
    if nothing.mean() > 0.05:
        pelvis = [m for m in marker_model.markers if m in _PELVIS]
        why = f" (not even the pelvis, {', '.join(pelvis)}, was found)" if pelvis else ""
        out.append(f"{100 * nothing.mean():.0f} % of frames with points had no labelling at all{why}")
    never = [m for m, on in zip(marker_model.markers, labelled.any(axis=0), strict=True) if not on]
    if never and len(never) < n:
        out.append(f"never labelled: {', '.join(never)}")
    up = looks_vertical(trial.points)
    used = trial.vertical_axis if vertical_axis is None else vertical_axis
    if up is not None and up != used:
        out.append(f"the capture's vertical axis looks like {_AXES[up]}, but it is read as {_AXES[used]} "
                   "(check the file's axes, or pin 'vertical' in the marker model)")
    return out
