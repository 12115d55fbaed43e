"""Whole trials: anonymous candidates in, labelled channels out. Shared by the CLI, workers and services.

The input's point channels are the candidates of each frame (its names are ignored: a labelled file is
labelled again from scratch). Each input channel that is not given to a marker in some frame keeps its
identity in the output as an extra channel ``*k``, so anonymous trajectories stay continuous.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .geometry import orient_up
from .model import LabellingModel
from .trial import MAX_CANDIDATES, Trial

Progress = Callable[[float, str], None]


@dataclass(frozen=True, eq=False)
class TrialLabels:
    """assignment (T, n): input channel given to each model marker, -1 where unlabelled.
    confidence (T, n) in [0, 1]. markers: the model's marker names, in output order.
    temporal (T, n) bool: the label came from temporal consolidation, not from that frame's own labelling
    (None: consolidation was not run); removed (T, n) bool: the frame's own label was lost to
    consolidation, withdrawn because continuity contradicts it (and maybe its marker given to another
    point) (None: not run); tracklets: how tracklets were built ("channels" or "nearest"). subject: the
    subject adaptation's profile summary (None: not run; ``frames`` 0: too few frames, not applied)."""

    markers: tuple[str, ...]
    assignment: np.ndarray
    confidence: np.ndarray
    temporal: np.ndarray | None = None
    tracklets: str | None = None
    removed: np.ndarray | None = None
    subject: dict | None = None
    explanation: tuple[str, ...] = ()  # why coverage is low, plain sentences (mocaplabel.coverage)

    @property
    def coverage(self) -> np.ndarray:
        """(n,) fraction of frames in which each marker was labelled."""
        return (self.assignment >= 0).mean(axis=0) if len(self.assignment) else np.zeros(len(self.markers))

    def summary(self) -> dict:
        labelled = self.assignment >= 0
        out: dict = {
            "frames": int(self.assignment.shape[0]),
            "markers": list(self.markers),
            "coverage": [round(float(c), 4) for c in self.coverage],
            "mean_confidence": [
                round(float(self.confidence[labelled[:, j], j].mean()), 4) if labelled[:, j].any() else 0.0
                for j in range(len(self.markers))
            ],
        }
        out["explanation"] = list(self.explanation)
        if self.subject is not None:
            out["subject_adaptation"] = self.subject
        if self.temporal is not None:
            out["temporal"] = {"tracklets": self.tracklets,
                               "filled": [int(x) for x in self.temporal.sum(axis=0)]}
            if self.removed is not None:
                out["temporal"]["removed"] = [int(x) for x in self.removed.sum(axis=0)]
        return out


def label_trial(trial: Trial, model: LabellingModel, progress: Progress | None = None, *,
                temporal: bool = False, tracklets: str = "auto", gate: float | None = None,
                adapt_subject: bool | None = None) -> TrialLabels:
    """Label every frame of ``trial`` independently (its channels are the anonymous candidates); with
    ``adapt_subject`` (None: the model's rules say), verify them against the trial's own person
    (:mod:`mocaplabel.subject`); with ``temporal``, then fill gaps from tracklet votes
    (:func:`consolidate_trial`). The result says why when coverage is low (:mod:`mocaplabel.coverage`)."""
    labels = _label_trial(trial, model, progress, temporal=temporal, tracklets=tracklets, gate=gate,
                          adapt_subject=adapt_subject)
    from .coverage import explain_coverage

    mm = model.marker_model
    why = explain_coverage(trial, mm, labels.assignment, mm.vertical_axis_for(trial))
    return dataclasses.replace(labels, explanation=tuple(why))


def _label_trial(trial: Trial, model: LabellingModel, progress: Progress | None, *, temporal: bool,
                 tracklets: str, gate: float | None, adapt_subject: bool | None) -> TrialLabels:
    n = model.marker_model.n
    t_count = trial.n_frames
    assignment = np.full((t_count, n), -1, dtype=np.int64)
    confidence = np.zeros((t_count, n))
    seen = np.isfinite(trial.points).all(axis=2)
    step = max(1, t_count // 50)
    vertical = model.marker_model.vertical_axis_for(trial)
    points = orient_up(trial.points, vertical, int(trial.meta.get("vertical_sign", 1)))
    adapt = model.rules.adapt_subject if adapt_subject is None else adapt_subject
    if adapt:
        labels = _label_adapted(trial, model, points, seen, vertical, progress)
        return consolidate_trial(trial, labels, tracklets, gate, model) if temporal else labels
    for t in range(t_count):
        channels = np.flatnonzero(seen[t])
        if 0 < len(channels) <= MAX_CANDIDATES:  # a frame with more points than that is not a body
            res = model.label(points[t, channels], vertical)
            ok = res.assignment >= 0
            assignment[t, ok] = channels[res.assignment[ok]]
            confidence[t] = res.confidence
        if progress and (t % step == 0 or t == t_count - 1):
            progress((t + 1) / t_count, f"frame {t + 1}/{t_count}")
    labels = TrialLabels(model.marker_model.markers, assignment, confidence)
    return consolidate_trial(trial, labels, tracklets, gate, model) if temporal else labels


def _label_adapted(trial: Trial, model: LabellingModel, points: np.ndarray, seen: np.ndarray, vertical: int,
                   progress: Progress | None) -> TrialLabels:
    """label_trial with subject adaptation: every frame's canonical cloud in one batch."""
    from .geometry import to_canonical
    from .subject import label_subject

    chans = [np.flatnonzero(row) if 0 < row.sum() <= MAX_CANDIDATES else np.zeros(0, dtype=np.int64)
             for row in seen]
    offsets = np.zeros(trial.n_frames + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(c) for c in chans])
    clouds = [to_canonical(points[t, c], vertical) for t, c in enumerate(chans)]
    cloud = np.concatenate(clouds) if offsets[-1] else np.zeros((0, 3))
    a, conf, profile = label_subject(model, cloud, offsets, model.rules, progress)
    assignment = np.full_like(a, -1)
    for t, c in enumerate(chans):
        ok = a[t] >= 0
        assignment[t, ok] = c[a[t, ok]]
    summary = profile.summary() if profile is not None else \
        {"frames": 0, "features": len(model.solvers[0].kinds_), "profiled": 0.0}
    return TrialLabels(model.marker_model.markers, assignment, conf, subject=summary)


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
    from .errors import MocapError
    from .temporal import (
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
                       labels.explanation)


def unique_fills(trial: Trial, model: LabellingModel, own: np.ndarray, out: np.ndarray,
                 min_classifiers: int = 3) -> None:
    """In place: undo each temporal fill of ``out`` (cells where ``own``, the per-frame labels, had none)
    unless its point is the only free point of that frame passing every weak classifier of the model's
    full solver that reads the marker and otherwise only labelled markers (at least ``min_classifiers``).
    A ghost that follows a marker passes as that marker too, so when both are present the fill is
    ambiguous and left out; the frame's own labelling already declined to choose."""
    from .geometry import to_canonical
    from .pool import FeaturePool, evaluate_pool

    full = model.solvers[0]
    kinds, idx, lo, hi = (getattr(full, a, None) for a in ("kinds_", "idx_", "lo_", "hi_"))
    if kinds is None or idx is None or not len(idx):
        return
    pool = FeaturePool(kinds, idx)
    n = out.shape[1]
    reads = np.zeros((n, len(idx)), dtype=bool)
    for slot in range(idx.shape[1]):
        reads[idx[:, slot], np.arange(len(idx))] = True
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


def label_file(
    in_path: str | Path, out_path: str | Path, model: LabellingModel, progress: Progress | None = None, *,
    temporal: bool = False, tracklets: str = "auto", gate: float | None = None,
    adapt_subject: bool | None = None,
) -> TrialLabels:
    """Read a C3D/TRC (parsed in a child process), label it (optionally adapted to the subject and with
    temporal consolidation, see :func:`label_trial`), write the labelled C3D atomically."""
    from .io import read_trial, write_labelled_c3d

    trial = read_trial(in_path)
    labels = label_trial(trial, model, progress, temporal=temporal, tracklets=tracklets, gate=gate,
                         adapt_subject=adapt_subject)
    labelled, extra = labelled_points(trial, labels)
    write_labelled_c3d(
        out_path, marker_names=model.marker_model.markers, labelled=labelled, extra=extra,
        rate=trial.rate, source=in_path, vertical_axis=trial.vertical_axis,
    )
    return labels


def reconstructed_trial(
    frames2d_path: str | Path, calibration_path: str | Path, vertical_axis: int = 2
) -> Trial:
    """2D blobs + calibration -> a Trial of anonymous candidate channels (chapter 3 of the thesis)."""
    from .cameras import ReconstructionSettings, read_calibration, read_frames2d, reconstruct

    group = read_calibration(calibration_path)
    frames = read_frames2d(frames2d_path)
    rec = reconstruct(frames, group, ReconstructionSettings())
    points, _residual = rec.padded()
    labels = tuple(f"*{k}" for k in range(points.shape[1]))
    return Trial(labels, points, float(frames.rate), "mm", vertical_axis, str(frames2d_path),
                 {"calibration": str(calibration_path)})


def label_2d_file(
    frames2d_path: str | Path, calibration_path: str | Path, out_path: str | Path, model: LabellingModel,
    vertical_axis: int = 2, progress: Progress | None = None, *, temporal: bool = False,
    tracklets: str = "auto", gate: float | None = None, adapt_subject: bool | None = None,
) -> TrialLabels:
    """2D frames + calibration -> labelled C3D in one call: reconstruct, label, write."""
    from .io import write_labelled_c3d

    trial = reconstructed_trial(frames2d_path, calibration_path, vertical_axis)
    labels = label_trial(trial, model, progress, temporal=temporal, tracklets=tracklets, gate=gate,
                         adapt_subject=adapt_subject)
    labelled, extra = labelled_points(trial, labels)
    write_labelled_c3d(out_path, marker_names=model.marker_model.markers, labelled=labelled, extra=extra,
                       rate=trial.rate, source=None, vertical_axis=vertical_axis)
    return labels
