"""Labelling by body part: each part's labels put into the whole marker order, conflicts settled.

One occlusion search over the 34-39 markers of Plug-in Gait full body inside a 60-80-point capture does
not finish (benchmarks/results/captures.md: frame-isolated nothing labelled, 4 of 24 vote frames done).
A model by body part (:meth:`~mocaplabel.model.LabellingModel.composite`) holds one ordinary model per
part (pelvis and legs; head, trunk and arms), each labelling its own markers inside the whole cloud, the
rest of the body being markers it does not know. The :class:`~mocaplabel.labelling.Labeller` labels with
every part the same way (frames, sequences, trials, streams) and :func:`merge` joins the answers:

- a marker two parts label (an anchor both hold) keeps the point they agree on; where they differ the
  marker is left unlabelled (a disagreement says one of them is wrong, and which is unknown);
- a point two parts give to different markers: ``"drop"`` (default) leaves both unlabelled,
  ``"confidence"`` keeps the marker with the higher confidence.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

CONFLICTS = ("drop", "confidence")
CONFLICT = "drop"


def merge(n: int, columns: Sequence[np.ndarray], assignments: Sequence[np.ndarray],
          confidences: Sequence[np.ndarray], conflict: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(assignment (F, n), confidence (F, n)) of the parts' answers: part k's (F, n_k) arrays go to
    columns ``columns[k]`` of the whole marker order; assignments index the same points in every part
    (a frame's candidates or a trial's channels), -1 none. ``conflict`` None: :data:`CONFLICT`."""
    conflict = CONFLICT if conflict is None else conflict
    if conflict not in CONFLICTS:
        raise ValueError(f"conflict must be one of {', '.join(CONFLICTS)}, not {conflict!r}")
    n_frames = len(assignments[0]) if assignments else 0
    out = np.full((n_frames, n), -1, dtype=np.int64)
    conf = np.zeros((n_frames, n))
    dead = np.zeros((n_frames, n), dtype=bool)  # an anchor the parts disagree on
    for cols, a, c in zip(columns, assignments, confidences, strict=True):
        cur, cur_c = out[:, cols], conf[:, cols]
        new = a >= 0
        agree = new & (cur == a)
        clash = new & (cur >= 0) & ~agree
        take = new & (cur < 0) & ~dead[:, cols]
        cur = np.where(take, a, np.where(clash, -1, cur))
        cur_c = np.where(take, c, np.where(agree, np.maximum(cur_c, c), np.where(clash, 0.0, cur_c)))
        out[:, cols], conf[:, cols] = cur, cur_c
        dead[:, cols] |= clash
    _settle_points(out, conf, conflict)
    return out, conf


def merge_channel_maps(n: int, columns: Sequence[np.ndarray],
                       maps: Sequence[Sequence[int] | None]) -> np.ndarray:
    """(n,) the parts' channel maps (part k's, in its own order, or None: it did not vote) in the whole
    marker order, -1 unmapped. As :func:`merge` does with labels (``"drop"``), an anchor the parts map
    to different channels, and a channel two markers of different parts claim, are mapped by neither:
    the summary must not claim a channel the labels do not use."""
    out = np.full(n, -1, dtype=np.int64)
    clash = np.zeros(n, dtype=bool)
    for cols, m in zip(columns, maps, strict=True):
        if m is None:
            continue
        new, cur = np.asarray(m, dtype=np.int64), out[cols]
        clash[cols] |= (new >= 0) & (cur >= 0) & (new != cur)
        out[cols] = np.where(cur < 0, new, cur)
    out[clash] = -1
    chans, counts = np.unique(out[out >= 0], return_counts=True)
    out[np.isin(out, chans[counts > 1])] = -1
    return out


def _settle_points(out: np.ndarray, conf: np.ndarray, conflict: str) -> None:
    """In place: a point held by two markers (of two parts) in one frame is settled by ``conflict``."""
    f, m = np.nonzero(out >= 0)
    if not len(f):
        return
    point = out[f, m]
    order = np.lexsort((-conf[f, m], point, f))  # by frame, then point, most confident first
    f, m, point = f[order], m[order], point[order]
    same = (f[1:] == f[:-1]) & (point[1:] == point[:-1])
    if not same.any():
        return
    later = np.r_[False, same]  # not the most confident holder of its point
    if conflict == "drop":
        first = np.r_[same, False] & ~later  # the most confident holder of a shared point
        later |= first
    out[f[later], m[later]] = -1
    conf[f[later], m[later]] = 0.0
