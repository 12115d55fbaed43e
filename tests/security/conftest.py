"""One real API server (uvicorn + a Celery label worker on this machine's PostgreSQL and Redis) for the
attack tests, with three clinics' keys and an admin key, and one labelled trial of clinic A."""

from __future__ import annotations

import shutil

import pytest

from tests.conftest import data_path
from tests.support.api_stack import ApiStack, unlabelled_capture

GAIT_TRIAL = ("gait-walknorm", "walkNorm_NP1022a05.c3d")


@pytest.fixture(scope="package")
def stack(tmp_path_factory):
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    s = ApiStack(tmp_path_factory.mktemp("security"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="package")
def clinic_a(stack):
    return stack.clinic_client("clinic-a", "physio-a")


@pytest.fixture(scope="package")
def clinic_b(stack):
    return stack.clinic_client("clinic-b", "physio-b")


@pytest.fixture(scope="package")
def anonymous(stack):
    return stack.client_for(None)


@pytest.fixture(scope="package")
def capture(tmp_path_factory):
    """An unlabelled capture (first 120 frames of a held-out walkNorm trial), as a clinic sends it."""
    return unlabelled_capture(
        data_path(*GAIT_TRIAL), tmp_path_factory.mktemp("capture") / "patient-0042.c3d", n_frames=120
    )


def upload_and_wait(stack, client, path) -> dict:
    r = stack.upload(path, client=client)
    assert r.status_code == 202, r.text
    job = stack.wait(r.headers["Location"], client=client)
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    return job


@pytest.fixture(scope="package")
def trial_a(stack, clinic_a, capture) -> dict:
    """Clinic A's labelled trial: its job (with links and result.trial_id)."""
    return upload_and_wait(stack, clinic_a, capture)


def problem(r, status: int) -> dict:
    assert r.status_code == status, f"{r.status_code} {r.text[:500]}"
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["status"] == status and body["title"]
    return body
