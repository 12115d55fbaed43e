"""Subject adaptation over REST: the ``adapt_subject`` upload field, end to end (real HTTP, PostgreSQL,
Redis and a Celery worker, as in test_api_e2e.py).

The store's production gait model is the shipped one (no occlusion search, no subject prior). Two more
versions are registered: the shipped model upgraded for the occlusion search with a subject prior fitted
on three training subjects (version 2), and the same without the prior (version 3).
"""

from __future__ import annotations

import pytest

from tests.api.conftest import WITH_PRIOR, WITHOUT_PRIOR
from tests.api.test_api_e2e import _problem
from tests.conftest import data_path
from tests.support.api_stack import post_trial, stored_rows, unlabelled_capture

pytestmark = pytest.mark.services

UNAVAILABLE = "urn:mocaplabel:problem:subject-adaptation-unavailable"


@pytest.fixture(scope="module")
def stack(adapting_stack):
    """The package's stack with the two adapting versions (tests/api/conftest.py)."""
    return adapting_stack


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """An unlabelled capture of a subject the prior never saw (431 frames at 150 Hz)."""
    src = data_path("gait-walknorm", "walkNorm_NP1022a05.c3d")
    return unlabelled_capture(src, tmp_path_factory.mktemp("trial") / "NP1022a05.c3d")




def test_adapt_subject_must_be_a_boolean(stack, capture):
    before = stored_rows(stack)
    body = _problem(post_trial(stack, capture, adapt_subject="maybe"), 422)
    assert body["type"] == "urn:mocaplabel:problem:upload-fields" and "'adapt_subject'" in body["detail"]
    assert stored_rows(stack) == before


@pytest.mark.parametrize(("version", "reason"), [("", "not an occlusion-search model"),
                                                 (str(WITHOUT_PRIOR), "no fitted subject prior")])
def test_a_model_that_cannot_adapt_is_refused_before_anything_is_stored(stack, capture, version, reason):
    """The production model (no occlusion search) and version 3 (no prior) cannot adapt: 409, and no trial
    or job is created that could only fail."""
    before = stored_rows(stack)
    fields = {"adapt_subject": "1", **({"model_version": version} if version else {})}
    body = _problem(post_trial(stack, capture, **fields), 409)
    assert body["type"] == UNAVAILABLE and reason in body["detail"], body
    assert body["model_version"] == (version or "1")
    assert stored_rows(stack) == before


def test_adapted_upload_reports_the_subject_profile(stack, capture):
    """adapt_subject=true on version 2: the worker labels the trial adapted to its person and the job
    result and the report say from how many frames; adapt_subject=false on a model that cannot adapt is
    an ordinary per-frame job."""
    r = post_trial(stack, capture, adapt_subject="true", model_version=str(WITH_PRIOR))
    assert r.status_code == 202, r.text
    plain = post_trial(stack, capture, adapt_subject="false")
    assert plain.status_code == 202, plain.text
    job = stack.wait(r.headers["Location"])
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    subject = job["result"]["subject_adaptation"]
    assert subject["frames"] > 100 and subject["features"] > 0 and 0 < subject["profiled"] <= 1, subject
    report = stack.client.get(job["links"]["report"]).json()
    assert report["subject_adaptation"] == subject and report["model_version"] == WITH_PRIOR
    assert report["overall"]["coverage"] > 0.5, report["overall"]
    job = stack.wait(plain.headers["Location"])
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    assert "subject_adaptation" not in job["result"]
    assert "subject_adaptation" not in stack.client.get(job["links"]["report"]).json()
