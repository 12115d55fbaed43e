"""The fitted labelling model: a full solver plus an ensemble of partial solvers (thesis §4.5).

``label`` is what every transport calls: one anonymous cloud in, a FrameLabels out. The full solver
answers when every marker is present (fast path). Otherwise, the partial solvers each propose
labellings of their own markers; their votes fill the labelling matrix (candidates x markers) and the
safe rules of §4.5.4 decide: a marker column with one proposed candidate gets it, an empty column or an
ambiguous one is occluded, and a candidate proposed for two markers leaves both occluded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import to_canonical
from .markers import MarkerModel
from .solver import Solver
from .trial import FrameLabels, as_cloud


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

    @property
    def markers(self) -> tuple[str, ...]:
        return self.marker_model.markers

    def label(self, cloud: np.ndarray, vertical_axis: int = 2) -> FrameLabels:
        """Label one frame: ``cloud`` (m, 3) candidates in mm, ``vertical_axis`` the axis that is up."""
        pts = to_canonical(as_cloud(cloud), vertical_axis)
        n = self.marker_model.n
        full = self.solvers[0]
        res = full.solve(pts)
        if len(res.solutions):
            assignment = full.decide(pts, res.solutions, self.decide_ratio)
            conf = np.where(assignment >= 0, self.hit_rates[0], 0.0)
            if (assignment >= 0).all() or len(self.solvers) == 1:
                return FrameLabels(assignment, np.nan_to_num(conf))
        return self._ensemble(pts, n)

    def _ensemble(self, pts: np.ndarray, n: int) -> FrameLabels:
        m = len(pts)
        miss = np.ones((m, n))  # labelling matrix: product of (1 - hit rate) of the proposing solvers
        count = np.zeros((m, n), dtype=np.int64)
        for solver, rates in zip(self.solvers[1:], self.hit_rates[1:], strict=True):
            res = solver.solve(pts)
            if not len(res.solutions):
                continue
            proposal = solver.decide(pts, res.solutions, self.decide_ratio)
            for mk in solver.markers_:
                c = proposal[mk]
                if c >= 0:
                    miss[c, mk] *= 1.0 - rates[mk]
                    count[c, mk] += 1
        assignment = np.full(n, -1, dtype=np.int64)
        confidence = np.zeros(n)
        col_hits = (count > 0).sum(axis=0)
        row_hits = (count > 0).sum(axis=1)
        for mk in range(n):
            if col_hits[mk] != 1:
                continue  # empty or ambiguous column -> occluded
            c = int(np.flatnonzero(count[:, mk])[0])
            if row_hits[c] != 1 or count[c, mk] < self.min_votes:
                continue  # candidate claimed by two markers -> both occluded
            assignment[mk] = c
            # agreeing solvers taken as failing independently: confidence = 1 - prod(1 - hit rate)
            confidence[mk] = 1.0 - miss[c, mk]
        return FrameLabels(assignment, confidence)

    def label_many(self, clouds: list[np.ndarray], vertical_axis: int = 2) -> list[FrameLabels]:
        return [self.label(c, vertical_axis) for c in clouds]
