"""Subject adaptation: verify each frame's labelling against *this* person, estimated from the trial itself.

The per-marker verifier (:mod:`mocaplabel.verify`) must tolerate any new person: every feature's
uncertainty is widened by the spread between training subjects, so a ghost 30-60 mm from where a hidden
marker really is still fits (on held-out walkNorm at 4 hidden + 2 ghosts, most of its remaining false
assignments). A clinic labels whole trials, though, and within one trial the person does not change:
the median of each weak-classifier feature over the trial's confidently labelled frames is that
person's value, and around it only pose and skin motion vary, an order of magnitude less.

So a model carries a :class:`SubjectPrior`, the *within-subject* Gaussian factor model of its full
solver's features (each training subject's mean removed before the correlation is taken), and a trial is
labelled in two passes (:func:`label_subject`):

1. every frame on its own (occlusion search, then the cross-subject verifier when the model has one);
2. :func:`fit_profile` takes each feature's median over the frames of pass 1 that evaluate it (a
   :class:`SubjectProfile`; features evaluated in fewer than ``min_frames`` frames keep the training
   mean with the between-subject spread added back), and every marker of pass 1's *unverified*
   labelling whose deviation from the profile exceeds ``subject_max_deviation`` is left unassigned.

No frame order is used: the profile is a median over a set of frames, so shuffling the frames changes
nothing, and a frame is still labelled by its own geometry only. It needs many frames of one person;
it is a trial-level rule (``LabellingRules.adapt_subject``), not something ``label`` of a single frame
can do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .pool import FeaturePool, evaluate_pool
from .verify import Verifier, factor_model, marker_deviations

__all__ = ["SubjectPrior", "SubjectProfile", "adapted_deviations", "fit_profile", "fit_subject_prior",
           "label_subject"]

# frames searched at a time by label_subject (progress granularity)
_CHUNK = 200
# columns of the feature matrix evaluated at once when profiling a trial (bounds memory for long trials)
_COLUMNS = 256


@dataclass(frozen=True, eq=False)
class SubjectPrior:
    """Within-subject factor model of a solver's P features: ``std`` (P,) the pooled within-subject
    standard deviation (raw units), correlation = loadings @ loadings.T + diag(uniqueness) after each
    subject's mean is removed (``shrinkage`` folded in); ``mean`` (P,) over all training frames and
    ``between`` (P,) the variance of the per-subject means in within-subject units, both used only for
    features a trial cannot profile."""

    mean: np.ndarray
    std: np.ndarray
    loadings: np.ndarray
    uniqueness: np.ndarray
    between: np.ndarray
    shrinkage: float

    def __post_init__(self) -> None:
        p = len(self.mean)
        shapes = (self.std.shape, self.uniqueness.shape, self.between.shape)
        if shapes != ((p,), (p,), (p,)) or self.loadings.ndim != 2 or self.loadings.shape[0] != p:
            raise ValueError("subject prior arrays of inconsistent shapes")
        finite = all(np.isfinite(a).all() for a in (self.mean, self.std, self.loadings, self.uniqueness,
                                                    self.between))
        if not finite or not (self.std > 0).all() or not (self.uniqueness > 0).all() \
                or not (self.between >= 0).all() or not 0.0 <= self.shrinkage < 1.0:
            raise ValueError("subject prior statistics are not finite and positive")

    def to_dict(self) -> dict:
        return {"mean": [float(x) for x in self.mean], "std": [float(x) for x in self.std],
                "loadings": [[float(x) for x in row] for row in self.loadings],
                "uniqueness": [float(x) for x in self.uniqueness],
                "between": [float(x) for x in self.between], "shrinkage": float(self.shrinkage)}

    @classmethod
    def from_dict(cls, d: dict) -> SubjectPrior:
        """Raises ValueError/KeyError/TypeError on a malformed document (model_io reports it)."""
        loadings = np.array(d["loadings"], dtype=float)
        if loadings.ndim == 1 and loadings.size == 0:
            loadings = loadings.reshape(0, 0)
        return cls(np.array(d["mean"], dtype=float), np.array(d["std"], dtype=float), loadings,
                   np.array(d["uniqueness"], dtype=float), np.array(d["between"], dtype=float),
                   float(d["shrinkage"]))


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


def fit_subject_prior(solver, frames: np.ndarray, groups: np.ndarray, *, rank: int = 10,
                      shrinkage: float = 0.3) -> SubjectPrior:
    """Fit on labelled canonical training frames (F, n_model, 3) and their subject ids (F,); frames
    missing a marker are skipped. Rank and shrinkage as the cross-subject verifier's (chosen there on
    the validation split); two subjects at least, since the between-subject spread is part of it."""
    from .errors import TrainingDataError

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
    between = means.var(axis=0) / std**2
    return SubjectPrior(vals.mean(axis=0), std, loadings * np.sqrt(1.0 - shrinkage),
                        (1.0 - shrinkage) * unique + shrinkage, between, float(shrinkage))


def fit_profile(prior: SubjectPrior, solver, points: np.ndarray, offsets: np.ndarray,
                assignment: np.ndarray, min_frames: int = 20) -> SubjectProfile:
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
        count = np.isfinite(vals).sum(axis=0)
        ok = count >= max(int(min_frames), 1)
        if ok.any():
            mean[start:start + len(ok)][ok] = np.nanmedian(vals[:, ok], axis=0)
        profiled[start:start + len(ok)] = ok
    return SubjectProfile(mean, profiled, int((assignment >= 0).any(axis=1).sum()))


def profile_verifier(prior: SubjectPrior, profile: SubjectProfile) -> Verifier:
    """The verifier of this person: centred on the profile, within-subject spread; a feature the trial
    could not profile gets the between-subject spread back (it may sit anywhere a new person's does)."""
    unique = prior.uniqueness + np.where(profile.profiled, 0.0, 3.0 * prior.between)
    return Verifier(profile.mean, prior.std, prior.loadings, unique, prior.shrinkage, 0.0)


def adapted_deviations(prior: SubjectPrior, profile: SubjectProfile, solver, points: np.ndarray,
                       offsets: np.ndarray, assignment: np.ndarray) -> np.ndarray:
    """(F, n_model) each assigned marker's deviation from the profiled person (NaN where unassigned or
    unread), on the verifier's normal-deviate scale."""
    from .verify import _reads

    verifier, reads = profile_verifier(prior, profile), _reads(solver)
    return np.array([marker_deviations(verifier, solver, points[offsets[f]:offsets[f + 1]], assignment[f],
                                       reads) for f in range(len(offsets) - 1)]).reshape(assignment.shape)


def label_subject(model, points: np.ndarray, offsets: np.ndarray, rules=None,
                  progress: Callable[[float, str], None] | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, SubjectProfile | None]:
    """Label canonical clouds of *one* person (a trial) with subject adaptation: (assignment (F, n),
    confidence (F, n), profile). Needs an occlusion model with a subject prior. With fewer than
    ``rules.adapt_min_frames`` labelled frames there is no person to estimate: the frames get the
    per-frame answer (cross-subject verification as the rules say) and the profile is None."""
    import dataclasses

    from .errors import ModelFormatError
    from .occluded import _trusted_rates, occluded_labels
    from .verify import verify_occluded

    rules = rules or model.rules
    if not rules.occlusion_search or model.subject_prior is None:
        raise ModelFormatError("subject adaptation needs an occlusion-search model with a fitted subject "
                               "prior (mocaplabel train --occlusion-search, from 2 or more subjects)")
    offsets = np.asarray(offsets, dtype=np.int64)
    n_frames = len(offsets) - 1
    raw = np.full((n_frames, model.solvers[0].n_model_), -1, dtype=np.int64)
    step = max(_CHUNK, n_frames // 20)
    for start in range(0, n_frames, step):  # in chunks, for progress
        stop = min(start + step, n_frames)
        chunk = offsets[start:stop + 1]
        raw[start:stop] = occluded_labels(model.solvers[0], points[chunk[0]:chunk[-1]], chunk - chunk[0],
                                          rules)
        if progress:
            progress(0.8 * stop / n_frames, f"frame {stop}/{n_frames}")
    first = raw.copy()
    if model.verifier is not None:
        verify_occluded(model, points, offsets, first, dataclasses.replace(rules, verify_markers=True))
    profile = None
    if int((first >= 0).any(axis=1).sum()) >= rules.adapt_min_frames:
        profile = fit_profile(model.subject_prior, model.solvers[0], points, offsets, first,
                              rules.adapt_min_frames)
        dev = adapted_deviations(model.subject_prior, profile, model.solvers[0], points, offsets, raw)
        raw[np.nan_to_num(dev, nan=-np.inf) > rules.subject_max_deviation] = -1
        if progress:
            progress(1.0, f"adapted to the subject ({profile.frames} frames)")
        assignment = raw
    else:
        assignment = raw
        verify_occluded(model, points, offsets, assignment, rules)
    rate = _trusted_rates(model, assignment, rules)
    return assignment, np.where(assignment >= 0, rate, 0.0), profile
