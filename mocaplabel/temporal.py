"""Temporal consolidation (thesis §6.2; ``mocaplabel label --temporal`` and ``evaluate_temporal``).

Per-frame labels of points that are continuous in time vote: a candidate the ensemble left unlabelled in
one frame inherits the label of its tracklet. Before that, labels continuity contradicts are withdrawn
(:func:`tracklet_contradictions`, :func:`interpolation_outliers`), and after it, short gaps of a marker
are bridged by the one free point on its own path (:func:`interpolation_fills`); the order and the
options live in :func:`mocaplabel.pipeline.consolidate_trial`.

Tracklets are anonymous channels broken at gaps when the input has them (:func:`tracklets_from_channels`),
else short chains of mutual nearest neighbours between consecutive frames within a gate
(:func:`tracklets_from_clouds`), for clouds re-shuffled every frame.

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


# --- veto: per-frame labels that continuity contradicts ------------------------------------------------


def link_tracklets(points: np.ndarray, track_ids: np.ndarray, rate: float, max_gap: float = 0.02,
                   noise: float = 5.0, accel: float = 60_000.0, exclusion: float = 2.0) -> np.ndarray:
    """(T, C) chain ids: tracklets joined across gaps of up to ``max_gap`` s, and always across one
    missing frame at any rate (a marker hidden for a frame or two breaks its channel), when each end lies
    where the other's constant-velocity extrapolation puts it, within ``noise`` + ``accel`` dt^2 / 2 mm,
    each is the other's first such continuation in time, and neither has another candidate at that gap
    within ``exclusion`` times the tolerance. The veto and the fills then see a marker's whole path, not
    3-4 frame pieces; a link is only ever made where it is unambiguous, so a chain stays one point."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    present = track_ids >= 0
    if not present.any() or rate <= 0:
        return track_ids.copy()
    t_idx, c_idx = np.nonzero(present)
    tid = track_ids[t_idx, c_idx]
    order = np.lexsort((t_idx, tid))
    tid, t_idx, pos = tid[order], t_idx[order], points[t_idx[order], c_idx[order]]
    size = int(tid.max()) + 1
    first = np.searchsorted(tid, np.arange(size), side="left")
    last = np.searchsorted(tid, np.arange(size), side="right") - 1
    alive = np.flatnonzero(last >= first)
    fi, la = first[alive], last[alive]
    second, before_last = np.minimum(fi + 1, la), np.maximum(la - 1, fi)
    span_s = np.maximum(t_idx[second] - t_idx[fi], 1)[:, None]
    span_e = np.maximum(t_idx[la] - t_idx[before_last], 1)[:, None]
    v_start = (pos[second] - pos[fi]) / span_s  # mm per frame (0 for a one-frame tracklet)
    v_end = (pos[la] - pos[before_last]) / span_e
    by_start = np.argsort(t_idx[fi], kind="stable")
    start_sorted = t_idx[fi][by_start]
    pairs_a, pairs_b, gaps = [], [], []
    for gap in range(1, max(1, round(max_gap * rate)) + 2):  # gap 1: consecutive frames
        want = t_idx[la] + gap
        lo, hi = np.searchsorted(start_sorted, want, "left"), np.searchsorted(start_sorted, want, "right")
        count = hi - lo
        a = np.repeat(np.arange(len(alive)), count)
        b = by_start[np.concatenate([np.arange(x, y) for x, y in zip(lo, hi, strict=True)])] if count.sum() \
            else np.zeros(0, dtype=np.int64)
        pairs_a.append(a)
        pairs_b.append(b)
        gaps.append(np.full(len(a), gap))
    a, b, gap = np.concatenate(pairs_a), np.concatenate(pairs_b), np.concatenate(gaps)
    if not len(a):
        return track_ids.copy()
    tol = noise + accel * (gap / rate) ** 2 / 2.0
    # each end predicted from the other's velocity; a one-frame tracklet has none, so the other side's
    # velocity serves both ways (and two one-frame tracklets are compared as if standing still)
    moving_a, moving_b = (la > fi)[a], (la > fi)[b]
    v_a = np.where(moving_a[:, None], v_end[a], v_start[b])
    v_b = np.where(moving_b[:, None], v_start[b], v_end[a])
    err = np.maximum(np.linalg.norm(pos[fi[b]] - (pos[la[a]] + v_a * gap[:, None]), axis=1),
                     np.linalg.norm(pos[la[a]] - (pos[fi[b]] - v_b * gap[:, None]), axis=1))
    # each end takes its nearest-in-time continuation; it must fit, and be the only one at that gap
    # within ``exclusion`` x tolerance (later pieces of the same path are not rivals of the first)
    near = err <= exclusion * tol
    ok = err <= tol
    for own in (a, b):
        first_gap = np.full(len(alive), np.iinfo(np.int64).max)
        np.minimum.at(first_gap, own[near], gap[near])
        at_first = near & (gap == first_gap[own])
        ok &= at_first & (np.bincount(own[at_first], minlength=len(alive))[own] == 1)
    graph = coo_matrix((np.ones(int(ok.sum())), (a[ok], b[ok])), shape=(len(alive), len(alive)))
    _, comp = connected_components(graph, directed=False)
    chain = np.full(size, -1, dtype=np.int64)
    chain[alive] = comp
    out = np.full_like(track_ids, -1)
    out[present] = chain[track_ids[present]]
    return out


def tracklet_contradictions(track_ids: np.ndarray, assignment: np.ndarray, min_share: float = 0.5,
                            min_frames: int = 3, conflict_ratio: float = 5.0) -> np.ndarray:
    """(T, n) bool: per-frame labels a tracklet's own history contradicts (to be declared occluded).

    ``track_ids`` (T, C): tracklet (or chain, :func:`link_tracklets`) of each input channel per frame
    (-1 absent); ``assignment`` (T, n): channel per marker (-1 none). A tracklet is one physical point:
    - *rivals*: two tracklets seen in the same frame cannot both be marker X, so when both carry X
      labels (in any frames), the one with fewer loses them, and the stronger keeps its own only when
      they outnumber the rival's by more than ``conflict_ratio``; else neither is trusted. A ghost that
      follows a marker is taken for it mostly while the marker is hidden, and holds fewer labels than the
      marker's own chain; a marker's long chain keeps its labels when a frame or two gave X to a ghost
      (5: the lowest validation FA whose FO stays <= 3.5 % on both inputs; three draws);
    - *rare label*: it carries X in fewer than ``min_share`` of its frames (when it lives at least
      ``min_frames``): a real marker is labelled in most frames it is seen, a ghost the labeller keeps
      declining (ambiguous with the marker itself) only in the frames where the marker is hidden.
      A tracklet that carries X in at least ``min_frames`` frames and in ``min_share`` of the frames the
      labeller answered (some marker labelled) is not rare: in a whole capture many frames get no
      labelling at all, and counting them withdrew every correct label of a 43-marker trial.
    """
    t_count, n = assignment.shape
    drop = np.zeros((t_count, n), dtype=bool)
    present = track_ids >= 0
    if not present.any():
        return drop
    size = int(track_ids.max()) + 1
    lives = np.bincount(track_ids[present], minlength=size)
    answered = (assignment >= 0).any(axis=1)
    lives_answered = np.bincount(track_ids[present & answered[:, None]], minlength=size)
    safe_ids = np.maximum(track_ids, 0)
    for mk in range(n):
        lab = assignment[:, mk]
        on = np.flatnonzero(lab >= 0)
        if not len(on):
            continue
        owner = np.full(t_count, -1, dtype=np.int64)  # tracklet given X in each frame
        owner[on] = track_ids[on, lab[on]]
        claims = np.bincount(owner[owner >= 0], minlength=size)
        claimant = present & (claims[safe_ids] > 0)
        lost = np.zeros(size, dtype=bool)
        for t in np.flatnonzero(claimant.sum(axis=1) >= 2):
            rivals = np.unique(track_ids[t, claimant[t]])
            rivals = rivals[np.argsort(-claims[rivals], kind="stable")]
            lost[rivals[1:]] = True  # every rival but the strongest
            if claims[rivals[0]] <= conflict_ratio * claims[rivals[1]]:
                lost[rivals[0]] = True
        bad = (owner >= 0) & lost[np.maximum(owner, 0)]
        kept = (owner >= 0) & ~bad
        count = np.bincount(owner[kept], minlength=size)
        rare = (lives >= min_frames) & (count < min_share * lives) \
            & ~((count >= min_frames) & (count >= min_share * lives_answered))
        bad |= kept & rare[np.maximum(owner, 0)]
        drop[:, mk] = bad
    return drop


def interpolation_tolerance(span: np.ndarray | float, rate: float, noise: float = 5.0,
                            accel: float = 60_000.0) -> np.ndarray:
    """mm a point may lie from the straight line between two samples ``span`` frames apart: measurement
    noise plus what an acceleration of ``accel`` mm/s^2 bends the path in that time (a t^2 / 8). The
    defaults hold 99.99 % of linear-interpolation errors of the 12 training subjects' walkNorm markers at
    150 Hz for spans of 2-9 frames (4.0-24.9 mm measured, 6.3-32 mm allowed)."""
    dt = np.asarray(span, dtype=np.float64) / rate
    return noise + accel * dt * dt / 8.0


def interpolation_outliers(points: np.ndarray, assignment: np.ndarray, rate: float, window: float = 0.1,
                           neighbours: int = 3, noise: float = 5.0, accel: float = 60_000.0) -> np.ndarray:
    """(T, n) bool: labels whose point lies off every straight line through two other samples of the same
    marker around it (one of the ``neighbours`` nearest labelled frames before, one after, each within
    ``window`` s). A label with no such pair is not judged. A ghost taken for a hidden marker for a frame
    or two sits tens of mm from where the marker's labelled neighbours put it."""
    t_count, n = assignment.shape
    drop = np.zeros((t_count, n), dtype=bool)
    reach = max(1, round(window * rate))
    for mk in range(n):
        frames = np.flatnonzero(assignment[:, mk] >= 0)
        k = len(frames)
        if k < 3:
            continue
        pos = points[frames, assignment[frames, mk]]
        judged = np.zeros(k, dtype=bool)
        fits = np.zeros(k, dtype=bool)
        at = np.arange(k)
        for back in range(1, neighbours + 1):
            for ahead in range(1, neighbours + 1):
                lo, hi = at - back, at + ahead
                ok = (lo >= 0) & (hi < k)
                i, a, b = at[ok], lo[ok], hi[ok]
                ok2 = (frames[i] - frames[a] <= reach) & (frames[b] - frames[i] <= reach)
                i, a, b = i[ok2], a[ok2], b[ok2]
                w = ((frames[i] - frames[a]) / (frames[b] - frames[a]))[:, None]
                off = np.linalg.norm(pos[i] - (pos[a] + w * (pos[b] - pos[a])), axis=1)
                judged[i] = True
                fits[i] |= off <= interpolation_tolerance(frames[b] - frames[a], rate, noise, accel)
        drop[frames[judged & ~fits], mk] = True
    return drop


def interpolation_fills(points: np.ndarray, assignment: np.ndarray, rate: float, window: float = 0.1,
                        noise: float = 5.0, accel: float = 60_000.0, exclusion: float = 3.0) -> np.ndarray:
    """(T, n) assignment with gaps between two labelled frames of a marker (at most ``window`` s apart,
    and always a single missing frame at any rate) filled by the one free point near the straight line
    between them: within the :func:`interpolation_tolerance` of the span, and no other free point within
    ``exclusion`` times it. Works across tracklet breaks (a channel split at each hidden frame). Two
    markers claiming one point in a frame get neither."""
    out = assignment.copy()
    n = assignment.shape[1]
    present = np.isfinite(points).all(axis=2)
    reach = max(2, round(window * rate))
    claims: dict[tuple[int, int], list[int]] = {}  # (frame, point) -> markers
    for mk in range(n):
        frames = np.flatnonzero(assignment[:, mk] >= 0)
        if len(frames) < 2:
            continue
        span = np.diff(frames)
        for g in np.flatnonzero((span >= 2) & (span <= reach)):
            t1, t2 = frames[g], frames[g + 1]
            p1, p2 = points[t1, assignment[t1, mk]], points[t2, assignment[t2, mk]]
            tol = float(interpolation_tolerance(t2 - t1, rate, noise, accel))
            for t in range(t1 + 1, t2):
                free = present[t].copy()
                free[assignment[t][assignment[t] >= 0]] = False
                cands = np.flatnonzero(free)
                if not len(cands):
                    continue
                d = np.linalg.norm(points[t, cands] - (p1 + (p2 - p1) * (t - t1) / (t2 - t1)), axis=1)
                if (d <= tol).sum() == 1 and (d <= exclusion * tol).sum() == 1:
                    claims.setdefault((t, int(cands[np.argmin(d)])), []).append(mk)
    for (t, c), markers in claims.items():
        if len(markers) == 1:
            out[t, markers[0]] = c
    return out
