"""REST API pieces that need no service: error shapes, upload sniffing, the C3D header check, the report.

The app here runs in-process on an embedded SQLite store (no worker, no broker): only what is refused
before anything is queued is checked. Everything that queues work is in test_api_e2e.py over real HTTP.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.api import create_app
from services.api.config import ApiSettings
from services.api.report import build_report, render_html, render_plots
from services.api.uploads import c3d_header_counts, sniff_kind, trc_header_counts

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def client(tmp_path_factory, monkeypatch_module):
    home = tmp_path_factory.mktemp("home")
    monkeypatch_module.setenv("MOCAPLABEL_HOME", str(home))
    monkeypatch_module.setenv("MOCAPLABEL_INSTALL_DEFAULT_MODEL", "false")
    settings = ApiSettings(
        spool_dir=home / "spool", max_upload_bytes=4096, max_json_bytes=2048, max_frames_per_trial=1000
    )
    app = create_app(settings)
    with TestClient(app, raise_server_exceptions=False) as c:
        _rec, key = app.state.backend.store.api_keys.create("unit", clinic="clinic-unit")
        c.headers["Authorization"] = f"Bearer {key}"
        yield c


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def _is_problem(r, status: int) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["status"] == status and body["title"] and "type" in body
    return body


def c3d_head(points: int, first: int, last: int, processor: int = 84) -> bytes:
    head = bytearray(1024)
    head[0], head[1] = 2, 0x50
    order = ">" if processor == 86 else "<"
    struct.pack_into(order + "HHHH", head, 2, points, 0, first, last)
    head[512 + 3] = processor
    return bytes(head)


def test_sniff_kind():
    assert sniff_kind(c3d_head(10, 1, 100)) == "c3d"
    assert sniff_kind(b"PathFileType\t4\t(X/Y/Z)\tx.trc\n") == "trc"
    assert sniff_kind(b"\xef\xbb\xbfPathFileType\t4") == "trc"
    assert sniff_kind(b"PK\x03\x04 zip") is None
    assert sniff_kind(b"") is None


def test_c3d_header_counts_both_byte_orders():
    assert c3d_header_counts(c3d_head(39, 1, 300)) == (39, 300)
    assert c3d_header_counts(c3d_head(39, 1, 300, processor=86)) == (39, 300)
    assert c3d_header_counts(b"\x02\x50") is None


def test_trc_header_counts():
    head = (
        b"PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n"
        b"100.0\t100.0\t240\t51\tmm\nFrame#\tTime\n"
    )
    assert trc_header_counts(head) == (51, 240)
    assert trc_header_counts(b"PathFileType\t4\n") is None


def test_framework_errors_are_problems(client):
    body = _is_problem(client.get("/no/such/path"), 404)
    assert "/no/such/path" in body["detail"]
    _is_problem(client.delete("/healthz"), 405)
    body = _is_problem(client.get("/v1/jobs/not-a-uuid"), 422)
    assert body["errors"][0]["loc"] == ["path", "job_id"]
    _is_problem(client.get("/v1/jobs/00000000-0000-0000-0000-000000000000"), 404)
    _is_problem(client.get("/v1/trials/00000000-0000-0000-0000-000000000000/report"), 404)


def test_write_endpoints_need_a_key(client):
    for path, kwargs in [
        ("/v1/trials", {"files": {"file": ("a.c3d", c3d_head(1, 1, 2))}}),
        ("/v1/label", {"json": {"frames": [{"points": []}]}}),
        ("/v1/models/gait/train", {}),
        ("/v1/models/gait/rollback", {}),
    ]:
        r = client.post(path, headers={"Authorization": ""}, **kwargs)
        assert _is_problem(r, 401)["type"].endswith("api-key-required")
        assert r.headers["www-authenticate"].startswith("Bearer")
        r = client.post(path, headers={"Authorization": "Bearer mcl_wrong"}, **kwargs)
        assert _is_problem(r, 401)["type"].endswith("api-key-invalid")


def test_every_write_operation_needs_a_key(client):
    """Every POST in the published OpenAPI answers 401 without a key, before looking at the body."""
    spec = client.get("/openapi.json").json()
    posts = [path for path, ops in spec["paths"].items() if "post" in ops]
    assert len(posts) == 10  # + POST /v1/trials/{trial_id}/corrections (web app), …/calibrate (issue 16)
    for path in posts:
        url = path.replace("{trial_id}", "00000000-0000-0000-0000-000000000000").replace("{motion}", "gait")
        r = client.post(url, headers={"Authorization": ""}, json={})
        assert _is_problem(r, 401)["type"].endswith("api-key-required"), path
        assert "security" in spec["paths"][path]["post"], path


def test_upload_refusals(client):
    body = _is_problem(
        client.post(
            "/v1/trials", files={"file": ("x.c3d", b"not a trial at all" * 10)}, data={"motion": "gait"}
        ),
        415,
    )
    assert "C3D" in body["detail"]
    _is_problem(client.post("/v1/trials", data={"motion": "gait"}), 415)  # not multipart
    body = _is_problem(client.post("/v1/trials", files={"other": ("x", b"1")}, data={"motion": "gait"}), 422)
    assert "'file'" in body["detail"]
    body = _is_problem(client.post("/v1/trials", files={"file": ("x.c3d", c3d_head(3, 1, 10))}), 422)
    assert "'motion'" in body["detail"]
    body = _is_problem(
        client.post(
            "/v1/trials", files={"file": ("x.c3d", c3d_head(3, 1, 10))}, data={"motion": "Bad Motion!"}
        ),
        422,
    )
    # over the 4096-byte cap of this app: refused while streaming
    body = _is_problem(
        client.post("/v1/trials", files={"file": ("x.c3d", c3d_head(3, 1, 10) * 8)}, data={"motion": "gait"}),
        413,
    )
    body = _is_problem(
        client.post("/v1/trials", files={"file": ("x.c3d", c3d_head(9999, 1, 10))}, data={"motion": "gait"}),
        422,
    )
    assert "points" in body["detail"]
    body = _is_problem(
        client.post("/v1/trials", files={"file": ("x.c3d", c3d_head(9, 1, 5000))}, data={"motion": "gait"}),
        422,
    )
    assert body["type"].endswith("too-many-frames") and "5000" in body["detail"]
    body = _is_problem(
        client.post(
            "/v1/trials", files={"file": ("x.c3d", c3d_head(3, 1, 10, processor=86))}, data={"motion": "gait"}
        ),
        415,
    )
    assert "MIPS" in body["detail"]


def test_unknown_motion_is_404(client):
    body = _is_problem(
        client.post("/v1/trials", files={"file": ("x.c3d", c3d_head(3, 1, 10))}, data={"motion": "juggling"}),
        404,
    )
    assert "juggling" in body["detail"]
    _is_problem(client.get("/v1/models/juggling/versions"), 404)
    _is_problem(
        client.post("/v1/label", json={"motion": "juggling", "frames": [{"points": [[0, 0, 0]]}]}), 404
    )


def test_json_body_cap(client):
    frames = [{"points": [[1.0, 2.0, 3.0]] * 50}] * 4
    _is_problem(client.post("/v1/label", json={"frames": frames}), 413)


def test_openapi_lists_every_endpoint(client):
    paths = set(client.get("/openapi.json").json()["paths"])
    assert {
        "/v1/trials",
        "/v1/jobs/{job_id}",
        "/v1/trials/{trial_id}/labelled.c3d",
        "/v1/trials/{trial_id}/report",
        "/v1/label",
        "/v1/label/2d",
        "/v1/trials/{trial_id}/verify",
        "/v1/models",
        "/v1/models/{motion}/versions",
        "/v1/models/{motion}/train",
        "/v1/models/{motion}/mine",
        "/v1/models/{motion}/calibrate",
        "/v1/models/{motion}/promote",
        "/v1/models/{motion}/rollback",
        "/healthz",
        "/readyz",
    } <= paths


def test_report_numbers():
    assignment = np.array([[0, 1], [1, -1], [-1, -1], [2, 0]])
    confidence = np.array([[0.9, 0.8], [0.7, 0.0], [0.0, 0.0], [0.4, 1.0]])
    rep = build_report(["LASI", "RASI"], assignment, confidence, rate=100.0, trial_id="t")
    a, b = rep["markers"]
    assert a["coverage"] == 0.75 and b["coverage"] == 0.5
    assert a["gaps"] == 1 and a["longest_gap_frames"] == 1
    assert b["gaps"] == 1 and b["longest_gap_frames"] == 2
    assert a["low_confidence_frames"] == 1
    assert a["mean_confidence"] == pytest.approx((0.9 + 0.7 + 0.4) / 3)
    assert rep["overall"]["frames_fully_labelled"] == 2
    assert rep["timeline"]["coverage"] == [1.0, 0.5, 0.0, 1.0]
    plots = render_plots(["LASI", "RASI"], assignment, confidence, 100.0)
    page = render_html(rep, plots, {"labelled C3D": "/x.c3d"})
    assert page.count("<svg") == 2 and 'id="coverage-plot"' in page and "LASI" in page


def test_apikeys_cli_prints_a_key_once_and_stores_only_its_hash(tmp_path):
    from click.testing import CliRunner

    from apps.cli import main
    from models_store.store import open_store

    url = f"sqlite:///{tmp_path / 'keys.db'}"
    runner = CliRunner()
    res = runner.invoke(main, ["apikeys", "create", "front-desk", "--store", url])
    assert res.exit_code == 2 and "--clinic CLINIC, or --admin" in res.output  # no rights by default
    res = runner.invoke(main, ["apikeys", "create", "clinic-a", "--clinic", "clinic-a", "--store", url])
    assert res.exit_code == 0, res.output
    key = res.output.strip()
    assert key.startswith("mcl_") and len(key) > 40
    listed = runner.invoke(main, ["apikeys", "list", "--store", url]).output
    assert "clinic-a" in listed and key not in listed
    store = open_store(url, install_default=False)
    assert store.api_keys.verify(key).name == "clinic-a"
    assert store.api_keys.verify(key).clinic == "clinic-a" and "clinic:clinic-a" in listed
    import sqlalchemy as sa

    with store.engine.connect() as conn:
        stored = conn.execute(sa.text("SELECT key_sha256 FROM api_keys")).scalar()
    assert stored != key and len(stored) == 64
    assert runner.invoke(main, ["apikeys", "revoke", "1", "--store", url]).exit_code == 0
    assert store.api_keys.verify(key) is None


def test_every_not_found_is_one_404_problem(client):
    """Unknown job, trial and motion all come from the one not-found family, mapped once to 404."""
    missing = "00000000-0000-0000-0000-000000000000"
    for path, needle in (
        (f"/v1/jobs/{missing}", f"no job {missing}"),
        (f"/v1/trials/{missing}", f"no trial {missing}"),
        (f"/v1/trials/{missing}/labelled.c3d", f"no trial {missing}"),
        ("/v1/models/juggling/versions", "'juggling'"),
    ):
        body = _is_problem(client.get(path), 404)
        assert body["type"] == "urn:mocaplabel:problem:not-found", (path, body)
        assert needle in body["detail"], (path, body)
