"""Downloads and verify-with-a-file on a real stack, where a review found them wrong: a download named after
an upload whose name is not latin-1 (it answered 500), a corrected C3D sent while the trial is still being
labelled (the label job's output then overwrote the file's record), a failed trial verified with a file
nothing was checked against, and a corrected C3D past the limits every upload is held to."""

from __future__ import annotations

import hashlib
from email.message import EmailMessage
from pathlib import Path

import httpx
import numpy as np
import pytest
import sqlalchemy as sa

from models_store.schema import trials
from services.api.downloads import content_disposition
from tests.conftest import data_path
from tests.security.test_reliability_uploads import multipart
from tests.support.api_stack import unlabelled_capture
from tests.support.downloads import saved_as
from tests.webapp.test_webapp_api import _c3d_markers, _clinic_file

pytestmark = pytest.mark.services

PROBLEM = "application/problem+json"
# what a clinic's Windows export may be called; the server keeps the invalid byte as U+FFFD
NAME = "Łódź – gång ".encode() + b"\xff.c3d"
STORED_STEM = "Łódź – gång \ufffd"


def _problem(r: httpx.Response, status: int, slug: str) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["type"].endswith(slug), body
    return body


def _attachment_name(r: httpx.Response) -> str:
    assert r.status_code == 200, r.text
    return saved_as(r.headers["content-disposition"])


def _send(client: httpx.Client, trial: str, path: Path) -> httpx.Response:
    with path.open("rb") as fh:
        return client.post(f"/v1/trials/{trial}/verify", files={"file": (path.name, fh)})


def _row(stack, trial: str) -> dict:
    with stack.store.engine.connect() as conn:
        q = sa.select(
            trials.c.status, trials.c.verified, trials.c.corrected, trials.c.report, trials.c.corrected_c3d
        ).where(trials.c.id == trial)
        return dict(conn.execute(q).first()._mapping)


def test_content_disposition_parses_for_any_name():
    for name in ("Łódź – gång.labelled.trc", 'a "quoted"; name.c3d', "x\ufffd.c3d", "plain.c3d"):
        assert saved_as(content_disposition(name)) == name
        msg = EmailMessage()  # and a mail/HTTP header parser reads it as one attachment
        msg["content-disposition"] = content_disposition(name)
        assert msg.get_content_disposition() == "attachment" and msg.get_filename()


def test_verify_while_labelling_failed_trials_downloads_and_limits(stack, tmp_path):
    src = unlabelled_capture(
        data_path("gait-walknorm", "walkNorm_NP1006a12.c3d"), tmp_path / "a.c3d", n_frames=150
    )
    other = unlabelled_capture(
        data_path("gait-walknorm", "walkNorm_NP1008a11.c3d"), tmp_path / "b.c3d", n_frames=150, seed=3
    )
    # the worker is stopped, so the label jobs stay queued
    stack.procs["worker"].terminate()
    stack.procs["worker"].wait(60)
    try:
        body, ctype = multipart(NAME, src.read_bytes())
        r = stack.client.post("/v1/trials", content=body, headers={"content-type": ctype})
        assert r.status_code == 202, r.text
        job_a = r.headers["Location"]
        trial_a = r.json()["links"]["trial"].rsplit("/", 1)[-1]
        r = stack.upload(other)
        assert r.status_code == 202, r.text
        job_b = r.json()["id"]
        trial_b = r.json()["links"]["trial"].rsplit("/", 1)[-1]

        # a corrected C3D while the label job is queued: refused, nothing stored
        detail = _problem(_send(stack.client, trial_a, other), 409, "trial-labelling")["detail"]
        assert "being labelled" in detail
        row = _row(stack, trial_a)
        assert not row["verified"] and not row["corrected"] and row["corrected_c3d"] is None

        # trial B's labelling fails, as a worker records it
        assert stack.store.jobs.fail(job_b, "the labeller crashed")
        stack.store.trials.set_failed(trial_b, {"error": "the labeller crashed"}, job_b)
    finally:
        stack.start_worker()
    job = stack.wait(job_a)
    assert job["status"] == "succeeded", job

    # every download is named after the upload, in a header that parses
    for what in ("labelled.c3d", "labelled.trc"):
        r = stack.client.get(f"/v1/trials/{trial_a}/{what}")
        assert _attachment_name(r) == f"{STORED_STEM}.{what}"
    labelled = tmp_path / "labelled.c3d"
    labelled.write_bytes(stack.client.get(f"/v1/trials/{trial_a}/labelled.c3d").content)
    swap = {"op": "swap", "marker": "LANK", "other": "RANK", "frames": [20, 59]}
    r = stack.client.post(f"/v1/trials/{trial_a}/corrections", json={"corrections": [swap]})
    assert r.status_code == 200, r.text
    for what in ("corrected.c3d", "corrected.trc"):
        r = stack.client.get(f"/v1/trials/{trial_a}/{what}")
        assert _attachment_name(r) == f"{STORED_STEM}.{what}"
    assert (
        stack.client.get(f"/v1/trials/{trial_a}/labelled.trc")
        .text.splitlines()[0]
        .endswith(f"{STORED_STEM}.labelled.trc")
    )  # the TRC's header names the file too

    # the failed trial B: a file is checked against its input's frames and its model's markers
    rv = stack.client.get(f"/v1/trials/{trial_a}/review").json()
    markers = rv["markers"]
    knees = ("LKNE", "RKNE", slice(60, 80))
    short = _clinic_file(stack, trial_b, labelled, tmp_path / "short.c3d", markers, knees, n_frames=100)
    mismatch = "corrected-c3d-mismatch"
    assert "100 frames" in _problem(_send(stack.client, trial_b, short), 422, mismatch)["detail"]
    partial = _clinic_file(stack, trial_b, labelled, tmp_path / "partial.c3d", markers, knees, drop="LKNE")
    assert "LKNE" in _problem(_send(stack.client, trial_b, partial), 422, mismatch)["detail"]
    assert not _row(stack, trial_b)["verified"]
    mine = _clinic_file(stack, trial_b, labelled, tmp_path / "NP1008 fixed.c3d", markers, knees)
    r = _send(stack.client, trial_b, mine)
    assert r.status_code == 200 and r.json()["verified"], r.text
    row = _row(stack, trial_b)
    assert row["corrected"] and bytes(row["corrected_c3d"]) == mine.read_bytes()
    (entry,) = row["report"]["corrected_files"]  # recorded, with the file, in one transaction
    assert entry["file"] == mine.name and entry["after"] == 0
    assert entry["sha256"] == hashlib.sha256(mine.read_bytes()).hexdigest()
    assert row["report"]["error"] == "the labeller crashed"  # the failure report is kept

    # a corrected C3D past the server's limits gets the answer an upload of it gets
    wide = _clinic_file(stack, trial_a, labelled, tmp_path / "wide.c3d", markers, knees, empty_channels=1100)
    before = stack.client.get(f"/v1/trials/{trial_a}/corrected.c3d").content
    verify_answer = _problem(_send(stack.client, trial_a, wide), 422, "too-many-points")
    upload_answer = _problem(stack.upload(wide), 422, "too-many-points")
    assert verify_answer["detail"] == upload_answer["detail"]
    assert stack.client.get(f"/v1/trials/{trial_a}/corrected.c3d").content == before
    assert not _row(stack, trial_a)["verified"]
    # within them, the file verifies the labelled trial
    ok = _clinic_file(stack, trial_a, labelled, tmp_path / "Łódź fixed.c3d", markers, knees)
    r = _send(stack.client, trial_a, ok)
    assert r.status_code == 200 and r.json()["verified"], r.text
    (entry,) = _row(stack, trial_a)["report"]["corrected_files"]
    assert entry["file"] == ok.name and entry["after"] == 1
    got = _c3d_markers(tmp_path / "Łódź fixed.c3d", markers)
    assert np.isfinite(got).all(axis=2).mean() > 0.9
