"""The occlusion-tolerant search with the full solver alone: a tree search in which a marker may be hidden.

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

This module is the search and its decision; :mod:`mocaplabel.labelling.occlusion` applies a model's
rules with it, and :mod:`mocaplabel.training.occlusion` mines the classifiers it needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import N_POINTS
from .kernels import (
    ANGLE_KINDS,
    TRUNCATED_NODES,
    TRUNCATED_SOLUTIONS,
    decide_occluded_many,
    labelling_feature_values,
    search_occluded,
    search_occluded_many,
    search_occluded_pinned_many,
    typicality_rows,
)
from .model import LabellingRules
from .pool import FeaturePool, evaluate_pool
from .solver import NODE_BUDGET, Solver

__all__ = [
    "TRUNCATED_NODES",
    "TRUNCATED_SOLUTIONS",
    "OccludedResult",
    "decide_occluded",
    "label_occluded_many",
    "margin_filter",
    "marker_classifiers",
    "occluded_labellings",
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
                   max_nodes: int = NODE_BUDGET) -> OccludedResult:
    """The maximal labellings of one canonical cloud (m, 3) with at most ``max_hidden`` hidden markers."""
    kinds, idx, lo, hi, ptr = solver.plan_
    n = len(solver.order_)
    sols = np.full((max_solutions, n), -1, dtype=np.int64)
    sup = np.zeros((max_solutions, n), dtype=np.int64)
    k, best, nodes, status = search_occluded(np.ascontiguousarray(cloud, dtype=np.float64), solver.order_,
                                             ptr, kinds, idx, lo, hi, solver.n_model_, max_hidden,
                                             max_solutions, max_nodes, sols, sup)
    return OccludedResult(sols[:k], sup[:k], int(best), int(nodes), int(status))


def solve_occluded_many(solver: Solver, points: np.ndarray, offsets: np.ndarray, max_hidden: int = 5,
                        max_solutions: int = 16, max_nodes: int = NODE_BUDGET,
                        pins: np.ndarray | None = None):
    """Batch :func:`solve_occluded`: (solutions (F, S, n), support (F, S, n), n_solutions (F,), best (F,),
    nodes (F,), status (F,)), markers in the solver's order.

    ``pins`` (F, n_model), model order: the candidate (index within its frame) each marker is restricted
    to, -1 free; a pinned marker takes its candidate or is hidden, and no other marker takes it. What
    a trial already knows (trajectory voting's mapped channels) makes the search of the rest far
    smaller and its classifiers narrow the rest (a foot's markers given the shank's)."""
    kinds, idx, lo, hi, ptr = solver.plan_
    if pins is not None:
        if solver.n_model_ > 64:
            raise ValueError(f"pinned occlusion search needs at most 64 model markers, not {solver.n_model_}")
        pins = np.asarray(pins, dtype=np.int64)
        sizes = np.diff(np.asarray(offsets, dtype=np.int64))
        if pins.shape != (len(sizes), solver.n_model_) or ((pins < -1) | (pins >= sizes[:, None])).any():
            # the kernel does not check bounds: a pin past its frame's cloud would write out of them
            raise ValueError("pins must be (frames, model markers), each -1 or a candidate of its frame")
        return search_occluded_pinned_many(np.ascontiguousarray(points, dtype=np.float64),
                                           np.ascontiguousarray(offsets, dtype=np.int64),
                                           np.ascontiguousarray(pins, dtype=np.int64), solver.order_, ptr,
                                           kinds, idx, lo, hi, solver.n_model_, max_hidden, max_solutions,
                                           max_nodes)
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
    angle_cols = np.flatnonzero(np.isin(solver.kinds_, ANGLE_KINDS)).astype(np.int64)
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
                        max_solutions: int = 16, max_nodes: int = NODE_BUDGET, min_support: int = 0,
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


def occluded_labellings(solver: Solver, points: np.ndarray, offsets: np.ndarray, rules: LabellingRules,
                        node_budget: int = NODE_BUDGET) -> tuple[np.ndarray, list[np.ndarray]]:
    """(assignment (F, n_model), alternatives) of a batch under ``rules``' occlusion settings (search,
    safe rule, support and margin thresholds): alternatives[f] (k, n_model) the frame's maximal
    labellings in model order when the search found several and finished (else an empty (0, n_model)),
    the choices a later check (verification, subject adaptation) may decide between."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    searched = solve_occluded_many(solver, points, offsets, rules.max_hidden, rules.occlusion_labellings,
                                   node_budget)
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
