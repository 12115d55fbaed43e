"""The fitted labelling model: a full solver plus partial solvers (thesis §4.5); fitted data only.

Labelling lives in :mod:`mocaplabel.labelling` (one :class:`~mocaplabel.labelling.Labeller` reads this
model); the model holds what training fitted (solvers, hit rates, verifier, subject prior, marker model)
and the rules it was tuned with.

:class:`LabellingRules` holds the measured refinements (all off by default, each switchable so
``mocaplabel eval`` can measure it): a vote counts only from a solver whose hit rate for that marker
reaches ``min_hit_rate`` (the thesis' target hit rate), an assignment needs ``min_confidence``, and
``full_check`` tests the assembled labelling against the full solver's weak classifiers whose markers
are all assigned, dropping the markers that break them, and ``complete`` gives a left-over marker the one
free candidate that the full solver's classifiers linking it to the assigned markers accept, when
exactly one does (two or more: ambiguous, it stays occluded). Rules ride in ``meta["labelling_rules"]`` so a
model file keeps them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import ModelFormatError
from .markers import MarkerModel
from .solver import Solver
from .subject import SubjectPrior
from .verify import Verifier


@dataclass(frozen=True)
class LabellingRules:
    """Switchable labelling-matrix rules (defaults = the thesis' safe rules, nothing more).

    min_hit_rate: ignore a solver's vote for a marker whose measured hit rate is below it (a solver
    trusted for its pelvis markers may still be poor at its foot markers); NaN rates never vote.
    min_confidence: leave a marker unassigned when 1 - prod(1 - hit rate) of its voters is below it.
    full_check: drop assembled markers that make the full solver's completed weak classifiers fail,
    worst offender first, until all pass (a wrong partial labelling rarely fits the whole body).
    complete: after the above, repeatedly give an unassigned marker the only free candidate that passes
    every full-solver weak classifier linking it to assigned markers (at least ``complete_min_classifiers``
    of them); markers with none or several passing candidates stay occluded. Partial solvers cannot
    answer when one of their own markers is hidden; the assigned markers still pin the rest down.
    occlusion_search: instead of the labelling matrix, frames the full solver cannot label completely go
    to the occlusion-tolerant full-solver search (:mod:`mocaplabel.occluded`): at most ``max_hidden``
    hidden markers, every maximal labelling (up to ``occlusion_labellings``, within the node budget)
    must agree on a marker, which needs ``min_support`` evaluated classifiers reading it and a margin of
    ``min_margin`` (fraction of the interval width) inside each of them; ``occlusion_ratio`` > 0 first
    keeps only the most typical maximal labelling when it beats the runner-up by that ratio.
    verify_markers: occlusion search only; afterwards every assigned marker whose deviation from where the
    rest of the labelled body predicts it (:mod:`mocaplabel.verify`, the model's fitted ``verifier``)
    exceeds ``max_deviation`` (a normal-deviate scale, shifted down by the between-subject tolerance:
    -4.5 chosen on validation subjects) is left unassigned: a ghost standing in
    for a hidden marker passes each subject-tolerant interval but rarely their correlated combination.
    adapt_subject: trial level only (``Labeller.label_sequence``/``label_trial`` and its causal stream; a
    single frame cannot adapt), decided by ``LabellingOptions.adapt_subject`` (default: on whenever the
    model can adapt); a model file records it: the trial's own labelled frames (at least ``adapt_min_frames``)
    estimate the person, each feature from the frames that evaluate it (at least
    ``adapt_feature_frames``); a marker with at least ``adapt_min_share`` of its evaluated features so
    profiled is left unassigned when it deviates from that person by more than ``subject_max_deviation``
    (the same scale), any other when the cross-subject verifier says so (``max_deviation``); where the
    search found several maximal labellings and only some fit the person, the markers those agree on
    are taken. 4.0, 10 and 0.5 were chosen on validation subjects (``benchmarks/bench_subject.py``).
    """

    min_hit_rate: float = 0.0
    min_confidence: float = 0.0
    full_check: bool = False
    complete: bool = False
    complete_min_classifiers: int = 3
    occlusion_search: bool = False
    max_hidden: int = 5
    min_support: int = 0
    min_margin: float = 0.0
    occlusion_labellings: int = 32
    occlusion_ratio: float = 0.0
    verify_markers: bool = False
    max_deviation: float = -4.5
    adapt_subject: bool = False
    subject_max_deviation: float = 4.0
    adapt_min_frames: int = 20
    adapt_feature_frames: int = 10
    adapt_min_share: float = 0.5

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> LabellingRules:
        """Rules from a model file or a request, checked: the compiled searches take these numbers as
        array sizes and budgets, so a wrong type or range is refused here, not met there."""
        if not isinstance(d, dict):
            raise ModelFormatError(f"labelling rules must be an object, not {type(d).__name__}")
        kw = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        minimum = {"occlusion_labellings": 1}  # other counts: >= 0
        for name, value in kw.items():
            kind = type(cls.__dataclass_fields__[name].default)
            if kind is bool:
                ok = isinstance(value, bool)
            elif kind is int:
                ok = isinstance(value, int) and not isinstance(value, bool) and value >= minimum.get(name, 0)
            else:  # the deviations are normal deviates: a negative threshold is meaningful
                ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) \
                    and (value >= 0 or name in ("max_deviation", "subject_max_deviation")) \
                    and (value <= 1 or name != "adapt_min_share")
            if not ok:
                raise ModelFormatError(f"labelling rule {name}={value!r} is not a valid {kind.__name__}")
        return cls(**kw)


@dataclass
class LabellingModel:
    """marker_model: the markers and their order. solvers[0] is the full solver; the rest are partial.
    hit_rates[k] (n_model,) is solver k's measured per-marker hit rate (NaN off its subset).

    A model by body part (``parts`` non-empty, :meth:`composite`) has no solver of its own: each part is
    an ordinary model over its marker model's part (:meth:`MarkerModel.part`), and the
    :class:`~mocaplabel.labelling.Labeller` labels every part and merges them into this marker order."""

    marker_model: MarkerModel
    solvers: list[Solver]
    hit_rates: list[np.ndarray]
    motion: str = "gait"
    decide_ratio: float = 0.1
    min_votes: int = 1
    meta: dict = field(default_factory=dict)
    rules: LabellingRules | None = None
    # Gaussian model of the full solver's features for the verify_markers rule (None: not fitted)
    verifier: Verifier | None = None
    # within-subject model of the same features for the adapt_subject rule (None: not fitted)
    subject_prior: SubjectPrior | None = None
    # one model per body part (empty: an ordinary model); see composite
    parts: list[LabellingModel] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.rules is None:
            self.rules = LabellingRules.from_dict(self.meta.get("labelling_rules", {}))

    @classmethod
    def composite(cls, marker_model: MarkerModel, parts: list[LabellingModel], motion: str = "gait",
                  meta: dict | None = None) -> LabellingModel:
        """A model by body part: ``parts`` label their own markers, all of them ``marker_model``'s."""
        if not parts or any(p.parts for p in parts):
            raise ModelFormatError("a model by body part needs one or more ordinary part models")
        missing = sorted({m for p in parts for m in p.markers} - set(marker_model.markers))
        if missing:
            raise ModelFormatError(f"part markers {', '.join(missing)} are not in marker model "
                                   f"{marker_model.name!r}")
        return cls(marker_model, [], [], motion=motion, meta=dict(meta or {}), rules=parts[0].rules,
                   parts=list(parts))

    @property
    def markers(self) -> tuple[str, ...]:
        return self.marker_model.markers
