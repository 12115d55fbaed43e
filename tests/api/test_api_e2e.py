"""The REST API end to end, as a clinic uses it: real HTTP (uvicorn on a free port), real PostgreSQL and
Redis of this machine, and a real Celery worker process (no eager mode).

Each run gets its own PostgreSQL database and its own Celery queue names, so it shares the services with
other test runs without seeing their jobs. Order matters only at the end: the corpus sweep and the
schemathesis run come last because they send thousands of arbitrary requests.
"""

from __future__ import annotations

import os
import select
import shutil
import socket
import subprocess
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.conftest import ROOT, data_path
from tests.support.api_stack import ApiStack, unlabelled_capture

pytestmark = pytest.mark.services

ARTIFACTS = ROOT / "tests" / "artifacts"
GAIT_TRIAL = ("gait-walknorm", "walkNorm_NP1022a05.c3d")  # a subject held out of the training split
UPLOAD_CAP = 8 * 1024 * 1024


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    s = ApiStack(
        tmp_path_factory.mktemp("api-e2e"),
        extra_env={"MOCAPLABEL_MAX_UPLOAD_BYTES": str(UPLOAD_CAP)},
        worker_concurrency=2,  # the corpus sweep labels ~50 000 frames
    )
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def gait_trial(tmp_path_factory) -> Path:
    """An unlabelled Helen Hayes capture (anonymous shuffled trajectories, analogs, force plates, events)
    made from a labelled walkNorm trial: what a clinic sends."""
    return unlabelled_capture(data_path(*GAIT_TRIAL), tmp_path_factory.mktemp("trial") / "NP1022a05.c3d")


@pytest.fixture(scope="module")
def labelled(stack, gait_trial, tmp_path_factory):
    """The gait trial uploaded, labelled by the worker and downloaded: (job, path of the labelled C3D)."""
    r = stack.upload(gait_trial)
    assert r.status_code == 202, r.text
    assert r.headers["Location"].startswith("/v1/jobs/")
    assert r.json()["status"] in ("queued", "running", "succeeded")
    job = stack.wait(r.headers["Location"])
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    out = tmp_path_factory.mktemp("labelled") / "labelled.c3d"
    r = stack.client.get(job["links"]["labelled_c3d"])
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    out.write_bytes(r.content)
    return job, out


def _problem(r: httpx.Response, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["status"] == status and body["title"]
    return body


def test_readyz_checks_database_broker_model_and_storage(stack):
    r = stack.client.get("/readyz")
    assert r.status_code == 200, r.text
    assert r.json()["checks"] == {"database": "ok", "broker": "ok", "model": "ok", "storage": "ok"}


def test_models_lists_the_shipped_gait_model(stack):
    motions = {m["motion"]: m for m in stack.client.get("/v1/models").json()}
    assert motions["gait"]["production"] is not None
    versions = stack.client.get("/v1/models/gait/versions").json()
    assert any("production" in v["aliases"] for v in versions)


def test_upload_label_download_keeps_analogs_forceplates_events(labelled, gait_trial):
    import ezc3d

    _job, out = labelled
    src, dst = (
        ezc3d.c3d(str(gait_trial), extract_forceplat_data=True),
        ezc3d.c3d(str(out), extract_forceplat_data=True),
    )
    np.testing.assert_array_equal(src["data"]["analogs"], dst["data"]["analogs"])
    for group in ("ANALOG", "FORCE_PLATFORM", "EVENT"):
        for name, param in src["parameters"][group].items():
            if isinstance(param, dict) and "value" in param:
                got = dst["parameters"][group][name]["value"]
                assert np.array_equal(np.asarray(param["value"]), np.asarray(got)), f"{group}:{name} changed"
    assert len(src["data"]["platform"]) == len(dst["data"]["platform"]) > 0
    for a, b in zip(src["data"]["platform"], dst["data"]["platform"], strict=True):
        np.testing.assert_allclose(a["force"], b["force"])
    assert dst["header"]["points"]["frame_rate"] == src["header"]["points"]["frame_rate"]


def test_report_json(stack, labelled):
    job, _out = labelled
    r = stack.client.get(job["links"]["report"])
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    rep = r.json()
    assert rep["n_frames"] == 431 and rep["rate"] == 150.0
    assert [m["marker"] for m in rep["markers"]][:3] == ["LASI", "RASI", "SACR"]
    for m in rep["markers"]:
        assert 0 <= m["coverage"] <= 1
    assert rep["overall"]["coverage"] > 0.9, rep["overall"]
    assert rep["overall"]["mean_confidence"] > 0.5, rep["overall"]
    assert len(rep["timeline"]["coverage"]) == rep["n_frames"]


def test_temporal_upload_fills_the_gaps_a_per_frame_job_leaves(stack, gait_trial, tmp_path):
    """`temporal=true` on upload: the worker consolidates over time. On a capture where half the markers
    vanish for a few frames now and then (more than the occlusion search's 5 hidden markers, so no frame
    labelling exists), the per-frame job leaves those frames unlabelled and the temporal one fills the
    markers still seen from their trajectories; the report says how many labels were filled and
    withdrawn."""
    from mocaplabel.io import read_trial, write_labelled_c3d

    src = read_trial(gait_trial)
    pts = src.points.copy()
    rng = np.random.default_rng(3)
    for t0 in range(5, len(pts) - 10, 12):  # every 12 frames 7 channels vanish for 1-3 frames
        pts[t0 : t0 + rng.integers(1, 4), rng.choice(pts.shape[1], size=7, replace=False)] = np.nan
    gaps = tmp_path / "gaps.c3d"
    write_labelled_c3d(gaps, marker_names=[], labelled=np.zeros((len(pts), 0, 3)), extra=pts, rate=src.rate,
                       source=None, vertical_axis=src.vertical_axis)
    reports = {}
    for flag in ("false", "true"):
        with gaps.open("rb") as fh:
            r = stack.client.post("/v1/trials", files={"file": ("gaps.c3d", fh)},
                                  data={"motion": "gait", "temporal": flag})
        assert r.status_code == 202, r.text
        job = stack.wait(r.headers["Location"])
        assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
        reports[flag] = stack.client.get(job["links"]["report"]).json()
    per, tmp = reports["false"], reports["true"]
    assert "temporal" not in per and set(tmp["temporal"]["filled"]) == {m["marker"] for m in tmp["markers"]}
    filled = sum(tmp["temporal"]["filled"].values())
    assert filled > 0 and tmp["overall"]["coverage"] > per["overall"]["coverage"] + 0.05
    assert sum(tmp["temporal"]["removed"].values()) <= 0.01 * filled
    r = stack.client.post("/v1/trials", files={"file": ("gaps.c3d", gaps.read_bytes())},
                          data={"motion": "gait", "temporal": "maybe"})
    assert "'temporal'" in _problem(r, 422)["detail"]


def test_report_page_in_chromium(stack, labelled, tmp_path):
    """The HTML report rendered by headless Chromium: a screenshot is kept under tests/artifacts/, and the
    DOM Chromium built must hold both plots (inline SVG with drawn paths) and the per-marker table."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        msg = "chromium is not installed (apt-get install -y chromium)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    job, _out = labelled
    url = stack.base + job["links"]["report_html"]
    page = stack.client.get(url)
    assert page.headers["content-type"].startswith("text/html")
    # every read needs a key, which a browser's command line cannot send: Chromium renders the page the
    # server gave the key holder (its plots are inline SVG, so the file is the whole page)
    html = tmp_path / "report.html"
    html.write_bytes(page.content)
    url = html.as_uri()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / "api_report.png"
    shot.unlink(missing_ok=True)
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--hide-scrollbars",
        "--disable-dev-shm-usage",
    ]
    run = lambda *extra: subprocess.run(  # noqa: E731
        [chromium, *flags, f"--user-data-dir={tmp_path / 'profile'}", *extra, url],
        capture_output=True,
        text=True,
        timeout=120,
    )
    res = run(f"--screenshot={shot}", "--window-size=1280,2000")
    assert shot.is_file() and shot.stat().st_size > 20_000, res.stderr[-2000:]
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    dom = run("--dump-dom").stdout
    for plot in ("coverage-plot", "confidence-plot"):
        start = dom.index(f'id="{plot}"')
        figure = dom[start : dom.index("</figure>", start)]
        assert "<svg" in figure and figure.count("<path") > 10, f"{plot} has no drawn plot"
    assert 'id="markers"' in dom and "LASI" in dom


def test_verify_puts_the_trial_in_the_retraining_set(stack, labelled):
    job, _out = labelled
    trial_id = job["result"]["trial_id"]
    assert trial_id not in {t.id for t in stack.store.trials.list_verified("gait")}
    _problem(stack.client.post(f"/v1/trials/{trial_id}/verify", headers={"Authorization": ""}), 401)
    r = stack.client.post(f"/v1/trials/{trial_id}/verify")
    assert r.status_code == 200 and r.json()["verified"] is True, r.text
    assert trial_id in {t.id for t in stack.store.trials.list_verified("gait")}
    # a clinic's corrected labelling replaces the worker's as the ground truth
    corrected = _out.read_bytes()
    r = stack.client.post(f"/v1/trials/{trial_id}/verify", files={"file": ("fixed.c3d", corrected)})
    assert r.status_code == 200, r.text
    assert stack.store.trials.get(trial_id).corrected
    assert stack.store.trials.ground_truth_bytes(trial_id) == corrected
    r = stack.client.post(f"/v1/trials/{trial_id}/verify", files={"file": ("fixed.c3d", b"not a c3d" * 200)})
    _problem(r, 415)


def test_auth_refused_without_a_key(stack, gait_trial):
    bad = {"Authorization": "Bearer mcl_not-a-key"}
    with gait_trial.open("rb") as fh:
        r = httpx.post(stack.base + "/v1/trials", files={"file": fh}, data={"motion": "gait"})
    assert _problem(r, 401)["type"].endswith("api-key-required")
    _problem(stack.client.post("/v1/label", json={"frames": [{"points": []}]}, headers=bad), 401)
    _problem(stack.client.post("/v1/models/gait/rollback", headers=bad), 401)
    n_jobs = len(stack.store.jobs.list(limit=1000))
    assert stack.upload(gait_trial, headers=bad).status_code == 401
    assert len(stack.store.jobs.list(limit=1000)) == n_jobs  # nothing was queued


def test_label_frames_synchronously(stack):
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    pts, _vertical = load_marker_model("helen-hayes-15").extract(read_trial(data_path(*GAIT_TRIAL)))
    cloud = pts[200]
    perm = np.random.default_rng(0).permutation(len(cloud))
    r = stack.client.post("/v1/label", json={"motion": "gait", "frames": [{"points": cloud[perm].tolist()}]})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model_version"] and len(body["frames"]) == 1
    frame = body["frames"][0]
    assert len(frame["assignment"]) == len(body["markers"]) == 15
    # the candidate given to marker j is the point that was marker j before the shuffle
    hits = sum(perm[a] == j for j, a in enumerate(frame["assignment"]) if a >= 0)
    assert hits >= 13, frame
    assert frame["labels"]["LASI"] == frame["assignment"][0]
    _problem(stack.client.post("/v1/label", json={"frames": [{"points": [[0, 0, "x"]]}]}), 422)
    _problem(stack.client.post("/v1/label", json={"frames": [{"points": [[1, 2, 3]]}] * 33}), 422)


def test_label_frames_from_2d_centroids(stack):
    """Three frames of a real trial filmed by a simulated 6-camera ring (0.3 px noise, no dropout, no
    spurious blobs): the API triangulates and labels them; each reconstructed candidate given to a
    marker lies within 10 mm of that marker's true position."""
    from mocaplabel.cameras import CaptureNoise, group_to_dict, rig_for_trial, simulate_capture
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    pts, vertical = load_marker_model("helen-hayes-15").extract(read_trial(data_path(*GAIT_TRIAL)))
    truth = pts[[100, 200, 300]]
    rig = rig_for_trial(truth, vertical_axis=vertical)
    frames = simulate_capture(truth, rig, CaptureNoise(noise_px=0.3, blob_dropout=0.0, spurious=0.0))
    body = {
        "motion": "gait",
        "vertical_axis": vertical,
        "calibration": group_to_dict(rig),
        "frames": [
            {"cameras": {c: b.tolist() for c, b in zip(frames.cameras, frames.frame(t), strict=True)}}
            for t in range(frames.n_frames)
        ],
    }
    r = stack.client.post("/v1/label/2d", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert len(out["frames"]) == 3
    for t, frame in enumerate(out["frames"]):
        cloud = np.asarray(frame["points"])
        assert len(cloud) >= 13
        good = [
            np.linalg.norm(cloud[a] - truth[t, j]) < 10 for j, a in enumerate(frame["assignment"]) if a >= 0
        ]
        assert len(good) >= 13 and all(good), frame["assignment"]
    bad = dict(body, calibration={"format": "nope"})
    assert "calibration" in _problem(stack.client.post("/v1/label/2d", json=bad), 422)["detail"]
    unknown = dict(body, frames=[{"cameras": {"camX": [[1.0, 2.0]]}}])
    assert "camX" in _problem(stack.client.post("/v1/label/2d", json=unknown), 422)["detail"]


def test_promote_and_rollback(stack):
    versions = stack.client.get("/v1/models/gait/versions").json()
    prod = next(v["version"] for v in versions if "production" in v["aliases"])
    _problem(stack.admin.post("/v1/models/gait/promote", json={"version": "999"}), 404)
    _problem(stack.admin.post("/v1/models/nosuch/promote", json={"version": "1"}), 404)
    r = stack.admin.post("/v1/models/gait/promote", json={"version": prod})
    assert r.status_code == 200 and r.json()["production"] == prod
    r = stack.admin.post("/v1/models/gait/rollback")
    assert r.status_code in (200, 409), r.text
    if r.status_code == 200:  # promote again so later tests keep a production model
        stack.admin.post("/v1/models/gait/promote", json={"version": prod}).raise_for_status()


def test_train_and_mine_are_jobs(stack):
    jobs = {
        "retrain": stack.admin.post("/v1/models/gait/train"),
        "train": stack.admin.post("/v1/models/gait/train", json={"params": {"files": ["x.c3d"]}}),
        "mine": stack.admin.post("/v1/models/gait/mine", json={"params": {"files": ["a.c3d", "b.c3d"]}}),
    }
    for kind, r in jobs.items():
        assert r.status_code == 202 and r.headers["Location"].startswith("/v1/jobs/"), r.text
        job = stack.admin.get(r.headers["Location"]).json()
        assert job["kind"] == kind and job["status"] in ("queued", "running", "succeeded", "failed")
    _problem(stack.admin.post("/v1/models/nosuch/train"), 404)
    _problem(stack.admin.post("/v1/models/gait/mine"), 422)


def test_no_promoted_model_is_409(stack, gait_trial):
    stack.store.models.ensure_motion("running")
    _problem(stack.upload(gait_trial, motion="running"), 409)
    _problem(stack.upload(gait_trial, motion="no-such-motion"), 404)


def test_upload_cap_enforced_while_streaming(stack):
    """A chunked upload with no Content-Length is cut off with 413 once the cap is passed, long before
    the client has finished sending."""
    boundary = "xyzboundary"
    head = (
        (
            f'--{boundary}\r\nContent-Disposition: form-data; name="motion"\r\n\r\ngait\r\n'
            f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.c3d"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n"
        ).encode()
        + bytes([2, 0x50])
        + bytes(1022)
    )
    chunk = bytes(256 * 1024)
    sent, answer = 0, b""
    with socket.create_connection(("127.0.0.1", stack.port), timeout=10) as sock:
        sock.sendall(
            (
                f"POST /v1/trials HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {stack.key}\r\n"
                f"Content-Type: multipart/form-data; boundary={boundary}\r\n"
                "Transfer-Encoding: chunked\r\n\r\n"
            ).encode()
        )
        for piece in [head] + [chunk] * 400:  # up to 100 MiB
            try:
                sock.sendall(f"{len(piece):x}\r\n".encode() + piece + b"\r\n")
            except OSError:  # reset, broken pipe, or a send that blocks because the server stopped reading
                break
            sent += len(piece)
            if select.select([sock], [], [], 0)[0]:
                break
        sock.settimeout(10)
        try:
            while b"\r\n\r\n" not in answer or not answer.rstrip().endswith(b"}"):
                data = sock.recv(65536)
                if not data:
                    break
                answer += data
        except (TimeoutError, ConnectionResetError):
            pass
    assert answer.startswith(b"HTTP/1.1 413"), answer[:300]
    assert b"application/problem+json" in answer
    assert sent < 4 * UPLOAD_CAP, f"server read {sent} bytes before refusing"
    assert stack.client.get("/healthz").status_code == 200


def test_every_corpus_file_is_labelled_or_refused_with_a_problem(stack):
    """Each file of the c3d.org corpus: a 4xx problem at upload, or a job that either succeeds (the
    labelled C3D downloads) or fails with a reason (the download is a 409 problem). The file that makes
    ezc3d kill its process must not take the API with it: /readyz stays 200."""
    corpus = data_path("c3d-corpus")
    files = sorted(p for p in corpus.iterdir() if p.suffix.lower() == ".c3d")
    assert len(files) > 50
    outcomes: dict[str, str] = {}
    pending: dict[str, str] = {}
    for path in files:
        r = stack.upload(path)
        if r.status_code == 202:
            pending[path.name] = r.headers["Location"]
        else:
            body = _problem(r, r.status_code)
            assert 400 <= r.status_code < 500, body
            outcomes[path.name] = f"refused {r.status_code}"
    for name, location in pending.items():
        job = stack.wait(location, timeout=600)
        trial = job["links"]["trial"]
        r = stack.client.get(trial + "/labelled.c3d")
        rec = stack.store.jobs.get(job["id"])
        took = f"{(rec.finished - (rec.started or rec.created)).total_seconds():.1f}s"  # the worker's share
        if job["status"] == "succeeded":
            assert r.status_code == 200 and r.content[1] == 0x50, name
            outcomes[name] = f"labelled\t{took}"
        else:
            assert job["error"], job
            _problem(r, 409)
            outcomes[name] = f"failed\t{took}\t{job['error'][:200]}"
    (ARTIFACTS).mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "api_corpus_outcomes.txt").write_text(
        "\n".join(f"{k}\t{v}" for k, v in sorted(outcomes.items())) + "\n"
    )
    assert set(outcomes) == {p.name for p in files}
    assert sum(v.startswith("labelled") for v in outcomes.values()) > 10, outcomes
    r = stack.client.get("/readyz")
    assert r.status_code == 200, r.text


def test_schemathesis_finds_no_server_error(stack, tmp_path):
    exe = shutil.which("schemathesis") or shutil.which("st")
    if exe is None:
        msg = "schemathesis is not installed (pip install schemathesis)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    res = subprocess.run(
        [
            exe,
            "run",
            f"{stack.base}/openapi.json",
            "--checks",
            "not_a_server_error",
            "--phases",
            "examples,coverage,fuzzing",
            "--max-examples",
            "25",
            "--workers",
            "1",
            "--seed",
            "1",
            "--no-color",
            "--request-timeout",
            "60",
            "--generation-database",
            "none",
            "-H",
            f"Authorization: Bearer {stack.key}",
            "--report",
            "junit",
            "--report-junit-path",
            str(ARTIFACTS / "api_schemathesis.xml"),
        ],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=tmp_path,
    )
    tail = res.stdout[-6000:]
    assert res.returncode == 0, tail + "\nAPI log:\n" + stack.log("api")
    assert stack.client.get("/readyz").status_code == 200
