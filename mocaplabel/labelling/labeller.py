"""The Labeller: the one object that labels, for every entry point (CLI, REST, gRPC, jobs, eval, benchmarks).

``Labeller(model, options)`` resolves and checks the options once (:mod:`.options`), then labels a
frame, a batch of frames, the clouds of one person (a trial, adapted to its subject when asked), a
whole :class:`~mocaplabel.trial.Trial`, or a causal stream. A frame is a batch of one. Which strategy
runs is the model's and the options' business: the labelling matrix (:mod:`.matrix`) or the occlusion
search (:mod:`.occlusion`) per frame, subject adaptation (:mod:`.subject`) over a trial or a stream,
temporal consolidation (:mod:`.consolidate`) over a trial. A model by body part is labelled by one
Labeller per part and the answers merged (:mod:`.parts`), so every call and transport stays the same.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..coverage import explain_coverage
from ..geometry import orient_up, to_canonical
from ..markers.auto import computed_channels
from ..model import LabellingModel, LabellingRules
from ..trial import MAX_CANDIDATES, FrameLabels, Trial, as_cloud
from .consolidate import consolidate_trial
from .matrix import full_answers, matrix_labels
from .occlusion import occlusion_labels
from .options import LabellingOptions, Resolved, resolve
from .parts import merge, merge_channel_maps
from .result import TrialLabels
from .subject import StreamAdapter, label_subject
from .trajectories import label_trajectories, voting_pays

Progress = Callable[[float, str], None]


def _offsets(sizes: Sequence[int]) -> np.ndarray:
    return np.r_[0, np.cumsum(np.asarray(sizes, dtype=np.int64))].astype(np.int64)


def _gave_up(subject: dict | None, why: list[str], whose: str = "the model's markers") -> list[str]:
    """The trajectory vote's give-up (:func:`.trajectories.label_trajectories`) in a clinician's words,
    for the low-coverage explanation (none when coverage was fine: ``why`` empty)."""
    if not why or not subject or not subject.get("gave_up"):
        return []
    return [f"{whose} could not be found in any frame tried: the search gave up on this capture, whose "
            "points do not take the shape of this marker set on a person (another marker set, another "
            "motion, or points that are not markers)"]


class Labeller:
    """Labels with ``model`` under ``options`` (default: the model's own rules; subject adaptation when
    the model can adapt). Raises :class:`~mocaplabel.labelling.OptionsError` at construction for options
    that are unknown, contradictory or that the model cannot honour. Stateless after construction, so one
    Labeller serves any number of threads (a stream keeps its own state: :meth:`stream`)."""

    def __init__(self, model: LabellingModel, options: LabellingOptions | None = None) -> None:
        self.model = model
        self.options = options or LabellingOptions()
        # a model by body part: one Labeller per part, each resolving the options against its own model
        self.parts: tuple[Labeller, ...] = tuple(Labeller(p, self.options) for p in model.parts)
        self.columns = tuple(model.marker_model.columns_of(p.marker_model) for p in model.parts)
        if self.parts:
            self.settings: Resolved = replace(self.parts[0].settings,
                                              adapt_subject=all(p.adapts for p in self.parts))
        else:
            self.settings = resolve(model, self.options)

    def _merge(self, answers: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        return merge(self.model.marker_model.n, self.columns, [a for a, _ in answers],
                     [c for _, c in answers])

    def _part_names(self) -> list[str]:
        return [p.model.marker_model.name.rsplit(".", 1)[-1] for p in self.parts]

    def _subject_summary(self, summaries: Sequence[dict | None]) -> dict:
        """The parts' subject summaries under ``parts``, and the keys every surface reads of one:
        ``frames`` the fewest a part was profiled from (0: some part too few), ``features`` summed,
        ``profiled`` their share over all parts' features."""
        got = [s or {"frames": 0, "features": 0, "profiled": 0.0} for s in summaries]
        features = sum(int(s.get("features", 0)) for s in got)
        profiled = sum(float(s.get("profiled", 0.0)) * int(s.get("features", 0)) for s in got)
        return {"frames": min(int(s.get("frames", 0)) for s in got), "features": features,
                "profiled": round(profiled / features, 4) if features else 0.0,
                "parts": dict(zip(self._part_names(), summaries, strict=True))}

    @property
    def rules(self) -> LabellingRules:
        """The rules every frame is labelled under (the model's, with the options' overrides)."""
        return self.settings.rules

    @property
    def markers(self) -> tuple[str, ...]:
        return self.model.marker_model.markers

    @property
    def adapts(self) -> bool:
        """Whether trials and streams are checked against their own person."""
        return self.settings.adapt_subject

    # -- frames -----------------------------------------------------------------------------------------

    def label_frames(self, points: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Canonical clouds (frame f = points[offsets[f]:offsets[f+1]], mm, vertical = last axis), each
        labelled on its own: (assignment (F, n) candidate index per marker, -1 none; confidence (F, n)).
        What ``mocaplabel eval`` measures, and what every frame of production goes through."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        if self.parts:
            return self._merge([p.label_frames(points, offsets) for p in self.parts])
        s = self.settings
        if s.rules.occlusion_search:
            return occlusion_labels(self.model, points, offsets, s.rules, s.node_budget)
        props = full_answers(self.model, points, offsets, s.node_budget)
        return matrix_labels(self.model, points, offsets, props, s.rules)

    def label_batch(self, clouds: Sequence[np.ndarray], vertical_axis: int = 2) -> list[FrameLabels]:
        """Clouds (m_i, 3) mm in the caller's axes (``vertical_axis`` up), each labelled on its own."""
        canonical = [to_canonical(as_cloud(c), vertical_axis) for c in clouds]
        if not canonical:
            return []
        assignment, confidence = self.label_frames(np.concatenate(canonical),
                                                   _offsets([len(c) for c in canonical]))
        return [FrameLabels(a, c) for a, c in zip(assignment, confidence, strict=True)]

    def label_frame(self, cloud: np.ndarray, vertical_axis: int = 2) -> FrameLabels:
        """One cloud (m, 3) mm in the caller's axes: a batch of one (a single frame never adapts)."""
        pts = to_canonical(as_cloud(cloud), vertical_axis)
        assignment, confidence = self.label_frames(pts, np.array([0, len(pts)], dtype=np.int64))
        return FrameLabels(assignment[0], confidence[0])

    # -- one person -------------------------------------------------------------------------------------

    def label_sequence(self, points: np.ndarray, offsets: np.ndarray, progress: Progress | None = None,
                       channels: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict | None]:
        """Canonical clouds of *one* person (a trial's frames, in any order): :meth:`label_frames`, then,
        when the Labeller adapts, checked against the person the clouds show. ``channels``
        (len(points),): each point's trajectory, as a trial's channels keep it; with them, clouds that
        hold far more points than the model has markers (a whole capture) are labelled by trajectory
        voting (:mod:`.trajectories`). Returns (assignment, confidence, subject summary or None when not
        adapted; ``frames`` 0: too few frames)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        if self.parts:
            return self._label_parts(points, offsets, progress, channels)
        s = self.settings
        voted = None
        if s.adapt_subject and channels is not None and voting_pays(self.model, offsets, s.rules):
            voted = label_trajectories(self.model, points, offsets, channels, s.rules, progress,
                                       node_budget=s.node_budget)
        if voted is not None:
            a, c, profile, votes = voted
            summary = profile.summary() if profile is not None else \
                {"frames": 0, "features": len(self.model.solvers[0].kinds_), "profiled": 0.0}
            return a, c, {**summary, **votes}
        if s.adapt_subject:
            a, c, profile = label_subject(self.model, points, offsets, s.rules, s.node_budget, progress)
            summary = profile.summary() if profile is not None else \
                {"frames": 0, "features": len(self.model.solvers[0].kinds_), "profiled": 0.0}
            return a, c, summary
        n_frames = len(offsets) - 1
        assignment = np.full((n_frames, self.model.marker_model.n), -1, dtype=np.int64)
        confidence = np.zeros(assignment.shape)
        step = max(1, -(-n_frames // 50))  # ~50 progress reports, batches large enough to amortise
        for start in range(0, n_frames, step):
            stop = min(start + step, n_frames)
            chunk = offsets[start:stop + 1]
            assignment[start:stop], confidence[start:stop] = self.label_frames(points[chunk[0]:chunk[-1]],
                                                                               chunk - chunk[0])
            if progress:
                progress(stop / n_frames, f"frame {stop}/{n_frames}")
        return assignment, confidence, None

    def _label_parts(self, points: np.ndarray, offsets: np.ndarray, progress: Progress | None,
                     channels: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, dict | None]:
        """:meth:`label_sequence` of a model by body part: every part, merged; the summary holds each
        part's, and the channel map (when voted) in the whole marker order."""
        done = []
        for k, p in enumerate(self.parts):
            sub = None if progress is None else \
                (lambda f, m, k=k: progress((k + f) / len(self.parts), m))
            done.append(p.label_sequence(points, offsets, sub, channels))
        a, c = self._merge([(a, c) for a, c, _ in done])
        if all(s is None for _, _, s in done):
            return a, c, None
        summary = self._subject_summary([s for _, _, s in done])
        if any(s is not None and "channel_map" in s for _, _, s in done):  # a part that could not vote: -1
            cmap = merge_channel_maps(self.model.marker_model.n, self.columns,
                                      [None if s is None else s.get("channel_map") for _, _, s in done])
            summary["channel_map"] = [int(x) for x in cmap]
            summary["mapped_markers"] = int((cmap >= 0).sum())
            summary["vote_frames"] = [(s or {}).get("vote_frames", 0) for _, _, s in done]
        return a, c, summary

    def label_trial(self, trial: Trial, progress: Progress | None = None) -> TrialLabels:
        """Every frame of ``trial`` (its channels are the anonymous candidates; a frame with none, or
        with more than a body can have, stays unlabelled) through :meth:`label_sequence`, then temporal
        consolidation when asked. Assignments are the trial's channel indices; when coverage is low the
        result says why (:func:`~mocaplabel.coverage.explain_coverage`, on the final labels)."""
        if self.parts:
            return self._label_trial_parts(trial, progress)
        vertical = self.model.marker_model.vertical_axis_for(trial)
        points = orient_up(trial.points, vertical, int(trial.meta.get("vertical_sign", 1)))
        # a processed export also holds what a model computed (PELO, LKJC...): those are no candidates
        seen = np.isfinite(points).all(axis=2) & ~computed_channels(trial.labels)
        chans = [np.flatnonzero(row) if 0 < row.sum() <= MAX_CANDIDATES else np.zeros(0, dtype=np.int64)
                 for row in seen]
        clouds = [to_canonical(points[t, c], vertical) for t, c in enumerate(chans)]
        cloud = np.concatenate(clouds) if clouds else np.zeros((0, 3))
        channels = np.concatenate(chans) if chans else np.zeros(0, dtype=np.int64)
        a, conf, subject = self.label_sequence(cloud, _offsets([len(c) for c in chans]), progress, channels)
        assignment = np.full_like(a, -1)
        for t, c in enumerate(chans):
            ok = a[t] >= 0
            assignment[t, ok] = c[a[t, ok]]
        labels = TrialLabels(self.markers, assignment, conf, subject=subject, rate=float(trial.rate))
        s = self.settings
        if s.temporal:
            labels = consolidate_trial(trial, labels, s.tracklets, s.gate, self.model)
        why = explain_coverage(trial, self.model.marker_model, labels.assignment, vertical)
        return replace(labels, explanation=tuple(why + _gave_up(subject, why)))

    def _label_trial_parts(self, trial: Trial, progress: Progress | None) -> TrialLabels:
        """:meth:`label_trial` of a model by body part: each part labels the whole trial (its own
        voting, adaptation and consolidation), the channels it gives are merged."""
        done = []
        for k, p in enumerate(self.parts):
            sub = None if progress is None else \
                (lambda f, m, k=k: progress((k + f) / len(self.parts), m))
            done.append(p.label_trial(trial, sub))
        a, c = self._merge([(d.assignment, d.confidence) for d in done])

        def flags(name: str) -> np.ndarray | None:
            if any(getattr(d, name) is None for d in done):
                return None
            out = np.zeros(a.shape, dtype=bool)
            for cols, d in zip(self.columns, done, strict=True):
                out[:, cols] |= getattr(d, name)
            return out

        temporal = flags("temporal")
        subjects = [d.subject for d in done]
        subject = None if all(x is None for x in subjects) else self._subject_summary(subjects)
        vertical = self.model.marker_model.vertical_axis_for(trial)
        why = explain_coverage(trial, self.model.marker_model, a, vertical)
        why += [w for k, d in zip(self._part_names(), done, strict=True)
                for w in _gave_up(d.subject, why, f"the {k} part's markers")]
        return TrialLabels(self.markers, a, c, None if temporal is None else temporal & (a >= 0),
                           done[0].tracklets, flags("removed"), subject, float(trial.rate), tuple(why))

    # -- streams ----------------------------------------------------------------------------------------

    def stream(self, *, refit_every: int = 250, window: int = 500) -> LabellingStream:
        """A causal stream of one person's frames, in order: each frame labelled on its own and, when the
        Labeller adapts, checked against the person seen in earlier frames (never later ones)."""
        return LabellingStream(self, refit_every=refit_every, window=window)


class LabellingStream:
    """One stream's state (:meth:`Labeller.stream`); not thread-safe: one stream, frames in order."""

    def __init__(self, labeller: Labeller, *, refit_every: int = 250, window: int = 500) -> None:
        self.labeller = labeller
        s = labeller.settings
        self.streams = [LabellingStream(p, refit_every=refit_every, window=window) for p in labeller.parts]
        adapt = s.adapt_subject and not self.streams
        self.adapter = StreamAdapter(labeller.model, s.rules, s.node_budget, refit_every=refit_every,
                                     window=window) if adapt else None

    def label(self, cloud: np.ndarray, vertical_axis: int = 2) -> tuple[FrameLabels, bool]:
        """(labels, adapted): the next frame, ``adapted`` whether it was checked against the person."""
        if self.streams:  # a model by body part: every part's stream, merged; adapted when all were
            done = [s.label(cloud, vertical_axis) for s in self.streams]
            a, c = self.labeller._merge([(d.assignment[None], d.confidence[None]) for d, _ in done])
            return FrameLabels(a[0], c[0]), all(adapted for _, adapted in done)
        if self.adapter is None:
            return self.labeller.label_frame(cloud, vertical_axis), False
        a, c, adapted = self.adapter.label(to_canonical(as_cloud(cloud), vertical_axis))
        return FrameLabels(a, c), adapted
