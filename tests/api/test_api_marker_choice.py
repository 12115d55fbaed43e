"""An upload that names no marker model, end to end (real HTTP, PostgreSQL, Redis and a Celery worker):
a full-body capture goes to the motion's full-body model and the job, the trial and the report say why;
a Helen Hayes capture stays with production (mocaplabel.markers.choice)."""

from __future__ import annotations

import dataclasses
import shutil

import pytest

from mocaplabel.markers.auto import physical_markers
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, data_path, trained_model_bytes, walknorm_trial
from tests.support.api_stack import ApiStack, post_trial, unlabelled_capture
from tests.support.trials import anonymous_walknorm

pytestmark = pytest.mark.services

FULL = "plug-in-gait-39"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    from mocaplabel.training import TrainConfig

    # a real model by body part (fast settings, as tests/core/test_parts.py trains it)
    blob = trained_model_bytes(TRAIN_TRIALS, dataclasses.replace(TrainConfig.fast(), step=32), FULL)
    s = ApiStack(tmp_path_factory.mktemp("api-marker-choice"))
    try:
        s.full_version = s.store.models.register("gait", blob, marker_model=FULL).version
        assert s.store.models.resolve("gait", "production").marker_model == "helen-hayes-15"
        yield s
    finally:
        s.close()


def test_a_full_body_capture_is_labelled_by_the_full_body_model_and_says_why(stack, tmp_path):
    name = HELD_OUT_TRIALS[0]
    capture = anonymous_walknorm(tmp_path, physical_markers(walknorm_trial(name)), name)
    r = post_trial(stack, capture)
    assert r.status_code == 202, r.text
    assert (r.json()["model_version"], r.json()["marker_model"]) == (str(stack.full_version), FULL), r.json()
    job = stack.wait(r.headers["Location"], timeout=600)
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    why = job["result"]["marker_model_choice"]
    assert why.startswith("frames hold 78 points, more than helen-hayes-15 knows (15 markers)"), why
    report = stack.client.get(job["links"]["report"]).json()
    assert report["marker_model_choice"] == why and report["marker_model"] == FULL
    assert len(report["markers"]) == 34  # walkNorm carries 34 of its 39 (no UPA, FRM, RBAK)
    page = stack.client.get(job["links"]["report"] + ".html").text
    assert "why this marker model" in page and "frames hold 78 points" in page
    named = post_trial(stack, capture, marker_model="helen-hayes-15")  # asking is never overridden
    assert (named.json()["model_version"], named.json()["marker_model"]) == ("1", "helen-hayes-15")


def test_a_helen_hayes_capture_stays_with_production(stack, tmp_path):
    src = data_path("gait-walknorm", HELD_OUT_TRIALS[1])
    r = post_trial(stack, unlabelled_capture(src, tmp_path / "hh.c3d", n_frames=100))
    assert r.status_code == 202, r.text
    assert r.json()["marker_model"] == "helen-hayes-15", r.json()
    job = stack.wait(r.headers["Location"])
    assert job["status"] == "succeeded" and "marker_model_choice" not in job["result"], job
