"""Subject adaptation over REST: the ``adapt_subject`` upload field, end to end (real HTTP, PostgreSQL,
Redis and a Celery worker, as in test_api_e2e.py).

The store's production gait model is the shipped one, which adapts (occlusion search and a subject
prior: the training defaults). Two versions that cannot adapt are registered beside it: a full-solver
model (no occlusion search) and the shipped model without its subject prior.
"""

from __future__ import annotations

import dataclasses
import functools
import shutil

import pytest

from tests.api.test_api_e2e import _problem
from tests.conftest import TRAIN_TRIALS, data_path, trained_model_bytes
from tests.support.api_stack import ApiStack, post_trial, stored_rows, unlabelled_capture

pytestmark = pytest.mark.services

UNAVAILABLE = "urn:mocaplabel:problem:subject-adaptation-unavailable"


@functools.cache  # built once per session: test_one_labeller labels with the same models
def _models_that_cannot_adapt() -> tuple[bytes, bytes]:
    """(a full-solver model, the shipped model without its subject prior)."""
    from mocaplabel import model_io
    from models_store.default import default_model_files

    files = default_model_files("gait", "helen-hayes-15")
    assert files is not None, "mocaplabel/data/gait-helen-hayes-15.model (the shipped gait model) is missing"
    model = model_io.load(files[0])
    assert model.subject_prior is not None and model.rules.occlusion_search
    model.subject_prior = None
    model.rules = dataclasses.replace(model.rules, adapt_subject=False)
    model.meta["labelling_rules"] = model.rules.to_dict()
    return trained_model_bytes(TRAIN_TRIALS), model_io.dumps(model)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    full_solver, without_prior = _models_that_cannot_adapt()
    s = ApiStack(tmp_path_factory.mktemp("api-subject"))
    try:
        register = s.store.models.register
        s.versions = {
            "production": s.store.models.resolve("gait", "production").version,
            "full solver": register("gait", full_solver, marker_model="helen-hayes-15").version,
            "no prior": register("gait", without_prior, marker_model="helen-hayes-15").version,
        }
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """An unlabelled capture of a subject the shipped model never saw (a test subject of its lineage)."""
    src = data_path("gait-walknorm", "walkNorm_NP1013a06.c3d")
    return unlabelled_capture(src, tmp_path_factory.mktemp("trial") / "NP1013a06.c3d")




def test_adapt_subject_must_be_a_boolean(stack, capture):
    before = stored_rows(stack)
    body = _problem(post_trial(stack, capture, adapt_subject="maybe"), 422)
    assert body["type"] == "urn:mocaplabel:problem:upload-fields" and "'adapt_subject'" in body["detail"]
    assert stored_rows(stack) == before


@pytest.mark.parametrize(("which", "reason"), [("full solver", "not an occlusion-search model"),
                                               ("no prior", "no fitted subject prior")])
def test_a_model_that_cannot_adapt_is_refused_before_anything_is_stored(stack, capture, which, reason):
    """A full-solver model and an occlusion model without a prior cannot adapt: 409, and no trial or job
    is created that could only fail."""
    before = stored_rows(stack)
    version = str(stack.versions[which])
    body = _problem(post_trial(stack, capture, adapt_subject="1", model_version=version), 409)
    assert body["type"] == UNAVAILABLE and reason in body["detail"], body
    assert body["model_version"] == version
    assert stored_rows(stack) == before


def test_adapted_upload_reports_the_subject_profile(stack, capture):
    """adapt_subject=true on the shipped production model: the worker labels the trial adapted to its
    person and the job result and the report say from how many frames; adapt_subject=false on a model
    that cannot adapt is an ordinary per-frame job."""
    r = post_trial(stack, capture, adapt_subject="true")
    assert r.status_code == 202, r.text
    full_solver = str(stack.versions["full solver"])
    plain = post_trial(stack, capture, adapt_subject="false", model_version=full_solver)
    assert plain.status_code == 202, plain.text
    job = stack.wait(r.headers["Location"])
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    subject = job["result"]["subject_adaptation"]
    assert subject["frames"] > 100 and subject["features"] > 0 and 0 < subject["profiled"] <= 1, subject
    report = stack.client.get(job["links"]["report"]).json()
    assert report["subject_adaptation"] == subject
    assert report["model_version"] == stack.versions["production"]
    assert report["overall"]["coverage"] > 0.5, report["overall"]
    job = stack.wait(plain.headers["Location"])
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    assert "subject_adaptation" not in job["result"]
    assert "subject_adaptation" not in stack.client.get(job["links"]["report"]).json()
