"""Attacks on the REST API of a real server process: reading without a key, reading, verifying and
erasing another clinic's trials, changing models with a clinic key. Each with the status it must get."""

from __future__ import annotations

import uuid

import httpx
import pytest
import sqlalchemy as sa

from models_store.schema import jobs, trials
from tests.security.conftest import problem, upload_and_wait

pytestmark = pytest.mark.services

PUBLIC = {"/healthz", "/readyz", "/docs", "/redoc", "/openapi.json", "/docs/oauth2-redirect"}


def _trial_urls(job: dict) -> list[str]:
    tid = job["result"]["trial_id"]
    return [
        f"/v1/trials/{tid}",
        job["links"]["self"],
        f"/v1/trials/{tid}/labelled.c3d",
        f"/v1/trials/{tid}/report",
        f"/v1/trials/{tid}/report.html",
    ]


def test_reads_without_a_key_are_401_and_leak_nothing(stack, anonymous, trial_a):
    """The issue's first finding: the labelled C3D of a patient came back 200 to anyone."""
    for url in [*_trial_urls(trial_a), "/v1/models", "/v1/models/gait/versions", "/v1/audit"]:
        r = anonymous.get(url)
        body = problem(r, 401)
        assert body["type"].endswith("api-key-required"), url
        assert r.headers["www-authenticate"].startswith("Bearer"), url
        assert "patient-0042" not in r.text and trial_a["result"]["trial_id"] not in body["detail"]
    for bad in ("Bearer mcl_guessed", "Basic dXNlcjpwYXNz", "Bearer", "mcl_no_scheme"):
        r = anonymous.get(_trial_urls(trial_a)[2], headers={"Authorization": bad})
        assert r.status_code == 401 and r.content[:4] != b"\x02\x50", bad


def test_every_operation_but_health_and_docs_needs_a_key(stack, anonymous):
    """Every path and method the server publishes, read or write: 401 without a key."""
    spec = anonymous.get("/openapi.json").json()
    assert anonymous.get("/healthz").status_code == 200
    assert anonymous.get("/readyz").status_code == 200
    assert anonymous.get("/docs").status_code == 200 and anonymous.get("/redoc").status_code == 200
    fake = {"trial_id": str(uuid.uuid4()), "job_id": str(uuid.uuid4()), "motion": "gait", "version": "1"}
    checked = 0
    for path, ops in spec["paths"].items():
        if path in PUBLIC:
            continue
        url = path.format(**fake)
        for method in ops:
            r = anonymous.request(method.upper(), url, json={})
            assert problem(r, 401)["type"].endswith("api-key-required"), f"{method} {path}"
            assert "security" in ops[method], f"{method} {path} does not declare its key"
            checked += 1
    assert checked >= 15


def test_a_revoked_key_is_refused_within_seconds(stack, capture):
    import time

    rec, key = stack.store.api_keys.create("leaver", clinic="clinic-a")
    client = stack.client_for(key)
    assert client.get("/v1/models").status_code == 200
    stack.store.api_keys.revoke(rec.id)
    deadline = time.monotonic() + 10  # the API trusts a checked key for 5 s
    while client.get("/v1/models").status_code == 200:
        assert time.monotonic() < deadline, "revoked key still accepted after 10 s"
        time.sleep(0.5)
    problem(client.get("/v1/models"), 401)


def test_another_clinics_trial_and_job_are_404_like_a_missing_one(stack, clinic_b, trial_a):
    """Key B must not learn that A's ids exist: the same 404 and the same text as for a random id."""
    tid = trial_a["result"]["trial_id"]
    missing = str(uuid.uuid4())
    for url in _trial_urls(trial_a):
        body = problem(clinic_b.get(url), 404)
        ghost_url = url.replace(tid, missing).replace(trial_a["id"], missing)
        ghost = problem(clinic_b.get(ghost_url), 404)
        assert body["type"] == ghost["type"] and body["detail"].replace(tid, missing).replace(
            trial_a["id"], missing
        ) == ghost["detail"], url


def test_the_owner_clinic_and_an_admin_read_the_trial(stack, clinic_a, trial_a):
    tid = trial_a["result"]["trial_id"]
    assert clinic_a.get(f"/v1/trials/{tid}").json()["original_name"] == "patient-0042.c3d"
    r = clinic_a.get(f"/v1/trials/{tid}/labelled.c3d")
    assert r.status_code == 200 and r.content[1] == 0x50
    assert stack.admin.get(f"/v1/trials/{tid}/report").status_code == 200
    entries = stack.admin.get("/v1/audit", params={"target": tid}).json()
    upload = next(e for e in entries if e["action"] == "trial.upload")
    assert (upload["key_name"], upload["clinic"]) == ("physio-a", "clinic-a")
    assert any(e["action"] == "trial.download" and e["clinic"] == "clinic-a" for e in entries)


def test_verify_by_another_clinic_is_404_and_changes_nothing(stack, clinic_a, clinic_b, trial_a, capture):
    """The issue: key B verified A's trial with an unrelated C3D, which then fed retraining."""
    tid = trial_a["result"]["trial_id"]
    unrelated = capture.read_bytes()
    problem(clinic_b.post(f"/v1/trials/{tid}/verify", files={"file": ("x.c3d", unrelated)}), 404)
    problem(clinic_b.post(f"/v1/trials/{tid}/verify"), 404)
    t = stack.store.trials.get(tid)
    assert not t.verified and not t.corrected
    # an admin sees the trial but verifying is the clinic's act: refused, not hidden
    assert problem(stack.admin.post(f"/v1/trials/{tid}/verify"), 403)["type"].endswith("clinic-required")
    assert not stack.store.trials.get(tid).verified
    r = clinic_a.post(f"/v1/trials/{tid}/verify")
    assert r.status_code == 200 and r.json()["verified"] is True
    assert tid in {t.id for t in stack.store.trials.list_verified("gait")}


def test_delete_by_another_clinic_is_404_and_the_owner_erases_everything(stack, clinic_a, clinic_b, capture):
    job = upload_and_wait(stack, clinic_a, capture)
    tid = job["result"]["trial_id"]
    problem(clinic_b.delete(f"/v1/trials/{tid}"), 404)
    assert stack.store.trials.get(tid).has_labelled
    r = clinic_a.delete(f"/v1/trials/{tid}")
    assert r.status_code == 204, r.text
    for url in _trial_urls(job):
        problem(clinic_a.get(url), 404)
    problem(clinic_a.delete(f"/v1/trials/{tid}"), 404)
    with stack.store.engine.connect() as conn:
        assert conn.execute(sa.select(trials.c.id).where(trials.c.id == tid)).first() is None
        assert conn.execute(sa.select(jobs.c.id).where(jobs.c.id == job["id"])).first() is None
    (entry,) = [e for e in stack.admin.get("/v1/audit", params={"action": "trial.delete"}).json()
                if e["target"] == tid]
    assert (entry["key_name"], entry["clinic"]) == ("physio-a", "clinic-a")


def test_clinic_keys_cannot_train_mine_promote_roll_back_or_delete_models(stack, clinic_a):
    """The issue: any key trained with alias production, promoted or rolled back for every clinic."""
    before_jobs = len(stack.store.jobs.list(limit=10_000))
    before = stack.store.models.resolve("gait", "production").version
    attempts = [
        ("POST", "/v1/models/gait/train", {"params": {"files": ["gait-walknorm/walkNorm_NP1001a16.c3d"],
                                                      "alias": "production"}}),
        ("POST", "/v1/models/gait/train", None),
        ("POST", "/v1/models/gait/mine", {"params": {"files": ["a.c3d", "b.c3d"]}}),
        ("POST", "/v1/models/gait/promote", {"version": str(before), "force": True}),
        ("POST", "/v1/models/gait/rollback", None),
        ("DELETE", f"/v1/models/gait/versions/{before}", None),
        ("GET", "/v1/audit", None),
    ]
    for method, url, body in attempts:
        r = clinic_a.request(method, url, json=body)
        assert problem(r, 403)["type"].endswith("admin-required"), (method, url)
    assert len(stack.store.jobs.list(limit=10_000)) == before_jobs  # nothing was queued
    assert stack.store.models.resolve("gait", "production").version == before


def test_oversized_and_malformed_admin_requests_are_4xx(stack):
    problem(stack.admin.post("/v1/models/gait/promote", json={"version": "99999999999"}), 422)
    problem(stack.admin.delete("/v1/models/gait/versions/99999999999"), 422)
    problem(stack.admin.get("/v1/audit", params={"limit": 10**6}), 422)
    problem(stack.admin.get("/v1/audit", params={"action": "x'; DROP TABLE audit_log; --"}), 422)


def test_job_errors_name_no_server_path(stack, clinic_a, capture):
    """A trial the worker cannot read fails with a text that names the client's file, not the
    server's folders (worker temp dirs, data folder, install path)."""
    data = bytearray(capture.read_bytes())
    data[512 * 2 :] = b"\xff" * (len(data) - 1024)  # header kept, parameters and frames destroyed
    broken = capture.with_name("broken.c3d")
    broken.write_bytes(bytes(data))
    r = stack.upload(broken, client=clinic_a)
    if r.status_code != 202:
        body = problem(r, r.status_code)
        assert "/tmp" not in body["detail"] and str(stack.tmp) not in body["detail"]
        return
    job = stack.wait(r.headers["Location"], client=clinic_a)
    assert job["status"] == "failed" and job["error"], job
    for secret in ("/tmp/", str(stack.tmp), "/work/", "site-packages", "mocaplabel-job-"):
        assert secret not in job["error"], job["error"]


def test_readyz_tells_an_anonymous_caller_no_internals(stack, anonymous):
    body = anonymous.get("/readyz").json()
    assert set(body["checks"]) == {"database", "broker", "model", "storage"}
    for value in body["checks"].values():
        assert "/" not in value and "@" not in value and "postgres" not in value.lower(), value


def test_raw_socket_without_a_key_gets_nothing(stack, trial_a):
    """No client library niceties: a bare HTTP request for the labelled C3D."""
    tid = trial_a["result"]["trial_id"]
    r = httpx.get(f"{stack.base}/v1/trials/{tid}/labelled.c3d")
    assert r.status_code == 401 and len(r.content) < 2000
