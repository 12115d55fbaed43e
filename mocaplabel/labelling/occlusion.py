"""The occlusion strategy: every frame through the occlusion-tolerant full-solver search, then verified.

Its first pass, with nothing hidden, is the full solver's strict search, so complete frames get the full
labelling; the full solver's own fast path is bypassed because its wide fallback tier would let a ghost
stand in for a hidden marker. With ``verify_markers`` each assigned marker is then checked against where
the rest of the body says it should be (:func:`mocaplabel.verify.verify_occluded`). Confidence is the
full solver's per-marker hit rate: for models from ``train --occlusion-search`` the occlusion search's
own, measured with 1-5 hidden markers and 2 ghosts and without the verify_markers rule (so optimistic
for a model that turns it on); older files: the clean-frame one.
"""

from __future__ import annotations

import numpy as np

from ..model import LabellingModel, LabellingRules
from ..occluded import occluded_labellings
from ..verify import verify_occluded
from .matrix import trusted_rates


def uses_alternatives(rules: LabellingRules) -> bool:
    """Whether a later check may choose between a frame's maximal labellings: the choice stands in for
    the safe rule's agreement, while the margin and support floors act on the decided labelling only,
    so with either of them on it is not made."""
    return rules.min_margin <= 0 and rules.min_support <= 0


def occlusion_labels(model: LabellingModel, points: np.ndarray, offsets: np.ndarray, rules: LabellingRules,
                     node_budget: int) -> tuple[np.ndarray, np.ndarray]:
    """(assignment (F, n), confidence (F, n)) of canonical clouds (frame f =
    points[offsets[f]:offsets[f+1]]), each frame on its own."""
    offsets = np.asarray(offsets, dtype=np.int64)
    assignment, alternatives = occluded_labellings(model.solvers[0], points, offsets, rules, node_budget)
    if rules.verify_markers:  # the Labeller refused this rule for a model without a verifier
        verify_occluded(model.verifier, model.solvers[0], points, offsets, assignment, rules.max_deviation,
                        alternatives if uses_alternatives(rules) else None)
    rate = trusted_rates(model, assignment, rules)
    return assignment, np.where(assignment >= 0, rate, 0.0)
