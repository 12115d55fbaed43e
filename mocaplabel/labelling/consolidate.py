"""Temporal consolidation (thesis §6.2) of a trial's per-frame labels; the steps are
:mod:`mocaplabel.temporal`'s, their order and options here."""

from __future__ import annotations

import numpy as np

from ..errors import MocapError
from ..geometry import orient_up, to_canonical
from ..model import LabellingModel
from ..pool import FeaturePool, evaluate_pool
from ..temporal import (
    channels_are_trajectories,
    consolidate,
    default_gate,
    interpolation_fills,
    interpolation_outliers,
    link_tracklets,
    tracklet_contradictions,
    tracklets_from_clouds,
    tracklets_from_trajectories,
)
from ..trial import Trial
from .result import TrialLabels


def consolidate_trial(trial: Trial, labels: TrialLabels, tracklets: str = "auto",
                      gate: float | None = None, model: LabellingModel | None = None, *, veto: bool = True,
                      interpolate: bool = True, min_share: float = 0.5, conflict_ratio: float = 5.0,
                      window: float = 0.05, link_gap: float = 0.02) -> TrialLabels:
    """Temporal consolidation (thesis §6.2) of per-frame ``labels``, in three steps, each measurable alone.

    Tracklets are first joined into chains across gaps of up to ``link_gap`` s where that is unambiguous
    (:func:`mocaplabel.temporal.link_tracklets`; 0: not joined), so a marker hidden now and then keeps
    one identity in time.
    1. ``veto``: a per-frame label continuity contradicts is withdrawn (the veto never relabels; the
       fills below may then give the cell another point, or the point another marker):
       another chain seen in the same frame also carries the marker (the weaker claim goes, and the
       stronger too unless it outnumbers the rival by more than ``conflict_ratio``), or its chain carries it
       in fewer than ``min_share`` of its frames
       (:func:`mocaplabel.temporal.tracklet_contradictions`), or its point lies off every line through
       the marker's labelled neighbours within 0.1 s
       (:func:`mocaplabel.temporal.interpolation_outliers`).
    2. Tracklet fills: a marker left unlabelled in a frame takes its tracklet's label when the tracklet's
       nearest labelled frames on both sides agree (a disagreeing tracklet is split, never forced); a point
       left out of a frame whose every marker was labelled votes "ghost"
       (:func:`mocaplabel.temporal.consolidate`). With ``model``, a fill must also be the only free point
       of its frame that the full solver's classifiers linking the marker to the frame's labelled markers
       accept (:func:`unique_fills`).
    3. ``interpolate``: a gap of at most ``window`` s between two labels of a marker takes the one free
       point near the line between them (:func:`mocaplabel.temporal.interpolation_fills`), across
       tracklet breaks.

    tracklets: "channels" (the input's channels are anonymous trajectories: runs between gaps, broken at
    jumps longer than 3 x gate), "nearest" (mutual nearest neighbours between consecutive frames within
    ``gate``, for clouds re-shuffled every frame) or "auto" (channels when they are continuous in time).
    gate: mm, default from the frame rate (:func:`mocaplabel.temporal.default_gate`). A filled label's
    confidence is the lowest per-frame confidence its tracklet had for that marker (interpolated: the
    lower of its two neighbours'); a withdrawn one has 0."""
    if tracklets not in ("auto", "channels", "nearest"):
        raise MocapError(f"tracklets must be auto, channels or nearest, not {tracklets!r}")
    if not 0.0 <= min_share <= 1.0 or min(window, conflict_ratio, link_gap) < 0:
        raise MocapError(f"min_share must be in [0, 1], window, conflict_ratio and link_gap >= 0, not "
                         f"{min_share!r}, {window!r}, {conflict_ratio!r}, {link_gap!r}")
    gate = float(gate) if gate else default_gate(trial.rate)
    pts = trial.points
    if tracklets == "auto":
        tracklets = "channels" if channels_are_trajectories(pts, gate) else "nearest"
    present = np.isfinite(pts).all(axis=2)
    if tracklets == "channels":
        ids = tracklets_from_trajectories(pts, 3.0 * gate)
    else:
        ids = np.full(present.shape, -1, dtype=np.int64)
        chans = [np.flatnonzero(present[t]) for t in range(trial.n_frames)]
        for t, tid in enumerate(tracklets_from_clouds([pts[t, c] for t, c in enumerate(chans)], gate=gate)):
            ids[t, chans[t]] = tid
    if link_gap > 0:
        ids = link_tracklets(pts, ids, trial.rate, max_gap=link_gap)
    own = labels.assignment.copy()
    if veto:
        own[tracklet_contradictions(ids, own, min_share=min_share, conflict_ratio=conflict_ratio)] = -1
        if trial.rate > 0:
            own[interpolation_outliers(pts, own, trial.rate)] = -1
    out = consolidate(list(ids), own, ghost_votes=True)
    if model is not None:
        unique_fills(trial, model, own, out)
    by_tracklet = (out >= 0) & (own < 0)
    if interpolate and trial.rate > 0 and window > 0:
        out = interpolation_fills(pts, out, trial.rate, window=window)
    filled = (out >= 0) & (own < 0)  # labels consolidation gave (a withdrawn cell may be given again)
    confidence = np.where(own >= 0, labels.confidence, 0.0)
    if by_tracklet.any():
        lowest: dict[tuple[int, int], float] = {}  # (tracklet, marker) -> lowest own confidence
        for t, mk in zip(*np.nonzero(own >= 0), strict=True):
            key = (int(ids[t, own[t, mk]]), int(mk))
            lowest[key] = min(lowest.get(key, 1.0), float(labels.confidence[t, mk]))
        for t, mk in zip(*np.nonzero(by_tracklet), strict=True):
            confidence[t, mk] = lowest.get((int(ids[t, out[t, mk]]), int(mk)), 0.0)
    bridged = filled & ~by_tracklet
    for mk in np.flatnonzero(bridged.any(axis=0)):
        cells = np.flatnonzero(bridged[:, mk])
        known = np.flatnonzero((out[:, mk] >= 0) & ~bridged[:, mk])  # what the gaps were bridged between
        i = np.searchsorted(known, cells)
        before, after = known[np.maximum(i - 1, 0)], known[np.minimum(i, len(known) - 1)]
        confidence[cells, mk] = np.minimum(confidence[before, mk], confidence[after, mk])
    # reported against the frame's own labels: filled = a label it did not have, removed = one it had and
    # lost (withdrawn, or withdrawn and its marker given to another point); a cell withdrawn and given the
    # same point back is neither
    changed = out != labels.assignment
    removed = (labels.assignment >= 0) & changed
    return TrialLabels(labels.markers, out, confidence, filled & changed, tracklets, removed, labels.subject,
                       labels.rate, labels.explanation)


def unique_fills(trial: Trial, model: LabellingModel, own: np.ndarray, out: np.ndarray,
                 min_classifiers: int = 3) -> None:
    """In place: undo each temporal fill of ``out`` (cells where ``own``, the per-frame labels, had none)
    unless its point is the only free point of that frame passing every weak classifier of the model's
    full solver that reads the marker and otherwise only labelled markers (at least ``min_classifiers``).
    A ghost that follows a marker passes as that marker too, so when both are present the fill is
    ambiguous and left out; the frame's own labelling already declined to choose."""
    full = model.solvers[0]
    kinds, idx, lo, hi = full.kinds_, full.idx_, full.lo_, full.hi_
    if not len(idx):
        return
    pool = FeaturePool(kinds, idx)
    n = out.shape[1]
    reads = full.reads_
    vertical = model.marker_model.vertical_axis_for(trial)
    pts = to_canonical(orient_up(trial.points, vertical, int(trial.meta.get("vertical_sign", 1))), vertical)
    present = np.isfinite(pts).all(axis=2)
    for t in np.flatnonzero(((out >= 0) & (own < 0)).any(axis=1)):
        on = out[t] >= 0
        fills = np.flatnonzero(on & (own[t] < 0))
        free = np.setdiff1d(np.flatnonzero(present[t]), out[t, on])
        base = np.full((n, 3), np.nan)
        base[on] = pts[t, out[t, on]]
        for mk in fills:
            others = on.copy()
            others[mk] = False
            usable = reads[mk] & ((reads & ~others[:, None]).sum(axis=0) == 1)  # mk is all it lacks
            if usable.sum() < min_classifiers:
                continue  # too little to judge by: keep the tracklet's vote
            cands = np.concatenate([[out[t, mk]], free])
            lab = np.repeat(base[None], len(cands), axis=0)
            lab[:, mk] = pts[t, cands]
            vals = evaluate_pool(pool, lab)[:, usable]
            ok = ((vals > lo[usable]) & (vals < hi[usable])).all(axis=1)
            if not ok[0] or ok[1:].any():
                out[t, mk] = -1  # undone: no longer context for the frame's later fills, its point free
                on[mk] = False
                base[mk] = np.nan
                free = np.append(free, cands[0])
