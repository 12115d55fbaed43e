"""The labelling matrix (thesis §4.5): full-solver answers first, partial-solver votes for the rest.

The full solver answers when it labels every marker (fast path); the model's rules govern its markers
too (by its own hit rates), so a model with no partial solver still honours a target hit rate.
Otherwise the partial solvers each propose labellings of their own markers; their votes fill the
labelling matrix (candidates x markers) and the safe rules of §4.5.4 decide: a marker column with one
proposed candidate gets it, an empty column or an ambiguous one is occluded, and a candidate proposed
for two markers leaves both occluded. The refinements (``min_hit_rate``, ``min_confidence``,
``full_check``, ``complete``) are documented on :class:`~mocaplabel.model.LabellingRules`.
"""

from __future__ import annotations

import numpy as np

from ..model import LabellingModel, LabellingRules
from ..pool import FeaturePool, evaluate_pool


def trusted_rates(model: LabellingModel, assignment: np.ndarray, rules: LabellingRules) -> np.ndarray:
    """In place: markers whose full-solver hit rate is below ``min_hit_rate``/``min_confidence`` are
    left unassigned (the target hit rate of Tables 5.4/5.5 governs every strategy, also a model with a
    full solver only); returns the per-marker rates, the confidence of an assigned marker."""
    rates = np.asarray(model.hit_rates[0], dtype=float)
    rate = np.where(np.isnan(rates), 0.0, rates)  # NaN: not measured, never trusted (nan_to_num: 5x dearer)
    assignment[..., (rate < rules.min_hit_rate) | (rate < rules.min_confidence)] = -1
    return rate


def proposals(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, node_budget: int,
              solvers: range | None = None) -> np.ndarray:
    """(F, n_solvers, n) each solver's decided labelling per frame (-1 = none); row 0 is the full
    solver's. Only ``solvers`` (default all) are searched. Rules act only on these, so one batch of
    proposals serves every rule variant (``mocaplabel eval --grid``)."""
    n_frames, n = len(offsets) - 1, model.marker_model.n
    out = np.full((n_frames, len(model.solvers), n), -1, dtype=np.int64)
    for k in solvers if solvers is not None else range(len(model.solvers)):
        solver = model.solvers[k]
        sols, nsol, _, status = solver.solve_many(points, offsets, max_nodes=node_budget)
        for f in np.flatnonzero((nsol > 0) & (status == 0)):
            pts = points[offsets[f]:offsets[f + 1]]
            out[f, k] = solver.decide(pts, sols[f, : nsol[f]], model.decide_ratio)
    return out


def full_answers(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, node_budget: int,
                 ) -> np.ndarray:
    """:func:`proposals` where the partial solvers search only the frames the full solver did not label
    completely: the same proposals wherever the matrix is consulted, for a fraction of the searches."""
    props = proposals(model, points, offsets, node_budget, range(1))
    if len(model.solvers) == 1:
        return props
    todo = np.flatnonzero(~(props[:, 0] >= 0).all(axis=1))
    if len(todo):
        sub_pts = np.concatenate([points[offsets[f]:offsets[f + 1]] for f in todo])
        sub_off = np.r_[0, np.cumsum(offsets[todo + 1] - offsets[todo])]
        props[todo, 1:] = proposals(model, sub_pts, sub_off, node_budget, range(1, len(model.solvers)))[:, 1:]
    return props


def matrix_labels(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, props: np.ndarray,
                  rules: LabellingRules) -> tuple[np.ndarray, np.ndarray]:
    """(assignment (F, n), confidence (F, n)) from the proposals of every frame under ``rules``."""
    n_frames, _, n = props.shape
    assignment = np.full((n_frames, n), -1, dtype=np.int64)
    confidence = np.zeros((n_frames, n))
    for f in range(n_frames):
        if (props[f, 0] >= 0).all() or len(model.solvers) == 1:
            a = props[f, 0].copy()
            rate = trusted_rates(model, a, rules)
            if (a >= 0).all() or len(model.solvers) == 1:
                assignment[f], confidence[f] = a, np.where(a >= 0, rate, 0.0)
                continue
        assignment[f], confidence[f] = combine(model, points[offsets[f]:offsets[f + 1]], props[f, 1:], rules)
    return assignment, confidence


def combine(model: LabellingModel, pts: np.ndarray, props: np.ndarray, rules: LabellingRules,
            ) -> tuple[np.ndarray, np.ndarray]:
    """The labelling matrix of one canonical cloud ``pts``: ``props`` (n_partial, n) candidate per
    marker from each partial solver (-1 = none). Returns (assignment (n,), confidence (n,))."""
    n = model.marker_model.n
    m = len(pts)
    miss = np.ones((m, n))  # labelling matrix: product of (1 - hit rate) of the proposing solvers
    count = np.zeros((m, n), dtype=np.int64)
    for proposal, rates in zip(props, model.hit_rates[1:], strict=True):
        for mk in np.flatnonzero(proposal >= 0):
            if rates[mk] >= rules.min_hit_rate:  # NaN rate: not trusted, no vote
                c = proposal[mk]
                miss[c, mk] *= 1.0 - rates[mk]
                count[c, mk] += 1
    assignment = np.full(n, -1, dtype=np.int64)
    confidence = np.zeros(n)
    col_hits = (count > 0).sum(axis=0)
    row_hits = (count > 0).sum(axis=1)
    for mk in np.flatnonzero(col_hits == 1):  # empty or ambiguous column -> occluded
        c = int(np.flatnonzero(count[:, mk])[0])
        if row_hits[c] != 1 or count[c, mk] < model.min_votes:
            continue  # candidate claimed by two markers -> both occluded
        assignment[mk] = c
        # agreeing solvers taken as failing independently: confidence = 1 - prod(1 - hit rate)
        confidence[mk] = 1.0 - miss[c, mk]
    if rules.min_confidence > 0:
        low = confidence < rules.min_confidence
        assignment[low], confidence[low] = -1, 0.0
    if rules.full_check and (assignment >= 0).any():
        _full_check(model, pts, assignment, confidence)
    if rules.complete and (assignment >= 0).sum() >= 2:
        _complete(model, pts, assignment, confidence, rules.complete_min_classifiers)
    return assignment, confidence


def _full_check(model: LabellingModel, pts: np.ndarray, assignment: np.ndarray, confidence: np.ndarray,
                ) -> None:
    """In place: unassign markers until every weak classifier of the full solver whose markers are
    all assigned accepts the labelling. Removes the marker in most failing classifiers (ties: the
    least confident), since one wrong marker breaks every classifier it is in."""
    full = model.solvers[0]
    pool = FeaturePool(full.kinds_, full.idx_)
    while (assignment >= 0).sum() >= 2:
        labelled = np.full((1, len(assignment), 3), np.nan)
        on = assignment >= 0
        labelled[0, on] = pts[assignment[on]]
        vals = evaluate_pool(pool, labelled)[0]
        complete = on[full.idx_].all(axis=1)
        failing = complete & ~((vals > full.lo_) & (vals < full.hi_))
        if not failing.any():
            return
        blame = np.zeros(len(assignment))
        for row in full.idx_[failing]:
            blame[np.unique(row)] += 1.0
        blame -= 1e-3 * confidence  # tie-break towards the least confident
        blame[~on] = -np.inf
        worst = int(np.argmax(blame))
        assignment[worst], confidence[worst] = -1, 0.0


def _complete(model: LabellingModel, pts: np.ndarray, assignment: np.ndarray, confidence: np.ndarray,
              min_classifiers: int) -> None:
    """In place: the ``complete`` rule. All (marker, free candidate) pairs are tested in one batch per
    round; a round's unique answers are applied together unless two markers want one candidate."""
    full = model.solvers[0]
    pool = FeaturePool(full.kinds_, full.idx_)
    n = len(assignment)
    involves = full.reads_
    rates = np.nan_to_num(model.hit_rates[0])
    while True:
        on = assignment >= 0
        free = np.setdiff1d(np.arange(len(pts)), assignment[on])
        todo = np.flatnonzero(~on)
        if not len(free) or not len(todo):
            return
        # classifiers usable for marker mk: read mk, every other marker they read is assigned
        others_on = (involves & ~on[:, None]).sum(axis=0)  # unassigned markers per classifier
        usable = involves[todo] & (others_on[None, :] == 1)
        enough = usable.sum(axis=1) >= min_classifiers
        todo, usable = todo[enough], usable[enough]
        if not len(todo):
            return
        base = np.full((n, 3), np.nan)
        base[on] = pts[assignment[on]]
        labelled = np.repeat(base[None], len(todo) * len(free), axis=0)
        mk_of = np.repeat(todo, len(free))
        cand_of = np.tile(free, len(todo))
        labelled[np.arange(len(mk_of)), mk_of] = pts[cand_of]
        vals = evaluate_pool(pool, labelled)
        accept = (vals > full.lo_) & (vals < full.hi_)
        use = np.repeat(usable, len(free), axis=0)
        ok = (accept | ~use).all(axis=1).reshape(len(todo), len(free))
        unique = ok.sum(axis=1) == 1
        picks = {int(todo[i]): int(free[np.argmax(ok[i])]) for i in np.flatnonzero(unique)}
        wanted = np.bincount(list(picks.values()), minlength=len(pts)) if picks else np.zeros(0)
        applied = False
        for mk, c in picks.items():
            if wanted[c] == 1:
                assignment[mk], confidence[mk] = c, rates[mk]
                applied = True
        if not applied:
            return
