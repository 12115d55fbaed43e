"""The endpoints the web app runs on, over real HTTP on a real stack: the trial list, a trial's review
data, corrections (refused with problem+json when they do not fit), undo, verify with corrections, the
corrected C3D as the ground truth retraining reads, the TRC downloads as OpenSim reads them, and verify
with a corrected C3D of the clinic's own after corrections in the browser.

The tests run in file order on one trial: each takes up where the one before left it."""

from __future__ import annotations

import base64
from pathlib import Path

import ezc3d
import httpx
import numpy as np
import pytest

from tests.conftest import data_path
from tests.support.api_stack import unlabelled_capture
from tests.support.downloads import saved_as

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


# OpenSim reads every TRC as Y up; the writer turns a Z-up trial (walkNorm) into (x, z, -y)
Z_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])


def _opensim_points(path: Path) -> tuple[list[str], np.ndarray, object]:
    """(marker names, (T, n, 3) mm, table) as OpenSim's own TRC reader gives them."""
    opensim = pytest.importorskip("opensim")
    table = opensim.TimeSeriesTableVec3(str(path))
    names = list(table.getColumnLabels())
    pts = np.array([[[col[t][k] for k in range(3)] for t in range(table.getNumRows())]
                    for col in (table.getDependentColumn(n) for n in names)]).transpose(1, 0, 2)
    return names, pts, table


def _c3d_markers(path: Path, markers: list[str]) -> np.ndarray:
    """(T, n, 3) mm of the markers' channels, NaN where unlabelled, as mocaplabel reads the C3D."""
    from mocaplabel.io import read_c3d

    trial = read_c3d(path)
    return np.stack([trial.channel(m) for m in markers], axis=1)


def test_trc_downloads_open_in_opensim_and_carry_the_corrections(stack, trial, tmp_path):
    rv = stack.client.get(f"/v1/trials/{trial}/review").json()
    markers = rv["markers"]
    assert rv["corrections"] and rv["links"]["corrected_trc"] == f"/v1/trials/{trial}/corrected.trc"
    other = stack.clinic_client("clinic-other")
    for what in ("labelled.trc", "corrected.trc"):
        _problem(httpx.get(f"{stack.base}/v1/trials/{trial}/{what}"), 401)
        _problem(other.get(f"/v1/trials/{trial}/{what}"), 404)  # another clinic's trial does not exist
    trial_links = stack.client.get(f"/v1/trials/{trial}").json()["links"]
    assert trial_links["labelled_trc"].endswith("/labelled.trc")
    assert trial_links["corrected_trc"].endswith("/corrected.trc")

    files = {}
    for what in ("labelled", "corrected"):
        r = stack.client.get(f"/v1/trials/{trial}/{what}.trc")
        assert r.status_code == 200, r.text
        assert saved_as(r.headers["content-disposition"]) == f"NP1005a05.{what}.trc"  # the upload's name
        (tmp_path / f"{what}.trc").write_bytes(r.content)
        (tmp_path / f"{what}.c3d").write_bytes(stack.client.get(f"/v1/trials/{trial}/{what}.c3d").content)
        names, pts, table = _opensim_points(tmp_path / f"{what}.trc")
        assert names == markers and table.getNumRows() == rv["n_frames"] == 150
        assert table.getTableMetaDataAsString("Units") == "mm"
        assert float(table.getTableMetaDataAsString("DataRate")) == pytest.approx(150.0)
        # the TRC holds what the C3D of the same name holds, turned Y up
        expected = _c3d_markers(tmp_path / f"{what}.c3d", markers) @ Z_TO_Y_UP.T
        seen = np.isfinite(expected).all(axis=2)
        assert seen.mean() > 0.9
        np.testing.assert_allclose(pts[seen], expected[seen], atol=1e-3)
        assert np.isnan(pts[~seen]).all()
        files[what] = pts
    # the corrections (LANK/RANK over 20-59, LHEE/RHEE over 100-109) are in the corrected TRC only
    lab, cor = files["labelled"], files["corrected"]
    for a, b, sl in (("LANK", "RANK", slice(20, 60)), ("LHEE", "RHEE", slice(100, 110))):
        ia, ib = markers.index(a), markers.index(b)
        assert np.isfinite(lab[sl, ia]).any()
        np.testing.assert_allclose(cor[sl, ia], lab[sl, ib], atol=1e-3)
        np.testing.assert_allclose(cor[sl, ib], lab[sl, ia], atol=1e-3)
        assert not np.allclose(cor[sl, ia], lab[sl, ia], equal_nan=True)
    untouched = [j for j, m in enumerate(markers) if m not in ("LANK", "RANK", "LHEE", "RHEE")]
    np.testing.assert_allclose(cor[:, untouched], lab[:, untouched], atol=1e-3)

    # the corrected C3D carries each label's confidence as the labelled one does (MOCAPLABEL group,
    # residuals 1..101): a corrected sample is certain
    group = ezc3d.c3d(str(tmp_path / "corrected.c3d"))["parameters"]["MOCAPLABEL"]
    assert [s.strip() for s in group["MARKERS"]["value"]] == markers
    c = pytest.importorskip("c3d")  # py-c3d reads the residual word as the C3D specification has it
    with (tmp_path / "corrected.c3d").open("rb") as fh:
        frames = np.stack([p for _i, p, _a in c.Reader(fh).read_frames()])
    ia = markers.index("LANK")
    assert (frames[20:60, ia, 3] == 1).all()  # confidence 1
    residual = frames[:, : len(markers), 3]
    assert (residual[np.isfinite(cor).all(axis=2)] >= 1).all()  # never 0 (read as interpolated)


def _clinic_file(stack, trial: str, src: Path, out: Path, markers: list[str], swap: tuple[str, str, slice],
                 n_frames: int | None = None, drop: str | None = None, empty_channels: int = 0) -> Path:
    """The clinic's corrected C3D as a desktop tool leaves it: ``src``'s channels with one more swap (or
    cut to ``n_frames``, or without the marker ``drop``), written over the uploaded input; with
    ``empty_channels`` more unlabelled channels that hold no point (a tool's leftover trajectories)."""
    from mocaplabel.io import read_c3d, write_labelled_c3d

    got = read_c3d(src)
    pts = _c3d_markers(src, markers)
    a, b, sl = swap
    ia, ib = markers.index(a), markers.index(b)
    pts[sl, [ia, ib]] = pts[sl, [ib, ia]]
    extras = [got.channel(n) for n in got.labels if n.startswith("*")]
    extra = np.stack(extras, axis=1) if extras else np.zeros((pts.shape[0], 0, 3))
    extra = np.concatenate([extra, np.full((pts.shape[0], empty_channels, 3), np.nan)], axis=1)
    names = list(markers)
    if drop:
        keep = [j for j, m in enumerate(markers) if m != drop]
        pts, names = pts[:, keep], [markers[j] for j in keep]
    source = out.with_name("input.c3d")
    source.write_bytes(stack.store.trials.input_bytes(trial))
    if n_frames is not None:
        pts, extra, source = pts[:n_frames], extra[:n_frames], None
    return write_labelled_c3d(out, marker_names=names, labelled=pts, extra=extra, rate=got.rate,
                              source=source, vertical_axis=2)


def test_verify_with_a_corrected_c3d_after_browser_corrections(stack, trial, tmp_path):
    rv = stack.client.get(f"/v1/trials/{trial}/review").json()
    markers, before = rv["markers"], rv["corrections"]
    assert len(before) == 2 and rv["trial"]["verified"]  # as the tests above left it
    corrected = tmp_path / "corrected.c3d"
    corrected.write_bytes(stack.client.get(f"/v1/trials/{trial}/corrected.c3d").content)
    knees = ("LKNE", "RKNE", slice(60, 80))
    url = f"/v1/trials/{trial}/verify"

    def send(path: Path, client=stack.client) -> httpx.Response:
        with path.open("rb") as fh:
            return client.post(url, files={"file": (path.name, fh)})

    # not this trial's file: refused, and nothing changes
    short = _clinic_file(stack, trial, corrected, tmp_path / "short.c3d", markers, knees, n_frames=100)
    assert "100 frames" in _problem(send(short), 422, "corrected-c3d-mismatch")["detail"]
    partial = _clinic_file(stack, trial, corrected, tmp_path / "partial.c3d", markers, knees, drop="SACR")
    assert "SACR" in _problem(send(partial), 422, "corrected-c3d-mismatch")["detail"]
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(corrected.read_bytes()[:1024] + b"\0" * 64)  # a C3D's header, then nothing
    _problem(send(bad), 422, "corrected-c3d-invalid")
    assert stack.client.get(f"/v1/trials/{trial}/corrected.c3d").content == corrected.read_bytes()
    mine = _clinic_file(stack, trial, corrected, tmp_path / "NP1005a05 nexus.c3d", markers, knees,
                        empty_channels=900)
    assert mine.stat().st_size > 2 * 1024 * 1024  # larger than any JSON body may be: a C3D is an upload
    _problem(send(mine, stack.clinic_client("clinic-other")), 404)

    r = send(mine)
    assert r.status_code == 200 and r.json()["verified"], r.text
    # the verified trial is the clinic's file: what corrected.c3d gives and retraining reads
    sent = mine.read_bytes()
    assert stack.client.get(f"/v1/trials/{trial}/corrected.c3d").content == sent
    assert stack.store.trials.ground_truth_bytes(trial) == sent
    assert trial in [t.id for t in stack.store.trials.list_verified("gait")]

    # the review shows that file, and the history: the browser's corrections, then the file
    rv = stack.client.get(f"/v1/trials/{trial}/review").json()
    assert rv["corrections"] == before
    (entry,) = rv["corrected_files"]
    assert entry["file"] == mine.name and entry["after"] == 2 and len(entry["sha256"]) == 64
    t, ch, n = rv["n_frames"], rv["n_channels"], len(markers)
    pts = np.frombuffer(base64.b64decode(rv["points"]), dtype="<f4").reshape(t, ch, 3)
    np.testing.assert_allclose(pts[:, :n], _c3d_markers(mine, markers), atol=0.01)
    assert ch >= n + 900
    manual = np.frombuffer(base64.b64decode(rv["manual"]), dtype="u1").reshape(t, n).astype(bool)
    ik, ir = markers.index("LKNE"), markers.index("RKNE")
    assert manual[60:80, [ik, ir]].mean() > 0.9 and manual[20:60, markers.index("LANK")].mean() > 0.9
    assert not manual[:20].any()
    # ... and so does the corrected TRC
    trc = tmp_path / "corrected.trc"
    trc.write_bytes(stack.client.get(f"/v1/trials/{trial}/corrected.trc").content)
    _names, got, _table = _opensim_points(trc)
    np.testing.assert_allclose(got[60:80, ik], (_c3d_markers(corrected, markers) @ Z_TO_Y_UP.T)[60:80, ir],
                               atol=1e-3, equal_nan=True)

    # replaying browser corrections over the file would drop what it changed: refused, one clear line
    swap = {"op": "swap", "marker": "LTOE", "other": "RTOE", "frames": [0, 9]}
    for resp in (stack.client.post(f"/v1/trials/{trial}/corrections", json={"corrections": [swap]}),
                 stack.client.delete(f"/v1/trials/{trial}/corrections/last")):
        assert mine.name in _problem(resp, 409, "trial-corrected-by-file")["detail"]
    # the JSON form of verify keeps the JSON cap
    huge = b'{"corrections": [], "pad": "' + b"x" * (2 * 1024 * 1024) + b'"}'
    _problem(stack.client.post(url, content=huge, headers={"content-type": "application/json"}), 413)
    # "Mark verified" again (the web app's verify) keeps the file
    r = stack.client.post(url, json={"corrections": [], "base": 2})
    assert r.status_code == 200 and r.json()["verified"], r.text
    assert stack.store.trials.ground_truth_bytes(trial) == sent
    # the audit log says which file made the trial ground truth, and after how many corrections
    log = stack.admin.get("/v1/audit", params={"action": "trial.verify", "target": trial}).json()
    detail = next(e["detail"] for e in log if (e.get("detail") or {}).get("file"))
    assert detail["file"] == mine.name and detail["corrections_before"] == 2
    assert detail["sha256"] == entry["sha256"]
