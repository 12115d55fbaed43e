"""The endpoints the web app runs on, over real HTTP on a real stack: the trial list, a trial's review
data, corrections (refused with problem+json when they do not fit), undo, verify with corrections, and
the corrected C3D as the ground truth retraining reads."""

from __future__ import annotations

import base64

import httpx
import numpy as np
import pytest

from tests.conftest import data_path
from tests.support.api_stack import unlabelled_capture

pytestmark = pytest.mark.services

PROBLEM = "application/problem+json"
TRIAL = ("gait-walknorm", "walkNorm_NP1005a05.c3d")


def _problem(r: httpx.Response, status: int, slug: str | None = None) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    if slug:
        assert body["type"].endswith(slug), body
    return body


@pytest.fixture(scope="module")
def trial(stack, tmp_path_factory) -> str:
    """A real capture uploaded in a named session and labelled by the worker: its trial id."""
    path = unlabelled_capture(data_path(*TRIAL), tmp_path_factory.mktemp("api") / "NP1005a05.c3d",
                              n_frames=150)
    with path.open("rb") as fh:
        r = stack.client.post("/v1/trials", files={"file": (path.name, fh)},
                              data={"motion": "gait", "session": "ward 3 <b>morning</b>"})
    assert r.status_code == 202, r.text
    job = stack.wait(r.headers["Location"])
    assert job["status"] == "succeeded", job
    return job["links"]["trial"].rsplit("/", 1)[-1]


def test_list_needs_a_key_and_shows_metadata_and_filters(stack, trial):
    _problem(httpx.get(stack.base + "/v1/trials"), 401)
    items = stack.client.get("/v1/trials").json()["trials"]
    item = next(t for t in items if t["id"] == trial)
    assert item["subject"] == "NP1005a"  # SUBJECTS:NAMES of the C3D
    assert item["session"] == "ward 3 bmorning/b"  # markup stripped
    assert item["status"] == "labelled" and item["n_frames"] == 150 and 0.9 < item["coverage"] <= 1
    assert not item["verified"] and item["uploaded_at"]
    ids = lambda **q: [t["id"] for t in stack.client.get("/v1/trials", params=q).json()["trials"]]  # noqa: E731
    assert trial in ids(subject="np1005") and trial not in ids(subject="NP1001a")
    assert trial in ids(q="ward 3") and trial in ids(status="unverified")
    assert trial not in ids(status="verified")
    _problem(stack.client.get("/v1/trials", params={"status": "nonsense"}), 422)


def test_review_holds_the_labelled_c3d_frames(stack, trial, tmp_path):
    from mocaplabel.io import read_c3d

    _problem(httpx.get(f"{stack.base}/v1/trials/{trial}/review"), 401)
    _problem(stack.client.get("/v1/trials/00000000-0000-0000-0000-000000000000/review"), 404)
    r = stack.client.get(f"/v1/trials/{trial}/review")
    assert r.status_code == 200, r.text
    rv = r.json()
    t, c, n = rv["n_frames"], rv["n_channels"], len(rv["markers"])
    pts = np.frombuffer(base64.b64decode(rv["points"]), dtype="<f4").reshape(t, c, 3)
    conf = np.frombuffer(base64.b64decode(rv["confidence"]), dtype="<f4").reshape(t, n)
    path = tmp_path / "labelled.c3d"
    path.write_bytes(stack.client.get(f"/v1/trials/{trial}/labelled.c3d").content)
    lab = read_c3d(path)
    for j, name in enumerate(rv["markers"]):
        np.testing.assert_allclose(pts[:, j], lab.channel(name), atol=0.01)
    assert np.isnan(conf[~np.isfinite(pts[:, :n]).all(axis=2)]).all()
    assert rv["subject"] == "NP1005a" and rv["rate"] == 150.0 and rv["vertical_axis"] == 2
    m = rv["markers"]
    assert [m.index("LKNE"), m.index("LANK")] in rv["segments"]  # the shank drawn as a stick


def test_corrections_undo_verify_and_ground_truth(stack, trial, tmp_path):
    from mocaplabel.io import read_c3d

    url = f"/v1/trials/{trial}/corrections"
    _problem(httpx.post(stack.base + url, json={"corrections": []}), 401)
    _problem(stack.client.get(f"/v1/trials/{trial}/corrected.c3d"), 409, "trial-not-corrected")
    bad = [
        {"op": "swap", "marker": "NOPE", "other": "RKNE", "frames": [0, 10]},
        {"op": "swap", "marker": "LKNE", "other": "RKNE", "frames": [0, 150]},
        {"op": "assign", "marker": "LKNE", "other": "*99", "frames": [0, 1]},
    ]
    for c in bad:
        body = _problem(stack.client.post(url, json={"corrections": [c]}), 422, "correction-invalid")
        assert "\n" not in body["detail"]
    rotate = {"op": "rotate", "marker": "LKNE", "frames": [0, 1]}
    _problem(stack.client.post(url, json={"corrections": [rotate]}), 422)
    swap = {"op": "swap", "marker": "LANK", "other": "RANK", "frames": [20, 59]}
    r = stack.client.post(url, json={"corrections": [swap], "base": 0})
    assert r.status_code == 200 and r.json() == {"corrections": 1, "verified": False}, r.text
    _problem(stack.client.post(url, json={"corrections": [swap], "base": 0}), 409, "corrections-changed")
    clear = {"op": "clear", "marker": "SACR", "frames": [0, 4]}
    assert stack.client.post(url, json={"corrections": [clear], "base": 1}).json()["corrections"] == 2
    assert stack.client.delete(url + "/last", params={"base": 2}).json()["corrections"] == 1
    rv = stack.client.get(f"/v1/trials/{trial}/review").json()
    assert rv["corrections"] == [swap]
    manual = np.frombuffer(base64.b64decode(rv["manual"]), dtype="u1").reshape(rv["n_frames"], -1)
    ia, ib = rv["markers"].index("LANK"), rv["markers"].index("RANK")
    assert manual[20:60, [ia, ib]].all() and manual.sum() == 80

    # verify with one more correction in the same request: the corrected C3D is the ground truth
    more = {"op": "swap", "marker": "LHEE", "other": "RHEE", "frames": [100, 109]}
    r = stack.client.post(f"/v1/trials/{trial}/verify", json={"corrections": [more], "base": 1})
    assert r.status_code == 200 and r.json()["verified"], r.text
    corrected = stack.client.get(f"/v1/trials/{trial}/corrected.c3d")
    assert corrected.status_code == 200
    assert stack.store.trials.ground_truth_bytes(trial) == corrected.content
    assert trial in [t.id for t in stack.store.trials.list_verified("gait")]
    (tmp_path / "c.c3d").write_bytes(corrected.content)
    (tmp_path / "l.c3d").write_bytes(stack.client.get(f"/v1/trials/{trial}/labelled.c3d").content)
    cor, lab = read_c3d(tmp_path / "c.c3d"), read_c3d(tmp_path / "l.c3d")
    for a, b, sl in (("LANK", "RANK", slice(20, 60)), ("LHEE", "RHEE", slice(100, 110))):
        np.testing.assert_allclose(cor.channel(a)[sl], lab.channel(b)[sl], atol=0.01, equal_nan=True)
        np.testing.assert_allclose(cor.channel(b)[sl], lab.channel(a)[sl], atol=0.01, equal_nan=True)
    np.testing.assert_allclose(cor.channel("LANK")[60:], lab.channel("LANK")[60:], atol=0.01, equal_nan=True)
    assert cor.meta["n_analog_channels"] == lab.meta["n_analog_channels"] > 0  # analogs kept
    _problem(stack.client.post(f"/v1/trials/{trial}/verify", content=b"{", headers={
        "content-type": "application/json"}), 422)
