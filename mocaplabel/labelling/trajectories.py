"""Trajectory voting: which anonymous channel of a whole capture is which model marker, decided by the trial.

Inside a full capture (75-78 points a frame, 60+ of them markers the model does not know) one frame cannot
tell a model marker from the cluster or foot-model marker 30-50 mm beside it on a new person: a median
12,000 complete labellings pass every weak classifier (``benchmarks/results/captures.md``). A capture
system keeps each point in its own ``*N`` channel across frames, and a channel is one physical marker for
as long as it lasts, so the trial decides what the frame cannot:

1. *Votes.* A few frames spread over the trial are searched exhaustively (every maximal labelling, within
   a bounded count and node budget; a frame cut short does not vote); each frame's most typical
   labellings (the covariance score, :func:`mocaplabel.occluded.typicality_many`) vote, by rank, for the
   channel each marker takes. The frames are searched in batches spread over the trial: when no frame
   of the first batch can vote and the per-frame search labels nothing in other frames spread over the
   trial either, the vote gives up, and once a batch leaves a complete channel map unchanged the rest is
   not searched.
2. *The channel map* (:meth:`ChannelVotes.channel_map`), in rounds: a marker is given the channel that
   carries it in at least ``min_share`` of the vote frames that hold that channel, when it leads every
   close rival channel by ``min_lead`` in the frames that hold both (where the model marker is hidden a
   neighbouring real marker stands in for it in every maximal labelling, which is no vote against it);
   the markers so fixed narrow the next round's labellings for the rest.
3. *Frames* (:func:`label_by_channels`): each marker takes its channel's point in every frame that holds
   it; the frame's weak classifiers, the cross-subject verifier and the person's own profile (subject
   adaptation's two passes) still check each label.
4. *The audit* (:func:`label_audited`): a channel that fails those checks in more than 20 % of the frames
   that hold it was the wrong one; it is withdrawn, that pair banned, and the map voted again.
5. *Pinned rounds*: the vote frames searched again with the mapped markers pinned to their channels'
   points (:func:`mocaplabel.occluded.solve_occluded_many` ``pins``; 7 ms a frame against 200 ms free)
   vote for the rest; where the vote still cannot choose (on a new person the geometry prefers the thigh
   cluster's distal marker to the knee in most frames), :func:`checked_map` tries each marker's
   best-voted channels through the frames' checks and takes the one that alone passes. Each round is
   audited; rounds repeat while markers are added.

Tuned on validation subjects (NP1010a15, NP1023a03, NP1025a16; seeds 0-2, 4 hidden + 2 ghosts):
``min_share`` 0.5, ``min_lead`` 0.4 gave 87 channels right and none wrong before the audit (0.3: 95 and
10 wrong). Memory is bounded by ``_VOTE_FRAMES`` x ``_KEEP`` x n. With markers hidden the vote searches
are most of the time, over half of it in frames cut short at ``_VOTE_NODES`` (finished frames need up to
1.99 M nodes; a 1 M cap lost markers on validation); on a clean capture the checks take longer than the
searches (``benchmarks/results/captures.md``, session 4).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..model import LabellingModel, LabellingRules
from ..occluded import occluded_labellings, solve_occluded_many, typicality_many
from ..pool import FeaturePool, evaluate_pool
from ..solver import NODE_BUDGET, Solver
from ..subject import SubjectProfile, adapted_deviations, fit_profile
from ..verify import cross_deviations, marker_deviations
from .matrix import trusted_rates
from .subject import SubjectPasses

# vote frames per trial, labellings kept per vote frame, search nodes per vote frame, voters per frame
_VOTE_FRAMES = 24
_VOTE_LABELLINGS = 32768
_VOTE_NODES = 2_000_000
_VOTERS = 20
# vote frames of each pinned round (mapped markers pinned: a far smaller search per frame)
_PINNED_FRAMES = 24
# the free vote is searched in batches of this many frames, each batch spread over the whole trial; it
# stops once a batch leaves a channel map that gives every marker a channel as it was, and gives up when
# no frame of the first batch could vote (every search cut short or empty: a capture the vote cannot
# settle; sample_34 of the corpus, 64 points, spent 2 M nodes on each of 24 frames for nothing). Stopping
# on an unchanged map that leaves markers open lost a marker on NP1027a18 (validation; 10 mapped at 16
# frames against 11 at 24), so an open map always takes every vote frame.
_VOTE_BATCH = 8
# ... but only when the per-frame search labels nothing in this many frames spread over the trial either
# (labels_per_frame: sample_34's lower part, 48 frames in about 1 s)
_PROBE_FRAMES = 48
# checked_map: channels tried per unmapped marker, their least vote share, frames the checks run on
_CANDIDATES = 3
_MIN_CANDIDATE = 0.15
_CHECK_FRAMES = 120
# checked_map: a candidate passes when it keeps its label in this share of the frames holding it and
# costs no mapped marker more than _CHECK_COST of its kept share (validation: the true channels keep
# 0.97-1.00 and cost <= 0.02; the foot model's markers for a toe 0.83-1.00 and cost up to 0.19)
_CHECK_KEPT = 0.95
_CHECK_COST = 0.05
# labellings kept per vote frame (most typical first) for the later rounds' votes
_KEEP = 4096
# with rank_by="verifier-mean"/"verifier-max": this many of the most typical labellings re-ranked by the
# verifier (measured on NP1023a03: no better than typicality, so off by default)
_RERANK = 256
# a channel is mapped only when seen in at least this share of the vote frames
_MIN_SEEN = 0.25
# a mapped channel must pass its frames' checks in at least this share of the frames it is seen in
_MIN_KEPT = 0.8
# clouds of more than this many times the model's markers are whole captures (see voting_pays)
_CAPTURE_RATIO = 1.5


@dataclass(frozen=True, eq=False)
class ChannelVotes:
    """The vote frames of one trial: ``channels`` (C,) the trial's channel ids; per vote frame,
    ``labellings[i]`` (k, n) its maximal labellings as channel columns (index into ``channels``, -1
    hidden), most typical first, and ``present[i]`` (C,) the channels it holds."""

    channels: np.ndarray
    labellings: list[np.ndarray]
    present: np.ndarray
    voters: int = _VOTERS
    searched: int = 0  # vote frames searched, of them cut short (out of nodes or room)
    cut_short: int = 0
    gave_up: bool = False  # the first batch held no frame that could vote (channel_votes)
    nodes: int = _VOTE_NODES  # the search budget of each vote frame

    @property
    def frames(self) -> int:
        return len(self.labellings)

    def tally(self, fixed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(votes (V, n, C), seen (V, C)) per voting frame: each frame's ``voters`` most typical
        labellings that give every ``fixed`` marker (column, -1 none) its own channel where the frame
        holds it vote, by rank (weight voters - rank, a frame's weights summing to 1); ``seen``: the
        channels each voting frame holds. A frame with no such labelling does not vote."""
        n = self.labellings[0].shape[1] if self.labellings else 0
        votes, seen = [], []
        for labs, here in zip(self.labellings, self.present, strict=True):
            if fixed is not None:
                pin = np.flatnonzero((fixed >= 0) & here[np.maximum(fixed, 0)])
                labs = labs[(labs[:, pin] == fixed[pin]).all(axis=1)]
            top = labs[: self.voters]
            if not len(top):
                continue
            weight = (len(top) - np.arange(len(top))).astype(np.float64)
            weight /= weight.sum()
            v = np.zeros((n, len(self.channels)))
            for m in range(n):
                on = top[:, m] >= 0
                np.add.at(v[m], top[on, m], weight[on])
            votes.append(v)
            seen.append(here)
        return (np.array(votes).reshape(len(votes), n, len(self.channels)),
                np.array(seen, dtype=bool).reshape(len(seen), len(self.channels)))

    def shares(self, fixed: np.ndarray | None = None) -> np.ndarray:
        """(n, C) votes / frames seen, 0 for channels seen in fewer than ``_MIN_SEEN`` of the vote frames
        (a ghost, a short tracklet: no share worth the name)."""
        votes, seen = self.tally(fixed)
        count = seen.sum(axis=0)
        return np.where(count >= max(2.0, _MIN_SEEN * self.frames),
                        votes.sum(axis=0) / np.maximum(count, 1), 0.0)

    def channel_map(self, min_share: float, min_lead: float, banned: np.ndarray | None = None,
                    start: np.ndarray | None = None) -> np.ndarray:
        """(n,) the channel id each marker is given, -1 for none. In rounds: the markers whose channel
        is clear are fixed, and the rest voted again by the labellings that agree with them (a foot
        marker's candidates narrow once the shank's markers are known). Clear: a share of at least
        ``min_share``, the most of any marker for that channel, and a lead of ``min_lead`` over each
        of the next three channels *in the frames that hold both* (where the marker is hidden, a
        neighbour stands in for it in every maximal labelling; that is no vote against it).
        ``banned`` (n, C) bool: pairs never given (the audit's withdrawn ones); ``start`` (n,) channel
        ids already mapped (-1 none), kept as they are."""
        n = self.labellings[0].shape[1] if self.labellings else 0
        cols = np.full(n, -1, dtype=np.int64)
        if start is not None:
            col = {int(c): i for i, c in enumerate(self.channels)}
            cols = np.array([col.get(int(c), -1) if c >= 0 else -1 for c in start], dtype=np.int64)
        for _ in range(n):
            votes, seen = self.tally(cols)
            count = seen.sum(axis=0)
            often = count >= max(2.0, _MIN_SEEN * self.frames)
            share = np.where(often, votes.sum(axis=0) / np.maximum(count, 1), 0.0)
            share[:, cols[cols >= 0]] = 0.0
            if banned is not None:
                share[banned] = 0.0
            new = False
            for m in np.flatnonzero(cols < 0):
                order = np.argsort(-share[m])
                best = order[0]
                if share[m, best] < min_share or (cols == best).any():  # taken earlier in this round
                    continue
                if np.argmax(np.where(cols < 0, share[:, best], -1.0)) != m:
                    continue
                clear = True
                for other in [c for c in order[1:] if often[c]][:3]:
                    both = seen[:, best] & seen[:, other]
                    if both.sum() and (votes[both, m, best] - votes[both, m, other]).mean() < min_lead:
                        clear = False
                if not clear:
                    continue
                cols[m] = best
                new = True
            if not new:
                break
        return np.where(cols >= 0, self.channels[np.maximum(cols, 0)], -1)


def voting_pays(model: LabellingModel, offsets: np.ndarray, rules: LabellingRules) -> bool:
    """Whether a trial goes to trajectory voting: an occlusion-search model, at least
    ``rules.adapt_min_frames`` frames, and clouds (median) of more than ``_CAPTURE_RATIO`` x the model's
    markers. Clouds near the model's size (its markers plus a few ghosts) are what the per-frame search
    and subject adaptation already label well (walkNorm 4 hidden + 2 ghosts: FA 0.04 %, FO 3.8 %)."""
    sizes = np.diff(np.asarray(offsets))
    n = model.solvers[0].n_model_
    return bool(rules.occlusion_search and len(sizes) >= max(rules.adapt_min_frames, 1)
                and np.median(sizes) > _CAPTURE_RATIO * n)


def _vote_frames(offsets: np.ndarray, n: int, count: int) -> np.ndarray:
    """Up to ``count`` frames evenly spread over the trial among those with at least n points."""
    sizes = np.diff(offsets)
    usable = np.flatnonzero(sizes >= n)
    if len(usable) <= count:
        return usable
    return usable[np.linspace(0, len(usable) - 1, count).round().astype(np.int64)]


def _batches(count: int, batch: int) -> list[np.ndarray]:
    """Positions 0..count-1 in batches of about ``batch``, each batch spread over the whole range
    (0, 3, 6, ... then 1, 4, 7, ... for 24 in 8s), so that any prefix of batches samples the whole trial."""
    if batch <= 0 or batch >= count:
        return [np.arange(count)]
    stride = -(-count // batch)
    return [np.arange(k, count, stride) for k in range(stride)]


def labels_per_frame(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, rules: LabellingRules,
                     node_budget: int, count: int = _PROBE_FRAMES) -> int:
    """Labels the per-frame search gives ``count`` frames spread over the trial: the probe before the vote
    gives up. A first vote batch that cannot vote says nothing of the frames between its own (a clean
    stretch of the trial), so the vote gives up only when these frames, too, get no label."""
    frames = _vote_frames(offsets, model.solvers[0].n_model_, count)
    if not len(frames):
        return 0
    sizes = offsets[frames + 1] - offsets[frames]
    cloud = np.concatenate([points[offsets[f]:offsets[f + 1]] for f in frames])
    sub = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    assignment, _ = occluded_labellings(model.solvers[0], cloud, sub, rules, node_budget)
    return int((assignment >= 0).sum())


def channel_votes(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, channels: np.ndarray,
                  rules: LabellingRules, *, vote_frames: int = _VOTE_FRAMES,
                  labellings: int = _VOTE_LABELLINGS, nodes: int = _VOTE_NODES,
                  voters: int = _VOTERS, keep: int = _KEEP, rerank: int = _RERANK,
                  rank_by: str = "typicality", pinned: np.ndarray | None = None, batch: int = 0,
                  settled: Callable[[ChannelVotes], np.ndarray] | None = None,
                  hopeless: Callable[[], bool] | None = None) -> ChannelVotes:
    """The vote frames of the trial's clouds (frame f = points[offsets[f]:offsets[f+1]], channel of
    each point ``channels``): each searched for every maximal labelling, the ``keep`` most typical
    kept. A vote frame whose search ran out of nodes or of room does not vote: what it kept is the start
    of a depth-first order, not a sample. ``pinned`` (n,) channel id per marker (-1 none): each marker
    whose channel the frame holds is pinned to that channel's point (the pinned search,
    :func:`mocaplabel.occluded.solve_occluded_many`), so only the rest is searched. ``batch`` > 0: the
    frames are searched in spread batches (:func:`_batches`); the search stops after the first batch
    when none of its frames could vote and ``hopeless()`` (None: always) agrees (``gave_up``), and, with
    ``settled`` (the channel map of the votes so far), once a batch leaves that map unchanged with every
    marker mapped (more frames cannot add a marker)."""
    solver = model.solvers[0]
    n = solver.n_model_
    ids, inverse = np.unique(channels, return_inverse=True)
    kept, present = [], []
    frames = _vote_frames(offsets, n, vote_frames)
    searched = cut_short = 0
    gave_up = False
    before = None

    def votes() -> ChannelVotes:
        return ChannelVotes(ids, list(kept), np.array(present, dtype=bool).reshape(len(present), len(ids)),
                            voters, searched, cut_short, gave_up, nodes)

    for k, part in enumerate(_batches(len(frames), batch)):
        for f in frames[part]:
            searched += 1
            lo, hi = int(offsets[f]), int(offsets[f + 1])
            cloud = points[lo:hi]
            one = np.array([0, hi - lo], dtype=np.int64)
            pins = None
            if pinned is not None:
                pins = np.full((1, n), -1, dtype=np.int64)
                for m in np.flatnonzero(pinned >= 0):
                    at = np.flatnonzero(channels[lo:hi] == pinned[m])
                    if len(at):
                        pins[0, m] = at[0]
            sols, _sup, nsol, _best, _nodes, status = solve_occluded_many(
                solver, cloud, one, rules.max_hidden, labellings, nodes, pins)
            if status[0]:
                cut_short += 1
            if int(nsol[0]) == 0 or status[0]:
                continue
            scores = typicality_many(solver, cloud, one, sols, nsol, np.array([0], dtype=np.int64))
            top = np.argsort(scores, kind="stable")[:keep]
            if model.verifier is not None and rank_by != "typicality" and rerank > 0:
                head = top[:rerank]
                score = np.empty(len(head))
                for i, r in enumerate(head):
                    lab = np.full(n, -1, dtype=np.int64)
                    lab[solver.order_] = sols[0, r]
                    dev = marker_deviations(model.verifier, solver, cloud, lab, solver.reads_)
                    score[i] = np.nanmax(dev) if rank_by == "verifier-max" else np.nanmean(dev)
                top = np.r_[head[np.argsort(score, kind="stable")], top[rerank:]]
            chan = inverse[lo:hi]
            labs = np.full((len(top), n), -1, dtype=np.int64)
            labs[:, solver.order_] = np.where(sols[0, top] >= 0, chan[np.maximum(sols[0, top], 0)], -1)
            kept.append(labs)
            here = np.zeros(len(ids), dtype=bool)
            here[chan] = True
            present.append(here)
        if batch <= 0:
            break
        if k == 0 and not kept and (hopeless is None or hopeless()):
            gave_up = True
            break
        if settled is not None and kept:
            now = settled(votes())
            if before is not None and np.array_equal(now, before) and (now >= 0).all():
                break
            before = now
    return votes()


def mapped_assignment(offsets: np.ndarray, channels: np.ndarray, channel_map: np.ndarray) -> np.ndarray:
    """(F, n) each marker's candidate index in each frame: the point of its mapped channel, -1 where
    the channel is not in the frame (a gap) or the marker has no channel."""
    n_frames = len(offsets) - 1
    out = np.full((n_frames, len(channel_map)), -1, dtype=np.int64)
    frame_of = np.repeat(np.arange(n_frames), np.diff(offsets))
    for m, c in enumerate(channel_map):
        if c < 0:
            continue
        at = np.flatnonzero(channels == c)
        out[frame_of[at], m] = at - offsets[frame_of[at]]
    return out


def classifier_check(solver: Solver, points: np.ndarray, offsets: np.ndarray, assignment: np.ndarray) -> None:
    """In place: in each frame, unassign markers until every weak classifier whose markers are all
    assigned accepts the labelling, the marker in most failing classifiers first (one wrong point
    breaks every classifier it is in)."""
    pool = FeaturePool(solver.kinds_, solver.idx_)
    todo = np.arange(len(assignment))
    while len(todo):
        labelled = np.full((len(todo), solver.n_model_, 3), np.nan)
        for i, f in enumerate(todo):
            on = assignment[f] >= 0
            labelled[i, on] = points[offsets[f] + assignment[f, on]]
        vals = evaluate_pool(pool, labelled)
        on = assignment[todo] >= 0
        complete = on[:, solver.idx_].all(axis=2)
        failing = complete & ~((vals > solver.lo_) & (vals < solver.hi_))
        bad = failing.any(axis=1)
        for i in np.flatnonzero(bad):
            blame = np.zeros(solver.n_model_)
            for row in solver.idx_[failing[i]]:
                blame[np.unique(row)] += 1.0
            blame[~on[i]] = -np.inf
            assignment[todo[i], int(np.argmax(blame))] = -1
        todo = todo[bad]


def label_by_channels(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, channels: np.ndarray,
                      channel_map: np.ndarray, rules: LabellingRules,
                      progress: Callable[[float, str], None] | None = None,
                      ) -> tuple[np.ndarray, np.ndarray, SubjectProfile | None]:
    """(assignment (F, n) candidate index in each frame, confidence, profile): each marker on its mapped
    channel's point, kept where the frame's weak classifiers accept it and it fits the person (subject
    adaptation's two passes: the cross-subject verifier, then the person profiled from the frames it
    passes, as :func:`.subject.subject_passes`)."""
    solver = model.solvers[0]
    raw = mapped_assignment(offsets, channels, channel_map)
    classifier_check(solver, points, offsets, raw)
    reads = solver.reads_
    cross = cross_deviations(model.verifier, solver, points, offsets, raw, reads)
    first = np.where(cross > rules.max_deviation, -1, raw)
    profile = None
    if model.subject_prior is not None and int((first >= 0).any(axis=1).sum()) >= rules.adapt_min_frames:
        profile = fit_profile(model.subject_prior, solver, points, offsets, first, rules.adapt_feature_frames)
        if progress:
            progress(0.8, f"profiled the subject from {profile.frames} frames")
    if profile is None:
        passes = SubjectPasses(raw, cross, None, None, None)
    else:
        dev, share = adapted_deviations(model.subject_prior, profile, solver, points, offsets, raw)
        passes = SubjectPasses(raw, cross, profile, np.nan_to_num(dev, nan=-np.inf), share)
    assignment = passes.assignment(rules.max_deviation, rules.subject_max_deviation, rules.adapt_min_share)
    rate = trusted_rates(model, assignment, rules)
    return assignment, np.where(assignment >= 0, rate, 0.0), profile


def label_trajectories(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, channels: np.ndarray,
                       rules: LabellingRules, progress: Callable[[float, str], None] | None = None, *,
                       min_share: float = 0.5, min_lead: float = 0.4, vote_frames: int = _VOTE_FRAMES,
                       voters: int = _VOTERS, pinned_frames: int = _PINNED_FRAMES,
                       nodes: int = _VOTE_NODES, labellings: int = _VOTE_LABELLINGS, checked: bool = True,
                       batch: int = _VOTE_BATCH, node_budget: int = NODE_BUDGET,
                       ) -> tuple[np.ndarray, np.ndarray, SubjectProfile | None, dict] | None:
    """Label one person's canonical clouds whose points keep their channels (a trial): the channel map
    from the vote, then every frame on its mapped channels (module docstring). Returns (assignment,
    confidence, profile, summary of the vote), or None when no vote frame could vote (every search ran
    out of nodes or found nothing): the caller labels the frames another way. The vote gives up when the
    first batch of vote frames, spread over the trial, held no frame that could vote at ``nodes`` (its
    frames' budget) of at least the per-frame search's ``node_budget``, and that search labels nothing
    in :data:`_PROBE_FRAMES` other frames spread over the trial (:func:`labels_per_frame`): the trial is
    then returned unlabelled, the summary's ``gave_up`` saying why, instead of searching every frame
    for nothing."""
    offsets = np.asarray(offsets, dtype=np.int64)
    channels = np.asarray(channels, dtype=np.int64)
    votes = channel_votes(model, points, offsets, channels, rules, vote_frames=vote_frames, voters=voters,
                          nodes=nodes, labellings=labellings, batch=batch,
                          settled=lambda v: v.channel_map(min_share, min_lead),
                          hopeless=lambda: nodes >= node_budget
                          and labels_per_frame(model, points, offsets, rules, node_budget) == 0)
    summary: dict = {"vote_frames": votes.frames, "vote_searched": votes.searched,
                     "vote_cut_short": votes.cut_short}
    if votes.frames == 0:
        if not votes.gave_up:
            return None
        n, n_frames = model.solvers[0].n_model_, len(offsets) - 1
        summary["gave_up"] = (f"no vote frame could vote: {votes.cut_short} of {votes.searched} frames "
                              f"spread over the trial cut short at {votes.nodes:,} nodes, the rest with no "
                              f"labelling, and the per-frame search labelled none of {_PROBE_FRAMES} other "
                              "frames spread over it")
        summary["mapped_markers"] = 0
        summary["channel_map"] = [-1] * n
        return np.full((n_frames, n), -1, dtype=np.int64), np.zeros((n_frames, n)), None, summary
    if progress:
        progress(0.3, f"voted on the trial's channels in {votes.frames} frames")
    # the audit (label_audited) withdraws a wrong channel; the map is then voted again without it, since
    # the later rounds' channels were voted by labellings that agreed with the wrong one. Each round bans
    # at least one pair; n rounds bound the time a hard capture can take.
    n = model.solvers[0].n_model_
    banned = np.zeros((n, len(votes.channels)), dtype=bool)
    col = {int(c): i for i, c in enumerate(votes.channels)}
    rounds = 0
    while rounds < n:
        rounds += 1
        cmap = votes.channel_map(min_share, min_lead, banned)
        a, c, profile, kept = label_audited(model, points, offsets, channels, cmap, rules, progress)
        withdrawn = np.flatnonzero((cmap >= 0) & (kept < 0))
        if not len(withdrawn):
            break
        banned[withdrawn, [col[int(cmap[m])] for m in withdrawn]] = True
    summary["audit_rounds"] = rounds
    summary["first_round_markers"] = int((kept >= 0).sum())
    # pinned rounds: the vote frames searched again with the mapped markers pinned to their channels'
    # points; far smaller searches, in which the classifiers that read a pinned marker narrow the rest,
    # vote for the markers still unmapped. Each accepted round maps at least one more marker.
    pinned_rounds = 0
    while pinned_rounds < n and (kept < 0).any() and (kept >= 0).any():
        pv = channel_votes(model, points, offsets, channels, rules, vote_frames=pinned_frames, voters=voters,
                           pinned=kept)
        pinned_rounds += 1
        if pv.frames == 0:
            break
        grown = False
        for _ in range(n):
            cmap = pv.channel_map(min_share, min_lead, banned, start=kept)
            rule = "vote"
            if not ((cmap >= 0) & (kept < 0)).any() and checked:
                cmap = checked_map(model, points, offsets, channels, rules, pv, kept, banned, min_share)
                rule = "checked"
            if not ((cmap >= 0) & (kept < 0)).any():
                break
            summary.setdefault("rounds", []).append(
                (rule, {int(m): int(cmap[m]) for m in np.flatnonzero((cmap >= 0) & (kept < 0))}))
            a2, c2, p2, kept2 = label_audited(model, points, offsets, channels, cmap, rules, progress)
            withdrawn = np.flatnonzero((cmap >= 0) & (kept2 < 0))
            banned[withdrawn, [col[int(cmap[m])] for m in withdrawn]] = True
            if (kept2 >= 0).sum() > (kept >= 0).sum():
                a, c, profile, kept = a2, c2, p2, kept2
                grown = True
                break
        if not grown:
            break
    summary["pinned_rounds"] = pinned_rounds
    summary["mapped_markers"] = int((kept >= 0).sum())
    summary["channel_map"] = [int(x) for x in kept]
    return a, c, profile, summary


def _frame_sample(points: np.ndarray, offsets: np.ndarray, channels: np.ndarray,
                  count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, offsets, channels) of up to ``count`` frames evenly spread over the trial."""
    n_frames = len(offsets) - 1
    if n_frames <= count:
        return points, offsets, channels
    frames = np.linspace(0, n_frames - 1, count).round().astype(np.int64)
    sizes = np.diff(offsets)[frames]
    at = np.concatenate([np.arange(offsets[f], offsets[f + 1]) for f in frames])
    return points[at], np.r_[0, np.cumsum(sizes)].astype(np.int64), channels[at]


def _kept_shares(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, channels: np.ndarray,
                 channel_map: np.ndarray, rules: LabellingRules) -> tuple[np.ndarray, np.ndarray]:
    """(n,) the share of the frames holding each marker's channel in which its label passes the checks
    of :func:`label_by_channels`, (n,) how many frames hold it."""
    a, _c, _p = label_by_channels(model, points, offsets, channels, channel_map, rules)
    held = (mapped_assignment(offsets, channels, channel_map) >= 0).sum(axis=0)
    return (a >= 0).sum(axis=0) / np.maximum(held, 1), held


def checked_map(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, channels: np.ndarray,
                rules: LabellingRules, votes: ChannelVotes, channel_map: np.ndarray, banned: np.ndarray,
                min_share: float, *, candidates: int = _CANDIDATES, min_candidate: float = _MIN_CANDIDATE,
                sample: int = _CHECK_FRAMES) -> np.ndarray:
    """``channel_map`` with the markers the checks decide. Where the vote cannot choose (a knee against
    the thigh cluster's distal marker: on a new person the geometry prefers the neighbour in most
    frames), each unmapped marker's ``candidates`` best-voted channels (share at least
    ``min_candidate``) are each tried with the mapped ones, on ``sample`` frames of the trial, through
    the frames' checks (:func:`label_by_channels`: weak classifiers, verifier, the person's profile). A
    candidate passes when it keeps its label in ``_CHECK_KEPT`` of the frames holding it and costs no
    mapped marker more than ``_CHECK_COST`` of its kept share without the candidate; it fails clearly
    when it keeps less than ``_MIN_KEPT`` itself. A cost alone is no clear failure: with the small test
    model the true heel costs a mapped marker 0.48 and a foot-model marker passes. A marker is mapped
    only when one candidate passes and every other fails clearly, at least one of them (a lone guess,
    or a rival the checks cannot place, is no choice); two markers given one channel get neither. Measured
    on NP1023a03 (validation): the iliac crest for RASI, the distal thigh cluster marker for LKNE and
    RKNE fail (kept 1 % to 80 %), the true ones keep 100 %; LASI against LCRI and a heel against the
    foot model's markers both pass, and stay unmapped."""
    n = len(channel_map)
    col = {int(c): i for i, c in enumerate(votes.channels)}
    fixed = np.array([col.get(int(c), -1) if c >= 0 else -1 for c in channel_map], dtype=np.int64)
    tally, seen = votes.tally(fixed)
    count = seen.sum(axis=0)  # a ghost or a short tracklet seen in one vote frame is no candidate
    often = count >= max(2.0, _MIN_SEEN * votes.frames)
    share = np.where(often, tally.sum(axis=0) / np.maximum(count, 1), 0.0)
    sub = _frame_sample(points, offsets, channels, sample)
    mapped = channel_map >= 0
    base, _held = _kept_shares(model, *sub, channel_map, rules)
    chosen = np.full(n, -1, dtype=np.int64)
    for m in np.flatnonzero(~mapped):
        passing, failing, unclear = [], 0, 0
        for j in np.argsort(-share[m])[:candidates]:
            ch = int(votes.channels[j])
            if share[m, j] < min_candidate or banned[m, j] or (channel_map == ch).any():
                continue
            trial = channel_map.copy()
            trial[m] = ch
            rate, held = _kept_shares(model, *sub, trial, rules)
            cost = float(np.max(base[mapped] - rate[mapped], initial=0.0))
            if not held[m]:
                unclear += 1
            elif rate[m] >= _CHECK_KEPT and cost <= _CHECK_COST:
                passing.append(ch)
            elif rate[m] < _MIN_KEPT:
                failing += 1
            else:
                unclear += 1
        if len(passing) == 1 and failing and not unclear:
            chosen[m] = passing[0]
    ch, count = np.unique(chosen[chosen >= 0], return_counts=True)
    chosen[np.isin(chosen, ch[count > 1])] = -1
    return np.where(mapped, channel_map, chosen)


def label_audited(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, channels: np.ndarray,
                  channel_map: np.ndarray, rules: LabellingRules,
                  progress: Callable[[float, str], None] | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, SubjectProfile | None, np.ndarray]:
    """:func:`label_by_channels` with the audit: a channel that fails its frames' checks in more than
    1 - ``_MIN_KEPT`` of the frames it is seen in was the wrong one (a neighbouring marker the geometry
    preferred, which the correlated verifier and the person's profile reject), so it is withdrawn, the
    worst first, and the trial labelled again (a wrong marker also spoils the checks of the right
    ones). Returns (assignment, confidence, profile, the channel map kept)."""
    cmap = np.array(channel_map, dtype=np.int64)
    n = model.solvers[0].n_model_
    a, c, profile = np.full((len(offsets) - 1, n), -1, dtype=np.int64), np.zeros((len(offsets) - 1, n)), None
    while (cmap >= 0).any():
        a, c, profile = label_by_channels(model, points, offsets, channels, cmap, rules, progress)
        seen = (mapped_assignment(offsets, channels, cmap) >= 0).sum(axis=0)
        kept = np.where(cmap >= 0, (a >= 0).sum(axis=0) / np.maximum(seen, 1), np.inf)
        worst = int(np.argmin(kept))
        if kept[worst] >= _MIN_KEPT:
            break
        cmap[worst] = -1
    a[:, cmap < 0] = -1
    c[:, cmap < 0] = 0.0
    return a, c, profile, cmap
