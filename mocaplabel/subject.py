"""Subject adaptation: verify each frame's labelling against *this* person, estimated from the trial itself.

The per-marker verifier (:mod:`mocaplabel.verify`) must tolerate any new person: every feature's
uncertainty is widened by the spread between training subjects, so a ghost 30-60 mm from where a hidden
marker really is still fits (on held-out walkNorm at 4 hidden + 2 ghosts, most of its remaining false
assignments). A clinic labels whole trials, though, and within one trial the person does not change:
the median of each weak-classifier feature over the trial's confidently labelled frames is that
person's value, and around it only pose and skin motion vary, much less than people differ.

So a model carries a :class:`SubjectPrior`, the *within-subject* Gaussian factor model of its full
solver's features (each training subject's mean removed before the correlation is taken), and a trial is
labelled in two passes (:func:`mocaplabel.labelling.subject.label_subject`):

1. every frame on its own (occlusion search, then the cross-subject verifier when the model has one);
2. :func:`fit_profile` takes each feature's median over the frames of pass 1 that evaluate it (a
   :class:`SubjectProfile`; a feature evaluated in fewer than ``adapt_feature_frames`` frames is not
   profiled), and every marker of pass 1's *unverified* labelling is checked again: against the
   profiled person (over its profiled features, threshold ``subject_max_deviation``) when at least
   ``adapt_min_share`` of its evaluated features are profiled, against any new person (the
   cross-subject verifier) otherwise, so a short trial is never judged on a few noisy medians. Where
   the search found several maximal labellings (the safe rule would leave their disagreements
   occluded) and only some of them fit the person in every marker, the markers those agree on are
   taken: on held-out subjects that more than halves the false occlusions.

No frame order is used: the profile is a median over a set of frames, so shuffling the frames gives the
same profile and, but for a frame at the search's node budget (a batch tries the previous frame's hidden
count first), the same labels; a frame is still labelled by its own geometry only. It needs many frames
of one person; it is a trial-level rule (``LabellingRules.adapt_subject``), not something a single
frame can do (a gRPC stream gets it causally).

This module holds the fitted prior and the profile of a person; the two passes that label with them
are :mod:`mocaplabel.labelling.subject`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import TrainingDataError
from .pool import FeaturePool, evaluate_pool
from .solver import Solver
from .verify import Verifier, factor_model, labelling_row, marker_deviations

__all__ = ["SubjectPrior", "SubjectProfile", "adapted_deviations", "feature_medians", "fit_profile",
           "fit_subject_prior"]

# columns of the feature matrix evaluated at once when profiling a trial (bounds memory for long trials)
_COLUMNS = 256


@dataclass(frozen=True, eq=False)
class SubjectPrior:
    """Within-subject factor model of a solver's P features: ``std`` (P,) the pooled within-subject
    standard deviation (raw units), correlation = loadings @ loadings.T + diag(uniqueness) after each
    subject's mean is removed (``shrinkage`` folded in); ``mean`` (P,) over all training frames, what a
    profile holds for a feature the trial could not profile (such features are not used)."""

    mean: np.ndarray
    std: np.ndarray
    loadings: np.ndarray
    uniqueness: np.ndarray
    shrinkage: float

    def __post_init__(self) -> None:
        p = len(self.mean)
        shapes = (self.std.shape, self.uniqueness.shape)
        if shapes != ((p,), (p,)) or self.loadings.ndim != 2 or self.loadings.shape[0] != p:
            raise ValueError("subject prior arrays of inconsistent shapes")
        finite = all(np.isfinite(a).all() for a in (self.mean, self.std, self.loadings, self.uniqueness))
        if not finite or not (self.std > 0).all() or not (self.uniqueness > 0).all() \
                or not 0.0 <= self.shrinkage < 1.0:
            raise ValueError("subject prior statistics are not finite and positive")

    def to_dict(self) -> dict:
        return {"mean": [float(x) for x in self.mean], "std": [float(x) for x in self.std],
                "loadings": [[float(x) for x in row] for row in self.loadings],
                "uniqueness": [float(x) for x in self.uniqueness], "shrinkage": float(self.shrinkage)}

    @classmethod
    def from_dict(cls, d: dict) -> SubjectPrior:
        """Raises ValueError/KeyError/TypeError on a malformed document (model_io reports it)."""
        loadings = np.array(d["loadings"], dtype=float)
        if loadings.ndim == 1 and loadings.size == 0:
            loadings = loadings.reshape(0, 0)
        return cls(np.array(d["mean"], dtype=float), np.array(d["std"], dtype=float), loadings,
                   np.array(d["uniqueness"], dtype=float), float(d["shrinkage"]))


@dataclass(frozen=True, eq=False)
class SubjectProfile:
    """One person's features estimated from a trial: ``mean`` (P,) raw units (the training mean where
    not profiled), ``profiled`` (P,) whether the trial evaluated the feature in enough frames, ``frames``
    how many frames had any labelled marker."""

    mean: np.ndarray
    profiled: np.ndarray
    frames: int

    def summary(self) -> dict:
        return {"frames": int(self.frames), "features": len(self.mean),
                "profiled": round(float(self.profiled.mean()), 4) if len(self.mean) else 0.0}


def fit_subject_prior(solver: Solver, frames: np.ndarray, groups: np.ndarray, *, rank: int = 10,
                      shrinkage: float = 0.3) -> SubjectPrior:
    """Fit on labelled canonical training frames (F, n_model, 3) and their subject ids (F,); frames
    missing a marker are skipped. Rank and shrinkage as the cross-subject verifier's (chosen there on
    the validation split); two subjects at least, so the within-subject spread is not one person's."""
    complete = np.isfinite(frames[:, solver.markers_]).all(axis=(1, 2))
    vals = evaluate_pool(FeaturePool(solver.kinds_, solver.idx_), frames[complete]).astype(np.float64)
    groups = np.asarray(groups)[complete]
    finite = np.isfinite(vals).all(axis=1)
    vals, groups = vals[finite], groups[finite]
    subjects = np.unique(groups)
    if len(vals) < max(20, 2 * rank) or len(subjects) < 2:
        raise TrainingDataError(f"{len(vals)} complete training frames of {len(subjects)} subject(s) are too "
                                f"few to fit the subject prior (it needs {max(20, 2 * rank)} frames of 2+ "
                                "subjects)")
    means = np.array([vals[groups == s].mean(axis=0) for s in subjects])
    resid = vals - means[np.searchsorted(subjects, groups)]
    std = np.maximum(resid.std(axis=0), 1e-9)
    loadings, unique = factor_model(resid / std, rank)
    return SubjectPrior(vals.mean(axis=0), std, loadings * np.sqrt(1.0 - shrinkage),
                        (1.0 - shrinkage) * unique + shrinkage, float(shrinkage))


def fit_profile(prior: SubjectPrior, solver: Solver, points: np.ndarray, offsets: np.ndarray,
                assignment: np.ndarray, min_frames: int = 10) -> SubjectProfile:
    """The trial's person from its labelled frames: per feature, the median over the frames whose
    labelling (``assignment`` (F, n_model) candidate per marker, -1 none) evaluates it. A median, so a
    few wrong labels among hundreds do not move it, and the order of the frames does not matter."""
    n_frames = len(offsets) - 1
    labelled = np.full((n_frames, solver.n_model_, 3), np.nan)
    for f in range(n_frames):
        on = assignment[f] >= 0
        labelled[f, on] = points[offsets[f]:offsets[f + 1]][assignment[f, on]]
    mean = prior.mean.copy()
    profiled = np.zeros(len(mean), dtype=bool)
    for start in range(0, len(mean), _COLUMNS):
        cols = slice(start, start + _COLUMNS)
        vals = evaluate_pool(FeaturePool(solver.kinds_[cols], solver.idx_[cols]), labelled)
        mean[cols], profiled[cols] = feature_medians(vals, prior.mean[cols], min_frames)
    return SubjectProfile(mean, profiled, int((assignment >= 0).any(axis=1).sum()))


def feature_medians(vals: np.ndarray, fallback: np.ndarray, min_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Per column of ``vals`` (F, P, NaN = not evaluated): the median where at least ``min_frames``
    values exist, else ``fallback``; and which columns those are."""
    ok = np.isfinite(vals).sum(axis=0) >= max(int(min_frames), 1)
    out = np.array(fallback, dtype=np.float64, copy=True)
    if ok.any():
        out[ok] = np.nanmedian(vals[:, ok], axis=0)
    return out, ok


def profile_verifier(prior: SubjectPrior, profile: SubjectProfile) -> Verifier:
    """The verifier of this person: centred on the profile, within-subject spread (only its profiled
    features are meant to be used with it: :func:`adapted_deviations`)."""
    return Verifier(profile.mean, prior.std, prior.loadings, prior.uniqueness, prior.shrinkage, 0.0)


def adapted_deviations(prior: SubjectPrior, profile: SubjectProfile, solver: Solver, points: np.ndarray,
                       offsets: np.ndarray, assignment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(deviation (F, n_model), profiled share (F, n_model)): each assigned marker's deviation from the
    profiled person over the profiled features only (NaN where unassigned or unread), on the verifier's
    normal-deviate scale, and the share of the evaluated features reading the marker that were profiled
    (0 where unassigned). A marker whose share is low is judged on little (features the trial could not
    pin down are left out), so subject adaptation checks it against the cross-subject verifier."""
    verifier, reads = profile_verifier(prior, profile), solver.reads_
    dev = np.full(assignment.shape, np.nan)
    share = np.zeros(assignment.shape)
    for f in range(len(offsets) - 1):
        pts, a = points[offsets[f]:offsets[f + 1]], assignment[f]
        values = labelling_row(solver, pts, a)
        seen = np.isfinite(values)
        total = reads[:, seen].sum(axis=1)
        share[f] = np.where((a >= 0) & (total > 0), reads[:, seen & profile.profiled].sum(axis=1)
                            / np.maximum(total, 1), 0.0)
        dev[f] = marker_deviations(verifier, solver, pts, a, reads, profile.profiled, values)
    return dev, share
