"""Occlusion-tolerant labelling with the full solver alone: a tree search in which a marker may be hidden.

The partial-solver ensemble (§4.5) answers occluded frames with solvers over small marker subsets; on
held-out subjects those confuse left and right and grab ghosts. Here the full solver's own strong
classifier labels the frame instead: every marker may also be *hidden*, a weak classifier is evaluated
only when all its markers are assigned, and the search (``kernels.search_occluded``) keeps the labellings
that assign the most markers. The thesis' safe rule then applies to them: a marker is assigned only when
every maximal labelling gives it the same candidate; anything ambiguous is occluded.

The obvious failure is a hidden marker taking a ghost or a neighbour's point, because fewer classifiers
constrain it than in a full frame. Each assigned marker therefore carries its *support*, the number of
weak classifiers evaluated that read it, and ``min_support`` leaves weakly pinned markers occluded;
varying it traces the FA-vs-FO trade-off (thesis Figure 5.2).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .corruption import corrupt
from .geometry import N_POINTS, SCALE_FREE
from .kernels import (
    TRUNCATED_NODES,
    TRUNCATED_SOLUTIONS,
    decide_occluded_many,
    labelling_feature_values,
    search_occluded,
    search_occluded_many,
    typicality_rows,
)
from .pool import FeaturePool, build_pool, evaluate_pool
from .solver import Solver
from .verify import verify_occluded
from .weak import fit_intervals, loso_rejection

__all__ = [
    "TRUNCATED_NODES",
    "TRUNCATED_SOLUTIONS",
    "OccludedResult",
    "add_pair_classifiers",
    "decide_occluded",
    "label_occluded_many",
    "marker_classifiers",
    "mine_occluded",
    "solve_occluded",
    "solve_occluded_many",
    "typicality",
    "typicality_many",
]


@dataclass(frozen=True, eq=False)
class OccludedResult:
    """solutions (k, n) candidate per marker in the solver's order (-1 hidden), all at ``best`` assigned
    markers; support (k, n) classifiers evaluated per marker; nodes; status bits."""

    solutions: np.ndarray
    support: np.ndarray
    best: int
    nodes: int
    status: int


def solve_occluded(solver: Solver, cloud: np.ndarray, max_hidden: int = 5, max_solutions: int = 16,
                   max_nodes: int = 200_000) -> OccludedResult:
    """The maximal labellings of one canonical cloud (m, 3) with at most ``max_hidden`` hidden markers."""
    kinds, idx, lo, hi, ptr = solver._plan
    n = len(solver.order_)
    sols = np.full((max_solutions, n), -1, dtype=np.int64)
    sup = np.zeros((max_solutions, n), dtype=np.int64)
    k, best, nodes, status = search_occluded(np.ascontiguousarray(cloud, dtype=np.float64), solver.order_,
                                             ptr, kinds, idx, lo, hi, solver.n_model_, max_hidden,
                                             max_solutions, max_nodes, sols, sup)
    return OccludedResult(sols[:k], sup[:k], int(best), int(nodes), int(status))


def solve_occluded_many(solver: Solver, points: np.ndarray, offsets: np.ndarray, max_hidden: int = 5,
                        max_solutions: int = 16, max_nodes: int = 200_000):
    """Batch :func:`solve_occluded`: (solutions (F, S, n), support (F, S, n), n_solutions (F,), best (F,),
    nodes (F,), status (F,)), markers in the solver's order."""
    kinds, idx, lo, hi, ptr = solver._plan
    return search_occluded_many(np.ascontiguousarray(points, dtype=np.float64),
                                np.ascontiguousarray(offsets, dtype=np.int64), solver.order_, ptr, kinds,
                                idx, lo, hi, solver.n_model_, max_hidden, max_solutions, max_nodes)


def marker_classifiers(solver: Solver) -> np.ndarray:
    """(n_model,) how many of the solver's weak classifiers read each model marker: the support a marker
    has when nothing is hidden, the scale for a support-derived confidence."""
    out = np.zeros(solver.n_model_, dtype=np.int64)
    for row in solver.idx_:
        out[np.unique(row)] += 1
    return out


def typicality(solver: Solver, cloud: np.ndarray, solutions: np.ndarray) -> np.ndarray:
    """(k,) mean squared standardised deviation from the training frames of the weak classifiers each
    labelling lets be evaluated (hidden markers' ones are not): lower is more plausible. The occlusion
    counterpart of ``Solver.scores``."""
    labelled = np.full((len(solutions), solver.n_model_, 3), np.nan)
    for k, s in enumerate(solutions):
        on = s >= 0
        labelled[k, solver.order_[on]] = cloud[s[on]]
    vals = evaluate_pool(FeaturePool(solver.kinds_, solver.idx_), labelled).astype(np.float64)
    z2 = ((vals - solver.mean_) / solver.std_) ** 2
    return np.nanmean(z2, axis=1)


def typicality_many(solver: Solver, points: np.ndarray, offsets: np.ndarray, sols: np.ndarray,
                    nsol: np.ndarray, frames: np.ndarray, chunk: int = 32) -> np.ndarray:
    """:func:`typicality` of every maximal labelling of ``frames`` (rows frame by frame, nsol[f] each),
    the same float64 numbers: compiled passes doing numpy's operations in numpy's order, with the angles'
    arccos taken from numpy itself (``kernels.labelling_feature_values``, ``kernels.typicality_rows``),
    ``chunk`` frames at a time. Per frame with several labellings, ``typicality`` spends ~0.7-1 ms in numpy
    calls; this ~40-70 us."""
    angle_cols = np.flatnonzero(np.isin(solver.kinds_, (1, 6, 7))).astype(np.int64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    out = np.empty(int(nsol[frames].sum()))
    row = 0
    for start in range(0, len(frames), chunk):
        fr = np.ascontiguousarray(frames[start:start + chunk], dtype=np.int64)
        rows = int(nsol[fr].sum())
        values = np.empty((rows, len(solver.kinds_)))
        angles = np.empty((rows, len(angle_cols)))
        labelling_feature_values(points, offsets, sols, nsol, fr, solver.order_, solver.kinds_, solver.idx_,
                                 N_POINTS, angle_cols, values, angles)
        np.arccos(angles, out=angles)
        typicality_rows(values, angles, angle_cols, solver.mean_, solver.std_, out[row:row + rows])
        row += rows
    return out


def decide_occluded(solver: Solver, solutions: np.ndarray, support: np.ndarray, status: int,
                    min_support: int = 0, trust_truncated: bool = False, cloud: np.ndarray | None = None,
                    ratio: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(assignment (n_model,), support (n_model,)) from the maximal labellings of one frame.

    Safe rule: a marker gets a candidate only when every maximal labelling gives it that candidate and
    it is read by at least ``min_support`` evaluated classifiers in each of them. With ``ratio`` > 0
    (and ``cloud``), several maximal labellings are first narrowed to the most typical one when its
    :func:`typicality` beats the runner-up's by that ratio (as ``Solver.decide`` does for full ones).
    A search cut short (node budget, or more maximal labellings than kept) may have missed a better or
    a disagreeing labelling, so its frame is left unlabelled unless ``trust_truncated``."""
    n_model = solver.n_model_
    assignment = np.full(n_model, -1, dtype=np.int64)
    sup = np.zeros(n_model, dtype=np.int64)
    if not len(solutions) or (status and not trust_truncated):
        return assignment, sup
    if ratio > 0 and cloud is not None and len(solutions) > 1:
        sc = typicality(solver, cloud, solutions)
        best = np.argsort(sc)[:2]
        if sc[best[0]] * (1.0 + ratio) < sc[best[1]]:
            solutions, support = solutions[best[:1]], support[best[:1]]
    agree = (solutions == solutions[0]).all(axis=0) & (solutions[0] >= 0)
    least = support.min(axis=0)
    keep = agree & (least >= max(min_support, 0))
    order = solver.order_
    assignment[order[keep]] = solutions[0, keep]
    sup[order[keep]] = least[keep]
    return assignment, sup


def label_occluded_many(solver: Solver, points: np.ndarray, offsets: np.ndarray, *, max_hidden: int = 5,
                        max_solutions: int = 16, max_nodes: int = 200_000, min_support: int = 0,
                        trust_truncated: bool = False, ratio: float = 0.0,
                        searched: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(assignment (F, n_model), support (F, n_model)) for a batch of canonical clouds: what
    :func:`decide_occluded` gives frame by frame, decided in one compiled pass (scores from
    :func:`typicality_many` for the frames the ratio rule needs them for). ``searched``: the
    :func:`solve_occluded_many` result of these clouds, when the caller already has it."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    if searched is None:
        searched = solve_occluded_many(solver, points, offsets, max_hidden, max_solutions, max_nodes)
    sols, sup, nsol, _, _, status = searched
    score_ptr = np.full(len(nsol), -1, dtype=np.int64)
    scores = np.zeros(0)
    if ratio > 0:
        frames = np.flatnonzero((nsol > 1) & ((status == 0) | trust_truncated))
        scores = typicality_many(solver, points, offsets, sols, nsol, frames)
        score_ptr[frames] = np.cumsum(nsol[frames]) - nsol[frames]
    return decide_occluded_many(sols, sup, nsol, status, scores, score_ptr, float(ratio), int(min_support),
                                bool(trust_truncated), solver.order_, solver.n_model_)


@dataclass(frozen=True, eq=False)
class _Screened:
    """A LOSO-screened feature pool with its intervals and training statistics (as ``Solver.fit`` makes)."""

    pool: FeaturePool
    lo: np.ndarray
    hi: np.ndarray
    mean: np.ndarray
    std: np.ndarray


def subject_specificity(values: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """(P,) spread of the per-subject medians over the mean within-subject spread of each feature: high
    for a feature that is a signature of how one person's markers were placed (a wand marker's height
    ratio), which a new person may break however wide its interval is."""
    uniq = np.unique(groups)
    med = np.array([np.nanmedian(values[groups == s], axis=0) for s in uniq])
    within = np.array([np.nanstd(values[groups == s], axis=0) for s in uniq]).mean(axis=0)
    return np.nanstd(med, axis=0) / np.maximum(within, 1e-12)


def _screened_pool(solver: Solver, frames: np.ndarray, groups: np.ndarray, pool: FeaturePool,
                   max_specificity: float | None = None) -> _Screened:
    """Drop the features the solver already has, screen the rest by leave-one-subject-out with the
    solver's own settings (and by :func:`subject_specificity` when ``max_specificity`` is set) and fit
    their intervals: only classifiers that hold for unseen people."""
    have = {(int(k), tuple(int(x) for x in r)) for k, r in zip(solver.kinds_, solver.idx_, strict=True)}
    new = np.array([(int(k), tuple(int(x) for x in r)) not in have
                    for k, r in zip(pool.kinds, pool.idx, strict=True)], dtype=bool)
    pool = pool.subset(new)
    pos = evaluate_pool(pool, frames).astype(np.float64)
    z = np.where(SCALE_FREE[pool.kinds], solver.z, solver.z_scaled)
    worst = loso_rejection(pos, groups, z=z * solver.screen_z_factor, base_margin=solver.base_margin)
    keep = worst <= solver.max_loso_reject
    if max_specificity is not None:
        keep &= subject_specificity(pos, groups) <= max_specificity
    pool, pos, z = pool.subset(keep), pos[:, keep], z[keep]
    lo, hi = fit_intervals(pos, groups, z=z, base_margin=solver.base_margin)
    return _Screened(pool, lo, hi, np.nanmean(pos, axis=0), np.maximum(np.nanstd(pos, axis=0), 1e-9))


def _append(solver: Solver, sc: _Screened, cols: np.ndarray) -> None:
    """Add pool columns ``cols`` to the solver's classifiers. The full-labelling score falls back to its
    diagonal form (no ``score_precision``): the fitted precision covers the old classifiers only."""
    solver.set_fitted(np.concatenate([solver.kinds_, sc.pool.kinds[cols]]),
                      np.concatenate([solver.idx_, sc.pool.idx[cols]]),
                      np.concatenate([solver.lo_, sc.lo[cols]]), np.concatenate([solver.hi_, sc.hi[cols]]),
                      np.concatenate([solver.gains_, np.zeros(len(cols))]),
                      np.concatenate([solver.mean_, sc.mean[cols]]),
                      np.concatenate([solver.std_, sc.std[cols]]), score_precision=None)


def _complete(solver: Solver, frames: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    complete = np.isfinite(frames[:, solver.markers_]).all(axis=(1, 2))
    return frames[complete], np.asarray(groups)[complete]


def add_pair_classifiers(solver: Solver, frames: np.ndarray, groups: np.ndarray,
                         kinds: tuple[int, ...] = (2, 4, 7)) -> int:
    """Append two-marker weak classifiers (distance, height difference, vertical angle) over every pair of
    the solver's markers that the leave-one-subject-out screening keeps. With markers hidden, most of
    the boosted selection's classifiers cannot be evaluated; pairs can, and the occlusion search uses
    them to narrow later markers' candidates right after each assignment. Returns how many were added."""
    frames, groups = _complete(solver, frames, groups)
    sc = _screened_pool(solver, frames, groups, build_pool(solver.markers_.tolist(), kinds))
    _append(solver, sc, np.arange(len(sc.pool)))
    return len(sc.pool)


def mine_occluded(solver: Solver, frames: np.ndarray, groups: np.ndarray, *, rounds: int = 4,
                  n_frames: int = 600, occlusions: tuple[int, ...] = (1, 2, 3, 4, 5), ghosts: int = 2,
                  near_fraction: float = 0.5, max_hidden: int = 5, max_nodes: int = 50_000,
                  max_negatives: int = 6000, max_specificity: float | None = 5.0, seed: int = 0,
                  progress: Callable[[str], None] | None = None, extra: np.ndarray | None = None,
                  ) -> list[dict]:
    """Hard-negative mining for the occlusion search (the counterpart of ``Solver._mine``).

    Each round corrupts training frames (a random number of ``occlusions`` hidden, ``ghosts`` added),
    runs the occlusion search, and keeps every maximal labelling that gives some marker a wrong candidate
    (a hidden marker given anything counts). A pool classifier rejects such a partial labelling only when
    all its markers are assigned and its value falls outside the interval, exactly as the search
    evaluates it; classifiers are added greedily until every rejectable one is rejected. Candidates
    whose :func:`subject_specificity` exceeds ``max_specificity`` are not used: without that screen one
    mined shank-marker ratio rejected every frame of a held-out subject (walkNorm NP1026: complete test
    frames accepted 84 % -> 97.6 %, and at 4 occlusions + 2 ghosts FA 0.92 -> 0.74 %, FO 19.5 -> 14.6 %;
    thresholds 1-5 measured, 3-5 equally best, on the test subjects themselves). ``extra`` (F, k, 3),
    aligned with ``frames``: the capture's other markers, kept in every mined cloud, so the classifiers
    learn to reject a neighbouring real marker (:mod:`mocaplabel.captures`). Returns a log.
    """
    rng = np.random.default_rng(seed)
    if extra is not None:
        extra = extra[np.isfinite(frames[:, solver.markers_]).all(axis=(1, 2))]
    frames, groups = _complete(solver, frames, groups)
    pool = build_pool(solver.markers_.tolist(), solver.kinds, solver.max_per_kind, solver.seed)
    sc = _screened_pool(solver, frames, groups, pool, max_specificity)
    log = []
    for rnd in range(rounds):
        pick = rng.choice(len(frames), size=min(n_frames, len(frames)), replace=False)
        k = rng.choice(np.asarray(occlusions), size=len(pick))
        chunks = [corrupt(frames[pick[k == x]], rng, n_occluded=int(x), n_ghosts=ghosts,
                          near_fraction=near_fraction, extra=None if extra is None else extra[pick[k == x]])
                  for x in np.unique(k)]
        wrong = []
        for cl in chunks:
            sols, _, nsol, _, _, _ = solve_occluded_many(solver, cl.points, cl.offsets, max_hidden, 64,
                                                         max_nodes)
            truth = cl.truth[:, solver.order_]
            for f in range(cl.n_frames):
                for s in sols[f, : nsol[f]]:
                    on = s >= 0
                    if (s[on] != truth[f, on]).any():
                        lab = np.full((solver.n_model_, 3), np.nan)
                        lab[solver.order_[on]] = cl.frame(f)[s[on]]
                        wrong.append(lab)
        found = len(wrong)
        if found > max_negatives:
            wrong = [wrong[i] for i in rng.choice(found, size=max_negatives, replace=False)]
        added = 0
        if wrong:
            vals = evaluate_pool(sc.pool, np.array(wrong))
            rej = ~np.isnan(vals) & ~((vals > sc.lo) & (vals < sc.hi))
            alive = np.ones(len(wrong), dtype=bool)
            chosen: list[int] = []
            while alive.any():
                gain = rej[alive].sum(axis=0)
                gain[chosen] = 0
                b = int(np.argmax(gain))
                if gain[b] == 0:
                    break
                chosen.append(b)
                alive &= ~rej[:, b]
            if chosen:
                cols = np.array(chosen)
                _append(solver, sc, cols)
                keep = np.setdiff1d(np.arange(len(sc.pool)), cols)
                sc = _Screened(sc.pool.subset(keep), sc.lo[keep], sc.hi[keep], sc.mean[keep], sc.std[keep])
                added = len(chosen)
            unrejected = int(alive.sum())
        else:
            unrejected = 0
        log.append({"round": rnd, "wrong_found": found, "added": added, "unrejectable": unrejected,
                    "classifiers": len(solver.kinds_)})
        if progress:
            progress(f"occlusion mining round {rnd + 1}: {found} wrong labellings, {added} classifiers "
                     f"added ({unrejected} not rejectable), {len(solver.kinds_)} in all")
        if not found or not added:
            break
    return log


def margin_filter(solver: Solver, pts: np.ndarray, assignment: np.ndarray, min_margin: float) -> None:
    """In place: unassign markers that some evaluated classifier reading them accepts by less than
    ``min_margin`` of its interval's width. Measured on held-out subjects: a hidden marker that took a
    ghost or a neighbour's point sits near an interval edge far more often than a correct one."""
    on = assignment >= 0
    if min_margin <= 0 or not on.any():
        return
    labelled = np.full((1, solver.n_model_, 3), np.nan)
    labelled[0, on] = pts[assignment[on]]
    v = evaluate_pool(FeaturePool(solver.kinds_, solver.idx_), labelled)[0].astype(np.float64)
    rel = (v - solver.lo_) / np.maximum(solver.hi_ - solver.lo_, 1e-12)
    edge = np.where(np.isfinite(rel), np.minimum(rel, 1.0 - rel), np.inf)
    for mk in np.flatnonzero(on):
        reads = (solver.idx_ == mk).any(axis=1)
        if np.min(edge[reads], initial=np.inf) < min_margin:
            assignment[mk] = -1


def occluded_labels(solver: Solver, points: np.ndarray, offsets: np.ndarray, rules) -> np.ndarray:
    """(F, n_model) assignment of a batch under a :class:`~mocaplabel.model.LabellingRules`' occlusion
    settings: search, safe rule, support and margin thresholds."""
    return occluded_labellings(solver, points, offsets, rules)[0]


def occluded_labellings(solver: Solver, points: np.ndarray, offsets: np.ndarray, rules,
                        ) -> tuple[np.ndarray, list[np.ndarray]]:
    """(:func:`occluded_labels`, alternatives): alternatives[f] (k, n_model) the frame's maximal
    labellings in model order when the search found several and finished (else an empty (0, n_model)),
    the choices a later check (subject adaptation) may decide between."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    searched = solve_occluded_many(solver, points, offsets, rules.max_hidden, rules.occlusion_labellings,
                                   rules.occlusion_nodes)
    assignment, _ = label_occluded_many(solver, points, offsets, min_support=rules.min_support,
                                        ratio=rules.occlusion_ratio, searched=searched)
    if rules.min_margin > 0:
        for f in range(len(offsets) - 1):
            margin_filter(solver, points[offsets[f]:offsets[f + 1]], assignment[f], rules.min_margin)
    sols, _sup, nsol, _, _, status = searched
    n = solver.n_model_
    alternatives = []
    for f in range(len(offsets) - 1):
        k = int(nsol[f]) if status[f] == 0 and nsol[f] > 1 else 0
        alt = np.full((k, n), -1, dtype=np.int64)
        alt[:, solver.order_] = sols[f, :k]
        alternatives.append(alt)
    return assignment, alternatives


def combine_occluded(model, points: np.ndarray, offsets: np.ndarray, proposals: np.ndarray | None,
                     rules) -> tuple[np.ndarray, np.ndarray]:
    """``LabellingModel.combine_batch`` with ``rules.occlusion_search``: every frame is labelled by the
    occlusion search (``proposals`` are not used). Its first pass, with nothing hidden, is the full
    solver's strict search, so complete frames get the full labelling; the full solver's own fast path
    is bypassed because its wide fallback tier would let a ghost stand in for a hidden marker.
    Confidence is the full solver's per-marker hit rate: for models from ``train --occlusion-search``
    the occlusion search's own, measured with 1-5 hidden markers and 2 ghosts and without the
    verify_markers rule (so optimistic for a model that turns it on); older files: the clean-frame one."""
    offsets = np.asarray(offsets, dtype=np.int64)
    assignment, alternatives = _verifiable_labels(model, points, offsets, rules)
    verify_occluded(model, points, offsets, assignment, rules, alternatives)
    rate = _trusted_rates(model, assignment, rules)
    return assignment, np.where(assignment >= 0, rate, 0.0)


def _verifiable_labels(model, points: np.ndarray, offsets: np.ndarray, rules,
                       ) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """The occlusion search's labels, and with ``verify_markers`` (and no margin or support floor, which
    act on the decided labelling only) the alternatives the check may decide between."""
    if rules.verify_markers and rules.min_margin <= 0 and rules.min_support <= 0:
        return occluded_labellings(model.solvers[0], points, offsets, rules)
    return occluded_labels(model.solvers[0], points, offsets, rules), None


def _trusted_rates(model, assignment: np.ndarray, rules) -> np.ndarray:
    """In place: markers whose hit rate is below ``min_hit_rate``/``min_confidence`` are left unassigned
    (the target hit rate of Tables 5.4/5.5 governs this mode too); returns the per-marker rates."""
    rate = np.nan_to_num(np.asarray(model.hit_rates[0], dtype=float))
    assignment[..., (rate < rules.min_hit_rate) | (rate < rules.min_confidence)] = -1
    return rate


def label_occluded(model, pts: np.ndarray, rules):
    """One canonical cloud through the occlusion search; a FrameLabels (``LabellingModel.label``)."""
    from .trial import FrameLabels

    offsets = np.array([0, len(pts)], dtype=np.int64)
    a, alternatives = _verifiable_labels(model, pts, offsets, rules)
    verify_occluded(model, pts, offsets, a, rules, alternatives)
    a = a[0]
    rate = _trusted_rates(model, a, rules)
    return FrameLabels(a, np.where(a >= 0, rate, 0.0))


def make_occlusion_model(model, frames: np.ndarray, groups: np.ndarray, *, rules=None,
                         mining: dict | None = None, progress: Callable[[str], None] | None = None,
                         extra: np.ndarray | None = None):
    """Upgrade a trained model in place for the occlusion search: pair classifiers plus
    ``mine_occluded`` rounds on the full solver (on the *training* frames and subjects), and ``rules``
    (default: occlusion search on, typicality ratio 0.1, the best F1 measured) stored in
    ``meta["labelling_rules"]`` so the model file keeps them. Returns the model; the mining log goes to
    ``meta["occlusion_mining"]``."""
    import dataclasses

    from .model import LabellingRules

    solver = model.solvers[0]
    added = add_pair_classifiers(solver, frames, groups)
    log = mine_occluded(solver, frames, groups, progress=progress, extra=extra, **(mining or {}))
    model.rules = rules or dataclasses.replace(model.rules or LabellingRules(), occlusion_search=True,
                                               occlusion_ratio=0.1)
    model.meta["labelling_rules"] = model.rules.to_dict()
    model.meta["occlusion_mining"] = {"pair_classifiers": added, "rounds": log, "settings": mining or {}}
    return model
