"""The upload field ``marker_model`` picks the motion's model for a marker model (issue 15), end to end
(real HTTP, PostgreSQL, Redis and a Celery worker, as in test_api_e2e.py).

A fresh store holds the shipped gait models: Helen Hayes (version 1, production) and Plug-in Gait lower
body (version 2, 16 markers, never promoted: only ``marker_model=plug-in-gait-lower-16`` reaches it).
This checks which model labels an upload, not how well: the upload is a trial of a subject both were
trained on (NP1002a12); held-out subjects are the benchmarks' business.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from models_store.default import shipped_marker_models
from tests.api.test_api_e2e import _problem
from tests.conftest import data_path
from tests.support.api_stack import ApiStack, post_trial, stored_rows, unlabelled_capture

pytestmark = pytest.mark.services

LOWER = "plug-in-gait-lower-16"
SHIPPED = shipped_marker_models("gait")  # versions 1, 2, ... of a fresh store, in this order
NOT_FOUND = "urn:mocaplabel:problem:marker-model-not-found"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    s = ApiStack(tmp_path_factory.mktemp("api-marker-model"))
    try:
        shipped = [(v.version, v.marker_model) for v in s.store.models.list_versions("gait")]
        assert shipped[:2] == [(1, "helen-hayes-15"), (2, LOWER)], shipped
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """Another trial of a training subject: its lower-body markers as an unlabelled capture (300 frames)."""
    src = data_path("gait-walknorm", "walkNorm_NP1002a12.c3d")
    return unlabelled_capture(src, tmp_path_factory.mktemp("trial") / "lower.c3d", marker_model=LOWER,
                              n_frames=300)




def test_marker_model_picks_its_model_and_is_recorded_on_the_trial_and_job(stack, capture):
    """marker_model=plug-in-gait-lower-16 labels with version 2 although production is version 1: the
    job (queued and finished), the trial, the report and the labels all say so."""
    r = post_trial(stack, capture, marker_model=LOWER)
    assert r.status_code == 202, r.text
    queued = r.json()
    assert (queued["model_version"], queued["marker_model"]) == ("2", LOWER), queued
    plain = post_trial(stack, capture)  # no field: production, whatever its marker model
    assert plain.status_code == 202, plain.text
    assert (plain.json()["model_version"], plain.json()["marker_model"]) == ("1", "helen-hayes-15")

    job = stack.wait(r.headers["Location"])
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    assert (job["result"]["model_version"], job["result"]["marker_model"]) == (2, LOWER)
    assert (job["model_version"], job["marker_model"]) == ("2", LOWER)
    trial = stack.client.get(job["links"]["trial"]).json()
    assert (trial["model_version"], trial["marker_model"]) == ("2", LOWER), trial
    report = stack.client.get(job["links"]["report"]).json()
    assert report["model_version"] == 2 and report["marker_model"] == LOWER
    from mocaplabel.markers import load_marker_model

    assert [m["marker"] for m in report["markers"]] == list(load_marker_model(LOWER).markers)
    assert report["overall"]["coverage"] > 0.9, report["overall"]

    job = stack.wait(plain.headers["Location"])
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    trial = stack.client.get(job["links"]["trial"]).json()
    assert (trial["model_version"], trial["marker_model"]) == ("1", "helen-hayes-15"), trial


def test_a_marker_model_the_motion_has_no_model_for_is_404_naming_those_it_has(stack, capture):
    before = stored_rows(stack)
    body = _problem(post_trial(stack, capture, marker_model="my-lab-62"), 404)
    assert body["type"] == NOT_FOUND, body
    assert body["marker_models"] == sorted(SHIPPED), body
    assert "no model for marker model 'my-lab-62'" in body["detail"] and LOWER in body["detail"]
    assert stored_rows(stack) == before


def test_marker_model_and_a_version_of_another_marker_model_disagree(stack, capture):
    before = stored_rows(stack)
    body = _problem(post_trial(stack, capture, marker_model=LOWER, model_version="1"), 404)
    assert "version 1 is for marker model helen-hayes-15, not plug-in-gait-lower-16" in body["detail"], body
    body = _problem(post_trial(stack, capture, marker_model="../etc/passwd"), 422)
    assert body["type"] == "urn:mocaplabel:problem:upload-fields" and "'marker_model'" in body["detail"]
    assert stored_rows(stack) == before


def test_models_list_the_marker_model_of_every_version(stack):
    (gait,) = [m for m in stack.client.get("/v1/models").json() if m["motion"] == "gait"]
    assert gait["production"] == "1"
    assert gait["marker_models"] == {mm: str(v) for v, mm in enumerate(SHIPPED, start=1)}, gait
    versions = stack.client.get("/v1/models/gait/versions").json()
    assert [(v["version"], v["marker_model"]) for v in versions] == [
        (str(v), mm) for v, mm in enumerate(SHIPPED, start=1)]


def test_an_explicit_alias_is_never_substituted_and_the_fallback_skips_lab_and_refused(stack, capture):
    """Review of the fallback: an unset or mistyped ``model_version`` with marker_model is the same 409 as
    without it; the production fallback never takes clinic A's lab calibration (newer) nor a version
    the gate refused, and with nothing left it is 404 naming what exists. Nothing is stored on a refusal."""
    from models_store.db import utcnow
    from models_store.schema import evaluations

    before = stored_rows(stack)
    for alias in ("candidate", "prodution"):
        plain = _problem(post_trial(stack, capture, model_version=alias), 409)
        named = _problem(post_trial(stack, capture, model_version=alias, marker_model=LOWER), 409)
        assert (named["type"], named["detail"]) == (plain["type"], plain["detail"]), (plain, named)
    assert stored_rows(stack) == before

    lab = stack.store.models.register(  # v2's own bytes (a real model) with clinic A's lineage
        "gait", stack.store.models.load_bytes("gait", 2)[1], marker_model=LOWER, parent_version=2,
        params={"lab_calibration": {"clinic": "clinic-a", "trial_ids": ["t1"], "base_version": 2}},
    )
    try:
        assert lab.version == len(SHIPPED) + 1
        (gait,) = [m for m in stack.client.get("/v1/models").json() if m["motion"] == "gait"]
        assert gait["marker_models"] == {mm: str(v) for v, mm in enumerate(SHIPPED, start=1)}, gait
        r = post_trial(stack, capture, marker_model=LOWER)
        assert r.status_code == 202, r.text
        assert (r.json()["model_version"], r.json()["marker_model"]) == ("2", LOWER)
        job = stack.wait(r.headers["Location"])
        assert job["status"] == "succeeded" and job["result"]["model_version"] == 2, job

        with stack.store.engine.begin() as conn:  # the gate's verdict on v2, as models_store.gate records it
            conn.execute(evaluations.insert().values(
                motion="gait", version=2, production_version=1, validation={"files": []},
                candidate_metrics={"fa": 0.5}, production_metrics={"fa": 0.9}, passed=False,
                rule="test: worse than production", forced=False, by="test (admin)", created=utcnow()))
        before = stored_rows(stack)
        body = _problem(post_trial(stack, capture, marker_model=LOWER), 404)
        assert body["type"] == NOT_FOUND and body["marker_models"] == sorted(set(SHIPPED) - {LOWER}), body
        assert f"v{lab.version} is clinic-a's lab calibration" in body["detail"], body
        assert "v2 was refused by the gate" in body["detail"], body
        assert stored_rows(stack) == before
    finally:
        with stack.store.engine.begin() as conn:
            ev = evaluations.c
            conn.execute(evaluations.delete().where(ev.motion == "gait", ev.version == 2))
        stack.store.models.delete("gait", lab.version)


def test_label_frames_json_takes_a_marker_model(stack):
    """POST /v1/label with ``marker_model`` labels with that marker model's model, as an upload does; an
    unknown marker model is 404 naming the ones the motion has, a malformed one 422."""
    from mocaplabel.markers import load_marker_model
    from tests.conftest import HELD_OUT_TRIALS, walknorm_trial

    pts, vertical = load_marker_model(LOWER).extract(walknorm_trial(HELD_OUT_TRIALS[0]))
    complete = np.flatnonzero(np.isfinite(pts).all(axis=(1, 2)))
    cloud = pts[complete[len(complete) // 2]]
    perm = np.random.default_rng(0).permutation(len(cloud))
    frame = {"points": cloud[perm].tolist()}
    r = stack.client.post("/v1/label", json={"marker_model": LOWER, "vertical_axis": vertical,
                                             "frames": [frame]})
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["model_version"], body["marker_model"]) == ("2", LOWER), body
    assert body["markers"] == list(load_marker_model(LOWER).markers)
    (got,) = body["frames"]
    hits = sum(perm[a] == j for j, a in enumerate(got["assignment"]) if a >= 0)
    assert hits >= 14, got  # the candidate given to marker j is the point that was marker j
    plain = stack.client.post("/v1/label", json={"vertical_axis": vertical, "frames": [frame]}).json()
    assert (plain["model_version"], plain["marker_model"]) == ("1", "helen-hayes-15")
    again = stack.client.post("/v1/label", json={"marker_model": LOWER, "frames": [frame]}).json()
    assert again["model_version"] == "2"  # the cached answer is the marker model's, not production's

    body = _problem(stack.client.post("/v1/label", json={"marker_model": "my-lab-62", "frames": [frame]}),
                    404)
    assert body["type"] == NOT_FOUND and body["marker_models"] == sorted(SHIPPED), body
    body = _problem(stack.client.post("/v1/label", json={"marker_model": LOWER, "model_version": "1",
                                                         "frames": [frame]}), 404)
    assert "is for marker model helen-hayes-15, not plug-in-gait-lower-16" in body["detail"], body
    _problem(stack.client.post("/v1/label", json={"marker_model": "../etc/passwd", "frames": [frame]}), 422)
