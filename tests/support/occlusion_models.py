"""A quick full-solver test model made occlusion-capable, as several test modules need one: the same
upgrade as training's default (pair classifiers, verifier, subject prior, occlusion-search rules with
the thresholds of tests/core/test_subject.py) without a training run of minutes."""

from __future__ import annotations

import numpy as np

from mocaplabel.model import LabellingModel, LabellingRules
from mocaplabel.subject import fit_subject_prior
from mocaplabel.training.occlusion import add_pair_classifiers
from mocaplabel.verify import fit_verifier


def make_occlusion_capable(model: LabellingModel, frames: np.ndarray, groups: np.ndarray) -> LabellingModel:
    """In place (and returned): ``model`` upgraded on its complete training ``frames`` of ``groups``."""
    add_pair_classifiers(model.solvers[0], frames, groups)
    model.verifier = fit_verifier(model.solvers[0], frames, groups)
    model.subject_prior = fit_subject_prior(model.solvers[0], frames, groups)
    model.rules = LabellingRules(occlusion_search=True, occlusion_ratio=0.1, max_deviation=-3.0,
                                 subject_max_deviation=4.0)
    model.meta["labelling_rules"] = model.rules.to_dict()
    return model
