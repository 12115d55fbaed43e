"""Temporal consolidation (thesis §6.2; ``mocaplabel label --temporal`` and ``evaluate_temporal``).

Per-frame labels of points that are continuous in time vote: a candidate the ensemble left unlabelled in
one frame inherits the label of its tracklet. Tracklets are anonymous channels broken at gaps when the
input has them (:func:`tracklets_from_channels`), else short chains of mutual nearest neighbours between
consecutive frames within a gate (:func:`tracklets_from_clouds`), for clouds re-shuffled every frame.

A mistake must not propagate: a frame is filled only when the nearest labelled frames of its tracklet on
both sides carry the same marker (at a tracklet's end, when the whole tracklet agrees), so a tracklet whose
votes disagree is split at the change, never forced; a fill never takes a marker already given to another
candidate in that frame, nor one that two tracklets would fill in the same frame, nor one that the frames
spanned by the vote gave to another point (a ghost that follows a marker and was taken for it while it was
hidden); and (``ghost_votes``) a candidate left out of a fully labelled frame votes against being any marker.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def tracklets_from_channels(present: np.ndarray) -> np.ndarray:
    """(T, C) bool of channels present -> (T, C) tracklet id (-1 where absent): a channel's run of frames
    between gaps is one tracklet."""
    t_count, c_count = present.shape
    ids = np.full((t_count, c_count), -1, dtype=np.int64)
    starts = present & ~np.vstack([np.zeros((1, c_count), dtype=bool), present[:-1]])
    run = np.cumsum(starts.T.ravel()).reshape(c_count, t_count).T - 1  # numbered channel by channel
    ids[present] = run[present]
    return ids


def default_gate(rate: float) -> float:
    """Tracklet gate in mm for a frame rate: 20 mm at 300 Hz (walking feet move < 15 mm a frame there),
    scaled by 300 / rate and kept within 10-60 mm so slow captures still chain their frames."""
    return float(np.clip(20.0 * 300.0 / rate, 10.0, 60.0)) if rate > 0 else 20.0


def channels_are_trajectories(points: np.ndarray, gate: float, min_fraction: float = 0.9) -> bool:
    """Whether (T, C, 3) channels are continuous in time (anonymous trajectories), not a cloud re-shuffled
    every frame: at least ``min_fraction`` of a channel's steps between consecutive present frames are
    shorter than ``gate``. Frames re-shuffled at random make most steps jump between markers."""
    if len(points) < 2:
        return False
    step = np.linalg.norm(points[1:] - points[:-1], axis=2)  # NaN where either frame lacks the channel
    both = np.isfinite(step)
    return bool(both.sum()) and float((step[both] < gate).sum() / both.sum()) >= min_fraction


def tracklets_from_trajectories(points: np.ndarray, gate: float | None = None) -> np.ndarray:
    """(T, C, 3) anonymous channels -> (T, C) tracklet ids (-1 where absent): a channel's run between gaps
    is one tracklet; with ``gate``, a step longer than it also starts a new one (a channel that jumped to
    another marker must not carry its votes over)."""
    present = np.isfinite(points).all(axis=2)
    if gate is None or len(points) < 2:
        return tracklets_from_channels(present)
    ids = np.full(present.shape, -1, dtype=np.int64)
    jump = np.vstack([np.ones((1, present.shape[1]), dtype=bool),
                      ~(np.linalg.norm(points[1:] - points[:-1], axis=2) < gate)])
    starts = present & jump
    run = np.cumsum(starts.T.ravel()).reshape(present.shape[1], present.shape[0]).T - 1
    ids[present] = run[present]
    return ids


def tracklets_from_clouds(clouds: Sequence[np.ndarray], gate: float = 20.0) -> list[np.ndarray]:
    """Per frame, (m_t,) tracklet id of each candidate: candidate j at t+1 continues i at t when each is
    the other's nearest neighbour and they lie within ``gate`` (mm); anything else starts a new tracklet."""
    out: list[np.ndarray] = []
    next_id = 0
    prev: np.ndarray | None = None
    for cloud in clouds:
        ids = np.full(len(cloud), -1, dtype=np.int64)
        if prev is not None and len(prev) and len(cloud):
            d = np.linalg.norm(prev[:, None, :] - cloud[None, :, :], axis=2)
            fwd, back = d.argmin(axis=1), d.argmin(axis=0)
            for i, j in enumerate(fwd):
                if back[j] == i and d[i, j] < gate:
                    ids[j] = out[-1][i]
        new = ids < 0
        ids[new] = np.arange(next_id, next_id + new.sum())
        next_id += int(new.sum())
        out.append(ids)
        prev = cloud
    return out


NOT_A_MARKER = -2  # a candidate left out of a frame whose every marker was assigned: a vote for "ghost"


def consolidate(track_ids: Sequence[np.ndarray], assignment: np.ndarray, ghost_votes: bool = False,
                ) -> np.ndarray:
    """(T, n) assignment (candidate per marker, -1 = none) with gaps filled by tracklet votes.

    ``track_ids[t]`` is the tracklet id of each candidate of frame t (as the assignment indexes them).
    With ``ghost_votes``, a candidate left unassigned in a frame where every marker was assigned votes
    "not a marker": a ghost that follows a marker (a persistent wrong match) and was mistaken for it in
    the frames where that marker was hidden then disagrees with itself and is split instead of filled.
    """
    t_count = assignment.shape[0]
    out = assignment.copy()
    # per tracklet: its (frame, candidate) cells in time order and the marker each was given
    cells: dict[int, list[tuple[int, int, int]]] = {}
    for t in range(t_count):
        on = assignment[t] >= 0
        fill = NOT_A_MARKER if ghost_votes and on.all() else -1
        marker_of = np.full(len(track_ids[t]), fill, dtype=np.int64)
        marker_of[assignment[t, on]] = np.flatnonzero(on)
        for c, tid in enumerate(track_ids[t]):
            if tid >= 0:
                cells.setdefault(int(tid), []).append((t, c, int(marker_of[c])))
    fills: dict[tuple[int, int], list[int]] = {}
    for seq in cells.values():
        labels = np.array([mk for _, _, mk in seq])
        known = np.flatnonzero(labels != -1)
        if not len(known) or len(known) == len(seq):
            continue
        whole = np.unique(labels[known])
        frames = np.array([t for t, _, _ in seq])
        own = np.array([c for _, c, _ in seq])
        # elsewhere[i, mk]: in the tracklet's i-th frame, marker mk was given to another candidate
        given = assignment[frames]
        elsewhere = np.cumsum((given >= 0) & (given != own[:, None]), axis=0)
        for k, (t, c, mk) in enumerate(seq):
            if mk != -1:
                continue
            before = known[known < k]
            after = known[known > k]
            if len(before) and len(after):
                if labels[before[-1]] != labels[after[0]]:
                    continue  # disagreement: split here, fill nothing
                vote, lo, hi = labels[before[-1]], before[-1], after[0]
            elif len(whole) == 1:
                vote, lo, hi = whole[0], known[0], known[-1]
                lo, hi = min(lo, k), max(hi, k)
            else:
                continue
            if vote < 0 or elsewhere[hi, vote] - (elsewhere[lo - 1, vote] if lo else 0) > 0:
                continue  # the marker was seen on another point meanwhile: this tracklet is not it
            if out[t, vote] < 0 and c not in out[t]:
                fills.setdefault((t, int(vote)), []).append(c)
    for (t, vote), cands in fills.items():
        if len(cands) == 1:  # two tracklets voting one marker in one frame: ambiguous, neither gets it
            out[t, vote] = cands[0]
    return out
