"""TrialLabels: a labelled trial, and its one JSON form (CLI ``--json``, the stored report, job results).

A frame's labelling is :class:`~mocaplabel.trial.FrameLabels` (with its own ``to_json``); gRPC packs the
same arrays into protobuf.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..trial import FrameLabels

__all__ = ["FrameLabels", "TrialLabels"]


@dataclass(frozen=True, eq=False)
class TrialLabels:
    """assignment (T, n): input channel given to each model marker, -1 where unlabelled.
    confidence (T, n) in [0, 1]. markers: the model's marker names, in output order. rate: frames per
    second of the trial (0: unknown).
    temporal (T, n) bool: the label came from temporal consolidation, not from that frame's own labelling
    (None: consolidation was not run); removed (T, n) bool: the frame's own label was lost to
    consolidation, withdrawn because continuity contradicts it (and maybe its marker given to another
    point) (None: not run); tracklets: how tracklets were built ("channels" or "nearest"). subject: the
    subject adaptation's profile summary (None: not run; ``frames`` 0: too few frames, not applied).
    explanation: why coverage is low, in plain sentences (:func:`mocaplabel.coverage.explain_coverage`;
    empty when it is not), computed once by the Labeller so every surface says the same."""

    markers: tuple[str, ...]
    assignment: np.ndarray
    confidence: np.ndarray
    temporal: np.ndarray | None = None
    tracklets: str | None = None
    removed: np.ndarray | None = None
    subject: dict | None = None
    rate: float = 0.0
    explanation: tuple[str, ...] = ()

    @property
    def n_frames(self) -> int:
        return int(self.assignment.shape[0])

    @property
    def coverage(self) -> np.ndarray:
        """(n,) fraction of frames in which each marker was labelled."""
        return (self.assignment >= 0).mean(axis=0) if len(self.assignment) else np.zeros(len(self.markers))

    def summary(self) -> dict:
        """:meth:`to_json` without the per-frame arrays: what a job result or a log line needs."""
        markers = [str(m) for m in self.markers]
        labelled = self.assignment >= 0
        counts = labelled.sum(axis=0)
        mean_conf = np.where(labelled, self.confidence, 0.0).sum(axis=0) / np.maximum(counts, 1)
        out: dict = {
            "markers": markers,
            "rate": float(self.rate),
            "n_frames": self.n_frames,
            "coverage": {m: round(float(c), 4) for m, c in zip(markers, self.coverage, strict=True)},
            "mean_confidence": {m: round(float(c), 4) for m, c in zip(markers, mean_conf, strict=True)},
            "explanation": list(self.explanation),
        }
        if self.subject is not None:
            out["subject_adaptation"] = dict(self.subject)
        if self.temporal is not None:
            out["temporal"] = {"tracklets": self.tracklets,
                               "filled": dict(zip(markers, (int(x) for x in self.temporal.sum(axis=0)),
                                                  strict=True))}
            if self.removed is not None:
                out["temporal"]["removed"] = dict(zip(markers, (int(x) for x in self.removed.sum(axis=0)),
                                                      strict=True))
        return out

    def to_json(self) -> dict:
        """The one JSON form of a labelled trial: :meth:`summary` plus, per frame and model marker, the
        input channel given to it (-1 = none) and its confidence; with temporal consolidation, 1 where a
        label came from it (``temporal_filled``) and where the frame's own label was withdrawn
        (``temporal_removed``)."""
        doc = {**self.summary(), "assignment": self.assignment.tolist(),
               "confidence": np.round(self.confidence, 4).tolist()}
        if self.temporal is not None:
            doc["temporal_filled"] = self.temporal.astype(int).tolist()
        if self.removed is not None:
            doc["temporal_removed"] = self.removed.astype(int).tolist()
        return doc

    def frame(self, t: int) -> FrameLabels:
        """Frame ``t``'s labelling (candidate indices are the input's channels)."""
        return FrameLabels(self.assignment[t], self.confidence[t])
