"""Fixtures shared by the REST test modules."""

from __future__ import annotations

import functools
import shutil

import pytest

from tests.conftest import TRAIN_TRIALS, walknorm_trial
from tests.support.api_stack import ApiStack

PRIOR_TRIALS = TRAIN_TRIALS[:3]  # three subjects: the prior is within-subject, it needs two or more
WITH_PRIOR, WITHOUT_PRIOR = 2, 3  # the versions of adapting_stack's two extra models


@functools.cache  # built once per session: test_api_subject and test_one_labeller label with it
def adapting_models() -> tuple[bytes, bytes]:
    """(occlusion model with a subject prior, the same model without it), from the shipped gait model."""
    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.model import LabellingRules
    from mocaplabel.subject import fit_subject_prior
    from mocaplabel.training.occlusion import add_pair_classifiers
    from models_store.default import default_model_files

    files = default_model_files("gait")
    if files is None:
        pytest.skip("mocaplabel/data/gait-default.model (the core's shipped gait model) is not built")
    model = model_io.load(files[0])
    trials = [walknorm_trial(name) for name in PRIOR_TRIALS]
    frames, groups = labelled_frames(trials, model.marker_model, 2)
    assert add_pair_classifiers(model.solvers[0], frames[::4], groups[::4]) > 50
    model.rules = LabellingRules(occlusion_search=True, occlusion_ratio=0.1)
    model.meta["labelling_rules"] = model.rules.to_dict()
    model.subject_prior = fit_subject_prior(model.solvers[0], frames, groups)
    with_prior = model_io.dumps(model)
    model.subject_prior = None
    return with_prior, model_io.dumps(model)


@pytest.fixture(scope="package")
def adapting_stack(tmp_path_factory):
    """A real API stack whose store holds the shipped production gait model (version 1, no occlusion
    search, no prior) and ``adapting_models()`` as versions 2 (with the prior) and 3 (without). Shared by
    test_api_subject and test_one_labeller (one start-up instead of two): their tests upload trials and
    read their own jobs, and none changes the store's models or aliases."""
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    with_prior, without_prior = adapting_models()
    s = ApiStack(tmp_path_factory.mktemp("api-adapting"))
    try:
        for version, blob in ((WITH_PRIOR, with_prior), (WITHOUT_PRIOR, without_prior)):
            assert s.store.models.register("gait", blob, marker_model="helen-hayes-15").version == version
        yield s
    finally:
        s.close()
