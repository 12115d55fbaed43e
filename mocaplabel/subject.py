"""Subject adaptation: verify each frame's labelling against *this* person, estimated from the trial itself.

The per-marker verifier (:mod:`mocaplabel.verify`) must tolerate any new person: every feature's
uncertainty is widened by the spread between training subjects, so a ghost 30-60 mm from where a hidden
marker really is still fits (on held-out walkNorm at 4 hidden + 2 ghosts, most of its remaining false
assignments). A clinic labels whole trials, though, and within one trial the person does not change:
the median of each weak-classifier feature over the trial's confidently labelled frames is that
person's value, and around it only pose and skin motion vary, much less than people differ.

So a model carries a :class:`SubjectPrior`, the *within-subject* Gaussian factor model of its full
solver's features (each training subject's mean removed before the correlation is taken), and a trial is
labelled in two passes (:func:`label_subject`):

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
of one person; it is a trial-level rule (``LabellingRules.adapt_subject``), not something ``label`` of
a single frame can do (a gRPC stream gets it causally: :class:`StreamAdapter`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .pool import FeaturePool, evaluate_pool
from .verify import Verifier, agreement, cross_deviations, factor_model, labelling_row, marker_deviations

__all__ = ["StreamAdapter", "SubjectPasses", "SubjectPrior", "SubjectProfile", "adapted_deviations",
           "fit_profile", "fit_subject_prior", "label_subject", "subject_passes"]

# frames searched at a time by label_subject (progress granularity)
_CHUNK = 200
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


def fit_subject_prior(solver, frames: np.ndarray, groups: np.ndarray, *, rank: int = 10,
                      shrinkage: float = 0.3) -> SubjectPrior:
    """Fit on labelled canonical training frames (F, n_model, 3) and their subject ids (F,); frames
    missing a marker are skipped. Rank and shrinkage as the cross-subject verifier's (chosen there on
    the validation split); two subjects at least, so the within-subject spread is not one person's."""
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
    return SubjectPrior(vals.mean(axis=0), std, loadings * np.sqrt(1.0 - shrinkage),
                        (1.0 - shrinkage) * unique + shrinkage, float(shrinkage))


def fit_profile(prior: SubjectPrior, solver, points: np.ndarray, offsets: np.ndarray,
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
        mean[cols], profiled[cols] = _medians(vals, prior.mean[cols], min_frames)
    return SubjectProfile(mean, profiled, int((assignment >= 0).any(axis=1).sum()))


def _medians(vals: np.ndarray, fallback: np.ndarray, min_frames: int) -> tuple[np.ndarray, np.ndarray]:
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


def adapted_deviations(prior: SubjectPrior, profile: SubjectProfile, solver, points: np.ndarray,
                       offsets: np.ndarray, assignment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(deviation (F, n_model), profiled share (F, n_model)): each assigned marker's deviation from the
    profiled person over the profiled features only (NaN where unassigned or unread), on the verifier's
    normal-deviate scale, and the share of the evaluated features reading the marker that were profiled
    (0 where unassigned). A marker whose share is low is judged on little (features the trial could not
    pin down are left out), so :func:`label_subject` checks it against the cross-subject verifier."""
    from .verify import _reads, labelling_row

    verifier, reads = profile_verifier(prior, profile), _reads(solver)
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


@dataclass(frozen=True, eq=False)
class SubjectPasses:
    """What subject adaptation decides from, for one trial: ``raw`` (F, n) the occlusion search's
    labelling; ``cross`` (F, n) its markers' cross-subject deviations (-inf where unassigned or the model
    has no verifier); ``profile`` (None: too few frames); ``adapted`` and ``share`` (F, n) from
    :func:`adapted_deviations` (None without a profile). ``alt_*``: the same for every maximal labelling
    of the frames whose search found several (``alt_frame`` (K,) the frame of each). :meth:`assignment`
    applies the thresholds, so one set of passes measures every threshold."""

    raw: np.ndarray
    cross: np.ndarray
    profile: SubjectProfile | None
    adapted: np.ndarray | None
    share: np.ndarray | None
    alt_frame: np.ndarray | None = None
    alt_raw: np.ndarray | None = None
    alt_cross: np.ndarray | None = None
    alt_adapted: np.ndarray | None = None
    alt_share: np.ndarray | None = None

    def assignment(self, max_deviation: float, subject_max_deviation: float,
                   min_share: float = 0.5) -> np.ndarray:
        """Markers with at least ``min_share`` of their evaluated features profiled against the person,
        the rest (and every marker without a profile) against any new person. Where the search found
        several maximal labellings and only some fit the person in every marker, the markers those
        agree on are taken instead: the person decides what the frame's geometry alone could not."""
        cross = self.cross > max_deviation
        if self.profile is None:  # every marker against any new person (``verify.verify_occluded``)
            drop = cross
        else:
            drop = np.where(self._judged(self.share, min_share), self.adapted > subject_max_deviation, cross)
        out = np.where(drop, -1, self.raw)
        if self.alt_frame is None or not len(self.alt_frame):
            return out
        if self.profile is None:
            alt_drop = self.alt_cross > max_deviation
        else:
            alt_drop = np.where(self._judged(self.alt_share, min_share),
                                self.alt_adapted > subject_max_deviation, self.alt_cross > max_deviation)
        alt_drop &= self.alt_raw >= 0
        fits = ~alt_drop.any(axis=1)
        starts = np.flatnonzero(np.r_[True, self.alt_frame[1:] != self.alt_frame[:-1]])
        for lo, hi in zip(starts, np.r_[starts[1:], len(self.alt_frame)], strict=True):
            chosen = agreement(self.alt_raw[lo:hi], fits[lo:hi])
            if chosen is not None:
                out[self.alt_frame[lo]] = chosen
        return out

    @staticmethod
    def _judged(share: np.ndarray, min_share: float) -> np.ndarray:
        """Markers judged against the person: enough of their features profiled, and at least one."""
        return (share >= min_share) & (share > 0)


def _uses_alternatives(rules) -> bool:
    """The choice between maximal labellings stands in for the safe rule's agreement; the margin and
    support floors act on the decided labelling only, so with either of them on it is not made."""
    return rules.min_margin <= 0 and rules.min_support <= 0


def _alternatives(model, profile: SubjectProfile | None, points: np.ndarray, offsets: np.ndarray,
                  alternatives: list[np.ndarray], reads: np.ndarray) -> dict:
    """The ``alt_*`` fields of :class:`SubjectPasses` for the frames with several maximal labellings.
    A labelling's cross-subject deviations are computed only when some marker of it is not fully
    profiled (only those are ever judged by them, whatever ``adapt_min_share``), or without a profile;
    else -inf."""
    frames = [f for f, alt in enumerate(alternatives) if len(alt)]
    solver = model.solvers[0]
    n = solver.n_model_
    if not frames:
        return {"alt_frame": np.zeros(0, dtype=np.int64), "alt_raw": np.zeros((0, n), dtype=np.int64),
                "alt_cross": np.zeros((0, n)), "alt_adapted": np.zeros((0, n)), "alt_share": np.zeros((0, n))}
    alt_frame = np.concatenate([np.full(len(alternatives[f]), f) for f in frames])
    alt_raw = np.concatenate([alternatives[f] for f in frames])
    # each alternative as its own "frame" of the cloud it labels
    spans = [(offsets[f], offsets[f + 1]) for f in alt_frame]
    pts = np.concatenate([points[a:b] for a, b in spans])
    offs = np.concatenate([[0], np.cumsum([b - a for a, b in spans])])
    if profile is None:
        dev, share = np.full(alt_raw.shape, -np.inf), np.zeros(alt_raw.shape)
    else:
        dev, share = adapted_deviations(model.subject_prior, profile, solver, pts, offs, alt_raw)
    cross = cross_deviations(model, pts, offs, alt_raw, reads,
                             np.flatnonzero(((share < 1.0) & (alt_raw >= 0)).any(axis=1)))
    return {"alt_frame": alt_frame, "alt_raw": alt_raw, "alt_cross": cross,
            "alt_adapted": np.nan_to_num(dev, nan=-np.inf), "alt_share": share}


def _require_adaptable(model, rules) -> None:
    from .errors import ModelFormatError

    if not rules.occlusion_search or model.subject_prior is None:
        raise ModelFormatError("subject adaptation needs an occlusion-search model with a fitted subject "
                               "prior (mocaplabel train --occlusion-search, from 2 or more subjects)")


def _first_pass(model, points: np.ndarray, offsets: np.ndarray, rules, reads: np.ndarray,
                progress: Callable[[float, str], None] | None = None):
    """(raw (F, n), alternatives, cross (F, n)): every frame labelled on its own (in chunks, for
    progress), its maximal labellings, and its markers' cross-subject deviations."""
    from .occluded import occluded_labellings

    n_frames = len(offsets) - 1
    raw = np.full((n_frames, model.solvers[0].n_model_), -1, dtype=np.int64)
    alternatives: list[np.ndarray] = []
    step = max(_CHUNK, n_frames // 20)
    for start in range(0, n_frames, step):
        stop = min(start + step, n_frames)
        chunk = offsets[start:stop + 1]
        raw[start:stop], alts = occluded_labellings(model.solvers[0], points[chunk[0]:chunk[-1]],
                                                    chunk - chunk[0], rules)
        alternatives += alts
        if progress:
            progress(0.6 * stop / n_frames, f"frame {stop}/{n_frames}")
    return raw, alternatives, cross_deviations(model, points, offsets, raw, reads)


def _passes(model, profile: SubjectProfile | None, points: np.ndarray, offsets: np.ndarray, rules,
            reads: np.ndarray, raw: np.ndarray, alternatives: list[np.ndarray],
            cross: np.ndarray) -> SubjectPasses:
    """Pass 2's deviations (against ``profile``; none without one) for the first pass's labellings."""
    alts = _alternatives(model, profile, points, offsets, alternatives, reads) \
        if _uses_alternatives(rules) else {}
    if profile is None:
        return SubjectPasses(raw, cross, None, None, None, **alts)
    dev, share = adapted_deviations(model.subject_prior, profile, model.solvers[0], points, offsets, raw)
    return SubjectPasses(raw, cross, profile, np.nan_to_num(dev, nan=-np.inf), share, **alts)


def subject_passes(model, points: np.ndarray, offsets: np.ndarray, rules=None,
                   progress: Callable[[float, str], None] | None = None,
                   profile_from: np.ndarray | None = None) -> SubjectPasses:
    """Both passes over canonical clouds of one person. ``profile_from`` (F,) bool: the frames the
    profile may use (default all; e.g. to measure how many frames a profile needs). With
    ``rules.min_margin`` or ``rules.min_support`` the alternatives are not used (those floors act on the
    decided labelling only)."""
    from .verify import _reads

    rules = rules or model.rules
    _require_adaptable(model, rules)
    offsets = np.asarray(offsets, dtype=np.int64)
    reads = _reads(model.solvers[0])
    raw, alternatives, cross = _first_pass(model, points, offsets, rules, reads, progress)
    first = np.where(cross > rules.max_deviation, -1, raw)
    if profile_from is not None:
        first[~np.asarray(profile_from, dtype=bool)] = -1
    profile = None
    if int((first >= 0).any(axis=1).sum()) >= rules.adapt_min_frames:
        profile = fit_profile(model.subject_prior, model.solvers[0], points, offsets, first,
                              rules.adapt_feature_frames)
        if progress:
            progress(0.8, f"profiled the subject from {profile.frames} frames")
    return _passes(model, profile, points, offsets, rules, reads, raw, alternatives, cross)


def label_subject(model, points: np.ndarray, offsets: np.ndarray, rules=None,
                  progress: Callable[[float, str], None] | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, SubjectProfile | None]:
    """Label canonical clouds of *one* person (a trial) with subject adaptation: (assignment (F, n),
    confidence (F, n), profile). Needs an occlusion model with a subject prior. A marker with at least
    ``adapt_min_share`` of its evaluated features profiled is checked against the person
    (``subject_max_deviation``), any other against any new person (the cross-subject verifier at
    ``max_deviation``, when the model has one, whatever ``verify_markers`` says: adaptation was asked
    for, the stricter check is the closer answer). With fewer than ``rules.adapt_min_frames``
    labelled frames there is no person to estimate: every marker gets the cross-subject check and the
    profile is None."""
    from .occluded import _trusted_rates

    rules = rules or model.rules
    passes = subject_passes(model, points, offsets, rules, progress)
    assignment = passes.assignment(rules.max_deviation, rules.subject_max_deviation, rules.adapt_min_share)
    if progress:
        progress(1.0, "adapted to the subject" if passes.profile else "too few frames to adapt")
    rate = _trusted_rates(model, assignment, rules)
    return assignment, np.where(assignment >= 0, rate, 0.0), passes.profile


class StreamAdapter:
    """Subject adaptation one frame at a time, for a stream of one person (gRPC ``StreamLabels``).

    Each frame is labelled on its own; once ``rules.adapt_min_frames`` frames have been labelled, it is
    also checked against the person profiled from the stream's *earlier* frames (never later ones: an
    answer once sent stays valid). The profile is refitted from pass 1's labels of the last ``window``
    labelled frames whenever they have doubled, at most ``refit_every`` apart: a refit of 500 frames
    takes ≈ 18 ms (a stall of a few frames at 250 Hz), and 200 frames already give the full gain in
    ``bench_subject.py``. Not thread-safe: one adapter per stream, frames in order."""

    def __init__(self, model, rules=None, *, refit_every: int = 250, window: int = 500) -> None:
        from .verify import _reads

        self.model = model
        self.rules = rules or model.rules
        self.refit_every = int(refit_every)
        self.window = int(window)
        if self.refit_every < 1 or self.window < 1:
            raise ValueError(f"refit_every and window must be >= 1, not {refit_every!r}, {window!r}")
        _require_adaptable(model, self.rules)
        solver = model.solvers[0]
        self._reads = _reads(solver)
        self._values = np.full((self.window, len(solver.kinds_)), np.nan, dtype=np.float32)
        self._kept = 0  # frames whose pass-1 labelling went into the window
        self._next_refit = self.rules.adapt_min_frames
        self.profile_: SubjectProfile | None = None

    def label(self, cloud: np.ndarray, vertical_axis: int = 2) -> tuple[np.ndarray, np.ndarray, bool]:
        """(assignment (n,), confidence (n,), adapted): one frame in the client's axes (as ``label``);
        ``adapted`` says whether it was checked against the profiled person."""
        from .geometry import to_canonical
        from .occluded import _trusted_rates
        from .trial import as_cloud

        rules = self.rules
        pts = to_canonical(as_cloud(cloud), vertical_axis)
        offsets = np.array([0, len(pts)], dtype=np.int64)
        raw, alternatives, cross = _first_pass(self.model, pts, offsets, rules, self._reads)
        profile = self.profile_
        passes = _passes(self.model, profile, pts, offsets, rules, self._reads, raw, alternatives, cross)
        assignment = passes.assignment(rules.max_deviation, rules.subject_max_deviation,
                                       rules.adapt_min_share)[0]
        self._remember(pts, np.where(cross[0] > rules.max_deviation, -1, raw[0]))
        rate = _trusted_rates(self.model, assignment, rules)
        return assignment, np.where(assignment >= 0, rate, 0.0), profile is not None

    def _remember(self, pts: np.ndarray, first: np.ndarray) -> None:
        on = first >= 0
        if on.any():
            self._values[self._kept % self.window] = labelling_row(self.model.solvers[0], pts, first)
            self._kept += 1
        if self._kept >= max(self._next_refit, 1):
            n = min(self._kept, self.window)
            mean, ok = _medians(self._values[:n], self.model.subject_prior.mean,
                                self.rules.adapt_feature_frames)
            self.profile_ = SubjectProfile(mean, ok, n)
            self._next_refit = self._kept + min(self._kept, self.refit_every)
