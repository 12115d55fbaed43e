"""Subject adaptation, the strategy: label a trial's frames on their own, then check them against the
trial's own person (the prior and the profile are :mod:`mocaplabel.subject`; why it works is told there).

:func:`label_subject` does both passes over a trial; :class:`StreamAdapter` does them causally, one frame
at a time, for a stream. Both are driven by the :class:`~mocaplabel.labelling.Labeller`, which checked
that the model can adapt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..model import LabellingModel, LabellingRules
from ..occluded import occluded_labellings
from ..subject import SubjectProfile, adapted_deviations, feature_medians, fit_profile
from ..verify import agreement, cross_deviations, labelling_row
from .matrix import trusted_rates
from .occlusion import uses_alternatives
from .options import require_adaptable

# frames searched at a time by label_subject (progress granularity)
_CHUNK = 200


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


def _alternatives(model: LabellingModel, profile: SubjectProfile | None, points: np.ndarray,
                  offsets: np.ndarray, alternatives: list[np.ndarray], reads: np.ndarray) -> dict:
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
    cross = cross_deviations(model.verifier, solver, pts, offs, alt_raw, reads,
                             np.flatnonzero(((share < 1.0) & (alt_raw >= 0)).any(axis=1)))
    return {"alt_frame": alt_frame, "alt_raw": alt_raw, "alt_cross": cross,
            "alt_adapted": np.nan_to_num(dev, nan=-np.inf), "alt_share": share}


def _first_pass(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, rules: LabellingRules,
                node_budget: int, reads: np.ndarray, progress: Callable[[float, str], None] | None = None,
                ) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """(raw (F, n), alternatives, cross (F, n)): every frame labelled on its own (in chunks, for
    progress), its maximal labellings, and its markers' cross-subject deviations."""
    n_frames = len(offsets) - 1
    raw = np.full((n_frames, model.solvers[0].n_model_), -1, dtype=np.int64)
    alternatives: list[np.ndarray] = []
    step = max(_CHUNK, n_frames // 20)
    for start in range(0, n_frames, step):
        stop = min(start + step, n_frames)
        chunk = offsets[start:stop + 1]
        raw[start:stop], alts = occluded_labellings(model.solvers[0], points[chunk[0]:chunk[-1]],
                                                    chunk - chunk[0], rules, node_budget)
        alternatives += alts
        if progress:
            progress(0.6 * stop / n_frames, f"frame {stop}/{n_frames}")
    return raw, alternatives, cross_deviations(model.verifier, model.solvers[0], points, offsets, raw, reads)


def _passes(model: LabellingModel, profile: SubjectProfile | None, points: np.ndarray, offsets: np.ndarray,
            rules: LabellingRules,
            reads: np.ndarray, raw: np.ndarray, alternatives: list[np.ndarray],
            cross: np.ndarray) -> SubjectPasses:
    """Pass 2's deviations (against ``profile``; none without one) for the first pass's labellings."""
    alts = _alternatives(model, profile, points, offsets, alternatives, reads) \
        if uses_alternatives(rules) else {}
    if profile is None:
        return SubjectPasses(raw, cross, None, None, None, **alts)
    dev, share = adapted_deviations(model.subject_prior, profile, model.solvers[0], points, offsets, raw)
    return SubjectPasses(raw, cross, profile, np.nan_to_num(dev, nan=-np.inf), share, **alts)


def subject_passes(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, rules: LabellingRules,
                   node_budget: int, progress: Callable[[float, str], None] | None = None,
                   profile_from: np.ndarray | None = None) -> SubjectPasses:
    """Both passes over canonical clouds of one person. ``profile_from`` (F,) bool: the frames the
    profile may use (default all; e.g. to measure how many frames a profile needs). With
    ``rules.min_margin`` or ``rules.min_support`` the alternatives are not used (those floors act on the
    decided labelling only)."""
    require_adaptable(model, rules)
    offsets = np.asarray(offsets, dtype=np.int64)
    reads = model.solvers[0].reads_
    raw, alternatives, cross = _first_pass(model, points, offsets, rules, node_budget, reads, progress)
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


def label_subject(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, rules: LabellingRules,
                  node_budget: int, progress: Callable[[float, str], None] | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, SubjectProfile | None]:
    """Label canonical clouds of *one* person (a trial) with subject adaptation: (assignment (F, n),
    confidence (F, n), profile). Needs an occlusion model with a subject prior. A marker with at least
    ``adapt_min_share`` of its evaluated features profiled is checked against the person
    (``subject_max_deviation``), any other against any new person (the cross-subject verifier at
    ``max_deviation``, when the model has one, whatever ``verify_markers`` says: adaptation was asked
    for, the stricter check is the closer answer). With fewer than ``rules.adapt_min_frames``
    labelled frames there is no person to estimate: every marker gets the cross-subject check and the
    profile is None."""
    passes = subject_passes(model, points, offsets, rules, node_budget, progress)
    assignment = passes.assignment(rules.max_deviation, rules.subject_max_deviation, rules.adapt_min_share)
    if progress:
        progress(1.0, "adapted to the subject" if passes.profile else "too few frames to adapt")
    rate = trusted_rates(model, assignment, rules)
    return assignment, np.where(assignment >= 0, rate, 0.0), passes.profile


class StreamAdapter:
    """Subject adaptation one frame at a time, for a stream of one person (``Labeller.stream``, gRPC
    ``StreamLabels``).

    Each frame is labelled on its own; once ``rules.adapt_min_frames`` frames have been labelled, it is
    also checked against the person profiled from the stream's *earlier* frames (never later ones: an
    answer once sent stays valid). The profile is refitted from pass 1's labels of the last ``window``
    labelled frames whenever they have doubled, at most ``refit_every`` apart: a refit of 500 frames
    takes ≈ 18 ms (a stall of a few frames at 250 Hz), and 200 frames already give the full gain in
    ``bench_subject.py``. Not thread-safe: one adapter per stream, frames in order."""

    def __init__(self, model: LabellingModel, rules: LabellingRules, node_budget: int, *,
                 refit_every: int = 250, window: int = 500) -> None:
        self.model = model
        self.rules = rules
        self.node_budget = node_budget
        self.refit_every = int(refit_every)
        self.window = int(window)
        if self.refit_every < 1 or self.window < 1:
            raise ValueError(f"refit_every and window must be >= 1, not {refit_every!r}, {window!r}")
        require_adaptable(model, self.rules)
        solver = model.solvers[0]
        self._reads = solver.reads_
        self._values = np.full((self.window, len(solver.kinds_)), np.nan, dtype=np.float32)
        self._kept = 0  # frames whose pass-1 labelling went into the window
        self._next_refit = self.rules.adapt_min_frames
        self.profile_: SubjectProfile | None = None

    def label(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(assignment (n,), confidence (n,), adapted): one canonical cloud; ``adapted`` says whether it
        was checked against the profiled person."""
        rules = self.rules
        offsets = np.array([0, len(pts)], dtype=np.int64)
        raw, alternatives, cross = _first_pass(self.model, pts, offsets, rules, self.node_budget, self._reads)
        profile = self.profile_
        passes = _passes(self.model, profile, pts, offsets, rules, self._reads, raw, alternatives, cross)
        assignment = passes.assignment(rules.max_deviation, rules.subject_max_deviation,
                                       rules.adapt_min_share)[0]
        self._remember(pts, np.where(cross[0] > rules.max_deviation, -1, raw[0]))
        rate = trusted_rates(self.model, assignment, rules)
        return assignment, np.where(assignment >= 0, rate, 0.0), profile is not None

    def _remember(self, pts: np.ndarray, first: np.ndarray) -> None:
        on = first >= 0
        if on.any():
            self._values[self._kept % self.window] = labelling_row(self.model.solvers[0], pts, first)
            self._kept += 1
        if self._kept >= max(self._next_refit, 1):
            n = min(self._kept, self.window)
            mean, ok = feature_medians(self._values[:n], self.model.subject_prior.mean,
                                self.rules.adapt_feature_frames)
            self.profile_ = SubjectProfile(mean, ok, n)
            self._next_refit = self._kept + min(self._kept, self.refit_every)
