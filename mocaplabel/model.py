"""The fitted labelling model: a full solver plus an ensemble of partial solvers (thesis §4.5).

``label`` is what every transport calls: one anonymous cloud in, a FrameLabels out. The full solver
answers when it labels every marker (fast path); the rules below govern its markers too (by its own hit
rates), so a model with no partial solver still honours a target hit rate. Otherwise, the partial
solvers each propose labellings of their own markers; their votes fill the labelling matrix
(candidates x markers) and the safe rules of §4.5.4 decide: a marker column with one proposed
candidate gets it, an empty column or an ambiguous one is occluded, and a candidate proposed for two
markers leaves both occluded.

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
from .geometry import to_canonical
from .markers import MarkerModel
from .occluded import combine_occluded, label_occluded
from .pool import FeaturePool, evaluate_pool
from .solver import Solver
from .subject import SubjectPrior
from .trial import FrameLabels, as_cloud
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
    hidden markers, every maximal labelling (up to ``occlusion_labellings``, within ``occlusion_nodes``)
    must agree on a marker, which needs ``min_support`` evaluated classifiers reading it and a margin of
    ``min_margin`` (fraction of the interval width) inside each of them; ``occlusion_ratio`` > 0 first
    keeps only the most typical maximal labelling when it beats the runner-up by that ratio.
    verify_markers: occlusion search only; afterwards every assigned marker whose deviation from where the
    rest of the labelled body predicts it (:mod:`mocaplabel.verify`, the model's fitted ``verifier``)
    exceeds ``max_deviation`` (a normal-deviate scale, shifted down by the between-subject tolerance:
    -4.5 chosen on validation subjects) is left unassigned: a ghost standing in
    for a hidden marker passes each subject-tolerant interval but rarely their correlated combination.
    adapt_subject: trial level only (``pipeline.label_trial``, :func:`mocaplabel.subject.label_subject`;
    a single-frame ``label`` ignores it): the trial's own labelled frames (at least ``adapt_min_frames``)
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
    occlusion_nodes: int = 100_000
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
        minimum = {"occlusion_labellings": 1, "occlusion_nodes": 1}  # other counts: >= 0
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
    hit_rates[k] (n_model,) is solver k's measured per-marker hit rate (NaN off its subset)."""

    marker_model: MarkerModel
    solvers: list[Solver]
    hit_rates: list[np.ndarray]
    motion: str = "gait"
    decide_ratio: float = 0.1
    min_votes: int = 1
    meta: dict = field(default_factory=dict)
    rules: LabellingRules | None = None
    # Per frame and solver. A typical frame needs ~1-2k nodes; one with dozens of other markers or
    # ghosts can need millions. A search cut short may have missed the true labelling, so its answer is
    # dropped (the markers are reported occluded) instead of trusted.
    node_budget: int = 50_000
    # Gaussian model of the full solver's features for the verify_markers rule (None: not fitted)
    verifier: Verifier | None = None
    # within-subject model of the same features for the adapt_subject rule (None: not fitted)
    subject_prior: SubjectPrior | None = None

    def __post_init__(self) -> None:
        if self.rules is None:
            self.rules = LabellingRules.from_dict(self.meta.get("labelling_rules", {}))

    @property
    def markers(self) -> tuple[str, ...]:
        return self.marker_model.markers

    def label(self, cloud: np.ndarray, vertical_axis: int = 2) -> FrameLabels:
        """Label one frame: ``cloud`` (m, 3) candidates in mm, ``vertical_axis`` the axis that is up."""
        pts = to_canonical(as_cloud(cloud), vertical_axis)
        if self.rules is not None and self.rules.occlusion_search:
            return label_occluded(self, pts, self.rules)
        full = self.solvers[0]
        res = full.solve(pts, max_nodes=self.node_budget)
        fast = self._full_answer(pts, res.solutions if res.status == 0 else res.solutions[:0], self.rules)
        if fast is not None:
            return fast
        proposals = np.full((len(self.solvers) - 1, self.marker_model.n), -1, dtype=np.int64)
        for k, solver in enumerate(self.solvers[1:]):
            res = solver.solve(pts, max_nodes=self.node_budget)
            if len(res.solutions) and res.status == 0:
                proposals[k] = solver.decide(pts, res.solutions, self.decide_ratio)
        return self.combine(pts, proposals)

    def label_batch(self, points: np.ndarray, offsets: np.ndarray, rules: LabellingRules | None = None,
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Label many canonical clouds (frame f = points[offsets[f]:offsets[f+1]]) with one batched
        search per solver. Returns (assignment (F, n), confidence (F, n)); same answers as ``label``,
        except, in the occlusion search, for a frame near the node budget: a batch first tries the
        previous frame's hidden count, so it spends a different number of nodes and may finish a frame
        that plain deepening cuts short (or the reverse)."""
        if (rules or self.rules or LabellingRules()).occlusion_search:
            return combine_occluded(self, points, offsets, None, rules or self.rules)
        proposals = self.proposals_batch(points, offsets)
        return self.combine_batch(points, offsets, proposals, rules)

    def proposals_batch(self, points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """(F, n_solvers, n) each solver's decided labelling per frame (-1 = none). Row 0 is the full
        solver's. Rules act only on these, so one batch of proposals serves every rule variant."""
        n_frames, n = len(offsets) - 1, self.marker_model.n
        out = np.full((n_frames, len(self.solvers), n), -1, dtype=np.int64)
        for k, solver in enumerate(self.solvers):
            sols, nsol, _, status = solver.solve_many(points, offsets, max_nodes=self.node_budget)
            for f in np.flatnonzero((nsol > 0) & (status == 0)):
                pts = points[offsets[f]:offsets[f + 1]]
                out[f, k] = solver.decide(pts, sols[f, : nsol[f]], self.decide_ratio)
        return out

    def combine_batch(self, points: np.ndarray, offsets: np.ndarray, proposals: np.ndarray,
                      rules: LabellingRules | None = None) -> tuple[np.ndarray, np.ndarray]:
        if (rules or self.rules or LabellingRules()).occlusion_search:
            return combine_occluded(self, points, offsets, proposals, rules or self.rules)
        n_frames, _, n = proposals.shape
        assignment = np.full((n_frames, n), -1, dtype=np.int64)
        confidence = np.zeros((n_frames, n))
        for f in range(n_frames):
            pts = points[offsets[f]:offsets[f + 1]]
            if (proposals[f, 0] >= 0).all() or len(self.solvers) == 1:
                a, c = self._trusted_full(proposals[f, 0], rules)
                if (a >= 0).all() or len(self.solvers) == 1:
                    assignment[f], confidence[f] = a, c
                    continue
            res = self.combine(pts, proposals[f, 1:], rules)
            assignment[f], confidence[f] = res.assignment, res.confidence
        return assignment, confidence

    def _full_answer(self, pts: np.ndarray, solutions: np.ndarray, rules: LabellingRules | None = None,
                     ) -> FrameLabels | None:
        """The full solver's labelling when it labels every marker it is trusted with (fast path), else
        None; a model with no partial solver always answers with it."""
        if not len(solutions):
            return None
        assignment = self.solvers[0].decide(pts, solutions, self.decide_ratio)
        if not (assignment >= 0).all() and len(self.solvers) > 1:
            return None
        assignment, conf = self._trusted_full(assignment, rules)
        if (assignment >= 0).all() or len(self.solvers) == 1:
            return FrameLabels(assignment, conf)
        return None

    def _trusted_full(self, assignment: np.ndarray, rules: LabellingRules | None,
                      ) -> tuple[np.ndarray, np.ndarray]:
        """The full solver's labelling under the rules: like a partial solver's vote, a marker whose
        full-solver hit rate is below ``min_hit_rate`` (or ``min_confidence``) is left unassigned, so
        the target hit rate also governs a model that has only a full solver (Tables 5.4/5.5)."""
        rules = rules or self.rules or LabellingRules()
        rate = np.nan_to_num(self.hit_rates[0])
        out = assignment.copy()
        out[(rate < rules.min_hit_rate) | (rate < rules.min_confidence)] = -1
        return out, np.where(out >= 0, rate, 0.0)

    def combine(self, pts: np.ndarray, proposals: np.ndarray, rules: LabellingRules | None = None,
                ) -> FrameLabels:
        """The labelling matrix: ``proposals`` (n_partial, n) candidate per marker from each partial
        solver (-1 = none), ``pts`` the canonical cloud; ``rules`` default to the model's."""
        rules = rules or self.rules or LabellingRules()
        n = self.marker_model.n
        m = len(pts)
        miss = np.ones((m, n))  # labelling matrix: product of (1 - hit rate) of the proposing solvers
        count = np.zeros((m, n), dtype=np.int64)
        for proposal, rates in zip(proposals, self.hit_rates[1:], strict=True):
            for mk in np.flatnonzero(proposal >= 0):
                if rates[mk] >= rules.min_hit_rate:  # NaN rate: not trusted, no vote
                    c = proposal[mk]
                    miss[c, mk] *= 1.0 - rates[mk]
                    count[c, mk] += 1
        assignment = np.full(n, -1, dtype=np.int64)
        confidence = np.zeros(n)
        col_hits = (count > 0).sum(axis=0)
        row_hits = (count > 0).sum(axis=1)
        for mk in np.flatnonzero(col_hits == 1):  # empty or ambiguous column -> occluded
            c = int(np.flatnonzero(count[:, mk])[0])
            if row_hits[c] != 1 or count[c, mk] < self.min_votes:
                continue  # candidate claimed by two markers -> both occluded
            assignment[mk] = c
            # agreeing solvers taken as failing independently: confidence = 1 - prod(1 - hit rate)
            confidence[mk] = 1.0 - miss[c, mk]
        if rules.min_confidence > 0:
            low = confidence < rules.min_confidence
            assignment[low], confidence[low] = -1, 0.0
        if rules.full_check and (assignment >= 0).any():
            self._full_check(pts, assignment, confidence)
        if rules.complete and (assignment >= 0).sum() >= 2:
            self._complete(pts, assignment, confidence, rules.complete_min_classifiers)
        return FrameLabels(assignment, confidence)

    def _full_check(self, pts: np.ndarray, assignment: np.ndarray, confidence: np.ndarray) -> None:
        """In place: unassign markers until every weak classifier of the full solver whose markers are
        all assigned accepts the labelling. Removes the marker in most failing classifiers (ties: the
        least confident), since one wrong marker breaks every classifier it is in."""
        full = self.solvers[0]
        pool = FeaturePool(full.kinds_, full.idx_)
        while (assignment >= 0).sum() >= 2:
            labelled = np.full((1, len(assignment), 3), np.nan)
            on = assignment >= 0
            labelled[0, on] = pts[assignment[on]]
            vals = evaluate_pool(pool, labelled)[0]
            complete = on[full.idx_].all(axis=1)
            failing = complete & ~((vals > full.lo_) & (vals < full.hi_))
            if not failing.any():
                return
            blame = np.zeros(len(assignment))
            for row in full.idx_[failing]:
                blame[np.unique(row)] += 1.0
            blame -= 1e-3 * confidence  # tie-break towards the least confident
            blame[~on] = -np.inf
            worst = int(np.argmax(blame))
            assignment[worst], confidence[worst] = -1, 0.0

    def _complete(self, pts: np.ndarray, assignment: np.ndarray, confidence: np.ndarray,
                  min_classifiers: int) -> None:
        """In place: the ``complete`` rule. All (marker, free candidate) pairs are tested in one batch per
        round; a round's unique answers are applied together unless two markers want one candidate."""
        full = self.solvers[0]
        pool = FeaturePool(full.kinds_, full.idx_)
        n = len(assignment)
        involves = np.zeros((n, len(full.idx_)), dtype=bool)  # involves[mk, j]: classifier j reads mk
        for slot in range(full.idx_.shape[1]):
            involves[full.idx_[:, slot], np.arange(len(full.idx_))] = True
        rates = np.nan_to_num(self.hit_rates[0])
        while True:
            on = assignment >= 0
            free = np.setdiff1d(np.arange(len(pts)), assignment[on])
            todo = np.flatnonzero(~on)
            if not len(free) or not len(todo):
                return
            # classifiers usable for marker mk: read mk, every other marker they read is assigned
            others_on = (involves & ~on[:, None]).sum(axis=0)  # unassigned markers per classifier
            usable = involves[todo] & (others_on[None, :] == 1)
            enough = usable.sum(axis=1) >= min_classifiers
            todo, usable = todo[enough], usable[enough]
            if not len(todo):
                return
            base = np.full((n, 3), np.nan)
            base[on] = pts[assignment[on]]
            labelled = np.repeat(base[None], len(todo) * len(free), axis=0)
            mk_of = np.repeat(todo, len(free))
            cand_of = np.tile(free, len(todo))
            labelled[np.arange(len(mk_of)), mk_of] = pts[cand_of]
            vals = evaluate_pool(pool, labelled)
            accept = (vals > full.lo_) & (vals < full.hi_)
            use = np.repeat(usable, len(free), axis=0)
            ok = (accept | ~use).all(axis=1).reshape(len(todo), len(free))
            unique = ok.sum(axis=1) == 1
            picks = {int(todo[i]): int(free[np.argmax(ok[i])]) for i in np.flatnonzero(unique)}
            wanted = np.bincount(list(picks.values()), minlength=len(pts)) if picks else np.zeros(0)
            applied = False
            for mk, c in picks.items():
                if wanted[c] == 1:
                    assignment[mk], confidence[mk] = c, rates[mk]
                    applied = True
            if not applied:
                return

    def label_many(self, clouds: list[np.ndarray], vertical_axis: int = 2) -> list[FrameLabels]:
        return [self.label(c, vertical_axis) for c in clouds]
