"""Per-marker verification of an occlusion-search labelling: does each assigned point fit where the rest
of the labelled body says that marker should be?

The occlusion search keeps the labellings that assign the most markers, so a hidden marker that a ghost
or a neighbour's point can stand in for *within the subject-tolerant intervals* gets assigned: on
held-out walkNorm subjects about half the false assignments are a ghost given to a truly hidden marker, a
median 75 mm from where it really is. Each interval alone must tolerate a new person; the *combination*
of a marker's features is much tighter, because a body's features are correlated (a long thigh goes with
a long shank, one moved point shifts dozens of features together).

:class:`Verifier` models the solver's standardised weak-classifier features on complete training frames
as a Gaussian with a low-rank correlation (factor model: ``loadings`` (P, r) and ``uniqueness`` (P,),
shrunk towards the identity), small enough to ride in the model file. For an assigned marker ``m`` its
*deviation* is the Mahalanobis distance of the evaluated features that read ``m`` from their Gaussian
*conditioned on the evaluated features that do not read it* (the rest of the body predicts them), put on
one scale for any number of features by the Wilson-Hilferty normal approximation of chi-squared: about
a standard normal deviate for a point that fits, large for one that does not. :func:`verify_assignment`
drops every marker above a threshold (the ``verify_markers`` / ``max_deviation`` rules).

Measured on the validation split (walkNorm, model fitted on 8 subjects, 4 others labelled, 4 hidden + 2
ghosts; ``benchmarks/bench_verify.py``): the deviation separates wrong from right assignments with AUC
0.97-0.98, against 0.94 for the largest unconditioned |z| of a marker's features, 0.86 for their mean z^2
and 0.87 for a full-covariance model of pair distances and height differences; ranks 3/6/10/15/30/80
gave AUC 0.96/0.97/0.98/0.98/0.98/0.98. The threshold trades false assignments for false occlusions
(no separation is clean: a ghost 20-40 mm from the hidden marker's place fits as well as the marker).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import TrainingDataError
from .geometry import N_POINTS
from .kernels import factor_deviations, labelling_values
from .pool import FeaturePool, evaluate_pool
from .solver import Solver

__all__ = ["Verifier", "agreement", "cross_deviations", "factor_model", "fit_verifier", "labelling_row",
           "marker_deviations", "verify_assignment", "verify_occluded"]


@dataclass(frozen=True, eq=False)
class Verifier:
    """Gaussian factor model of a solver's P weak-classifier features: standardise with ``mean``/``std``
    (P,), then covariance = loadings @ loadings.T + diag(uniqueness) (``shrinkage`` and ``between``, how
    it was fitted, are already folded in; see :func:`fit_verifier`)."""

    mean: np.ndarray
    std: np.ndarray
    loadings: np.ndarray
    uniqueness: np.ndarray
    shrinkage: float
    between: float = 0.0

    def __post_init__(self) -> None:
        p = len(self.mean)
        if self.std.shape != (p,) or self.uniqueness.shape != (p,) or self.loadings.ndim != 2 \
                or self.loadings.shape[0] != p:
            raise ValueError("verifier arrays of inconsistent shapes")
        ok = np.isfinite(self.mean).all() and np.isfinite(self.loadings).all() and (self.std > 0).all() \
            and (self.uniqueness > 0).all() and np.isfinite(self.std).all()
        if not ok or not 0.0 <= self.shrinkage < 1.0 or not 0.0 <= self.between < 1e6:
            raise ValueError("verifier statistics are not finite and positive")

    @property
    def rank(self) -> int:
        return int(self.loadings.shape[1])

    def to_dict(self) -> dict:
        return {"mean": [float(x) for x in self.mean], "std": [float(x) for x in self.std],
                "loadings": [[float(x) for x in row] for row in self.loadings],
                "uniqueness": [float(x) for x in self.uniqueness], "shrinkage": float(self.shrinkage),
                "between": float(self.between)}

    @classmethod
    def from_dict(cls, d: dict) -> Verifier:
        """Raises ValueError/KeyError/TypeError on a malformed document (model_io turns that into a
        ModelFormatError)."""
        loadings = np.array(d["loadings"], dtype=float)
        if loadings.ndim == 1 and loadings.size == 0:
            loadings = loadings.reshape(0, 0)
        return cls(np.array(d["mean"], dtype=float), np.array(d["std"], dtype=float), loadings,
                   np.array(d["uniqueness"], dtype=float), float(d["shrinkage"]),
                   float(d.get("between", 0.0)))


def fit_verifier(solver: Solver, frames: np.ndarray, groups: np.ndarray, *, rank: int = 10,
                 shrinkage: float = 0.3, between: float = 3.0) -> Verifier:
    """Fit on labelled canonical training frames (F, n_model, 3) of the solver's *training* subjects and
    their subject ids ``groups`` (F,); frames missing a marker are skipped.

    ``between`` adds that many times each feature's between-subject variance (of the per-subject means)
    to its uniqueness: a new person may be offset in any feature independently (a marker placed
    differently), which the training people's correlations cannot predict. Without it the complete,
    correctly labelled frames of validation subject NP1012 had 26 % of their markers above the
    threshold (the other three: 0 %); with 3, 0.5 %, at the same share of wrong assignments caught.
    ``rank`` 10 and ``shrinkage`` 0.3 were chosen on the same validation split."""
    complete = np.isfinite(frames[:, solver.markers_]).all(axis=(1, 2))
    vals = evaluate_pool(FeaturePool(solver.kinds_, solver.idx_), frames[complete]).astype(np.float64)
    groups = np.asarray(groups)[complete]
    finite = np.isfinite(vals).all(axis=1)
    vals, groups = vals[finite], groups[finite]
    if len(vals) < max(20, 2 * rank):
        raise TrainingDataError(f"{len(vals)} complete training frames are too few to fit the per-marker "
                                f"verifier of an occlusion model (it needs {max(20, 2 * rank)})")
    mean = vals.mean(axis=0)
    std = np.maximum(vals.std(axis=0), 1e-9)
    z = (vals - mean) / std
    loadings, unique = factor_model(z, rank)
    subject_means = np.array([z[groups == g].mean(axis=0) for g in np.unique(groups)])
    spread = subject_means.var(axis=0) if len(subject_means) > 1 else np.zeros(len(mean))
    return Verifier(mean, std, loadings * np.sqrt(1.0 - shrinkage),
                    (1.0 - shrinkage) * unique + shrinkage + between * spread, float(shrinkage),
                    float(between))


def factor_model(z: np.ndarray, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """(loadings (P, r), uniqueness (P,)) of the correlation of standardised samples ``z`` (N, P): its
    top ``rank`` principal components, the rest as independent noise (at least 0.02 each)."""
    corr = np.nan_to_num(np.atleast_2d(np.corrcoef(z, rowvar=False)))
    np.fill_diagonal(corr, 1.0)
    rank = int(min(rank, len(corr)))
    ev, vec = np.linalg.eigh(corr)
    ev, vec = ev[::-1][:rank], vec[:, ::-1][:, :rank]
    loadings = vec * np.sqrt(np.maximum(ev, 0.0))
    return loadings, np.maximum(1.0 - (loadings**2).sum(axis=1), 0.02)


def labelling_row(solver: Solver, pts: np.ndarray, assignment: np.ndarray) -> np.ndarray:
    """(P,) the solver's features on one labelling of cloud ``pts`` (NaN where a marker is unassigned)."""
    assignment = np.ascontiguousarray(assignment, dtype=np.int64)
    cloud = np.ascontiguousarray(pts, dtype=np.float64)
    if assignment.shape != (solver.n_model_,) or cloud.ndim != 2 or cloud.shape[1:] != (3,) \
            or (len(assignment) and assignment.max() >= len(cloud)):
        raise ValueError(f"a labelling of {solver.n_model_} markers into a cloud of {len(cloud)} points was "
                         f"expected, not {assignment.shape} into {cloud.shape}")  # the kernel does not check
    values = np.empty(len(solver.kinds_))
    labelling_values(cloud, assignment, solver.kinds_, solver.idx_, N_POINTS, values)
    return values


def marker_deviations(verifier: Verifier, solver: Solver, pts: np.ndarray, assignment: np.ndarray,
                      reads: np.ndarray | None = None, features: np.ndarray | None = None,
                      values: np.ndarray | None = None) -> np.ndarray:
    """(n_model,) deviation of each assigned marker of ``assignment`` (candidate per model marker, -1
    none) in cloud ``pts``; NaN where unassigned or where no evaluated feature reads the marker.
    ``features`` (P,) bool: use only these features (default all); ``values``: the labelling's
    :func:`labelling_row`, when the caller has it. Compiled (``kernels.factor_deviations``);
    ``tests/core/test_verify.py`` holds the plain numpy definition it is checked against."""
    n_model = len(assignment)
    out = np.full(n_model, np.nan)
    on = np.asarray(assignment) >= 0
    if on.sum() < 3:
        return out
    if len(verifier.mean) != len(solver.kinds_):
        raise ValueError("verifier was fitted for other classifiers than the solver's")
    reads = solver.reads_ if reads is None else reads
    values = labelling_row(solver, pts, assignment) if values is None else values
    use = np.ones(len(values), dtype=np.bool_) if features is None else np.asarray(features, dtype=np.bool_)
    factor_deviations(values, use, verifier.mean, verifier.std, np.ascontiguousarray(verifier.loadings),
                      verifier.uniqueness, reads, on, out)
    return out


def verify_assignment(verifier: Verifier, solver: Solver, pts: np.ndarray, assignment: np.ndarray,
                      max_deviation: float, *, iterative: bool = False,
                      reads: np.ndarray | None = None) -> np.ndarray:
    """In place and returned: unassign every marker whose deviation exceeds ``max_deviation``, all at
    once. ``iterative`` instead drops the worst one and recomputes until none exceeds it; on the
    validation split that was worse (at equal false occlusions 27 vs 10 false assignments of 10,000):
    a wrong point rarely comes alone (a swap, a mirrored body) and the points that fit it are suspect too.
    """
    reads = solver.reads_ if reads is None else reads
    while (assignment >= 0).sum() >= 3:
        dev = np.nan_to_num(marker_deviations(verifier, solver, pts, assignment, reads), nan=-np.inf)
        if not iterative:
            assignment[dev > max_deviation] = -1
            break
        worst = int(np.argmax(dev))
        if dev[worst] <= max_deviation:
            break
        assignment[worst] = -1
    return assignment


def cross_deviations(verifier: Verifier | None, solver: Solver, points: np.ndarray, offsets: np.ndarray,
                     assignment: np.ndarray, reads: np.ndarray | None = None,
                     rows: np.ndarray | None = None) -> np.ndarray:
    """(F, n_model) the cross-subject ``verifier``'s deviation of every assigned marker of labellings
    ``assignment`` (F, n_model) of the clouds (frame f = points[offsets[f]:offsets[f+1]]), -inf where
    unassigned, unread, not in ``rows`` (default all) or without a verifier (None: not fitted)."""
    out = np.full(assignment.shape, -np.inf)
    if verifier is None:
        return out
    reads = solver.reads_ if reads is None else reads
    for f in range(len(offsets) - 1) if rows is None else rows:
        out[f] = marker_deviations(verifier, solver, points[offsets[f]:offsets[f + 1]], assignment[f], reads)
    return np.nan_to_num(out, nan=-np.inf)


def agreement(labellings: np.ndarray, fits: np.ndarray) -> np.ndarray | None:
    """The choice between a frame's maximal labellings (k, n_model): when only some ``fits`` (k,), what
    those agree on (-1 where they differ); None when all or none fit (the decided labelling stands).
    A subset of one labelling, so never one candidate for two markers."""
    if not 0 < fits.sum() < len(fits):
        return None
    good = labellings[fits]
    return np.where((good == good[0]).all(axis=0) & (good[0] >= 0), good[0], -1)


def verify_occluded(verifier: Verifier, solver: Solver, points: np.ndarray, offsets: np.ndarray,
                    assignment: np.ndarray, max_deviation: float,
                    alternatives: list[np.ndarray] | None = None) -> None:
    """The ``verify_markers`` rule on an occlusion-search batch (assignment (F, n_model), in place):
    markers deviating by more than ``max_deviation`` are left unassigned. ``alternatives[f]``
    (``occluded.occluded_labellings``): the frame's maximal labellings when the search found several;
    when only some of them pass the check in every marker, the markers those agree on are taken, as
    subject adaptation does (measured on validation subjects at 4 + 2: FO 20.1 -> 11.5 % at about the
    same FA)."""
    reads = solver.reads_
    for f in range(len(offsets) - 1):
        pts = points[offsets[f]:offsets[f + 1]]
        verify_assignment(verifier, solver, pts, assignment[f], max_deviation, reads=reads)
        alts = alternatives[f] if alternatives is not None else ()
        if len(alts):
            dev = cross_deviations(verifier, solver, np.tile(pts, (len(alts), 1)),
                                   np.arange(len(alts) + 1) * len(pts), alts, reads)
            chosen = agreement(alts, ~((dev > max_deviation) & (alts >= 0)).any(axis=1))
            if chosen is not None:
                assignment[f] = chosen
