"""Uploads as a failing machine and a hostile client see them, against real API and worker processes on the
machine's PostgreSQL and Redis: kill -9 of the API mid-uploads (no spool file left after its restart, no
duplicate trial when clients retry with an Idempotency-Key), hostile file names, slow and half-sent
uploads (408, partial file removed), a full or read-only upload folder (507/503 problem, /readyz says so).
"""

from __future__ import annotations

import concurrent.futures as cf
import socket
import subprocess
import time
import uuid
from pathlib import Path

import httpx
import pytest

from tests.conftest import data_path
from tests.support.api_stack import ApiStack, unlabelled_capture
from tests.support.store_schema import postgres_available
from tests.support.worker_process import redis_available

pytestmark = pytest.mark.services
PROBLEM = "application/problem+json"
UPLOAD_TIMEOUT = 4.0


def multipart(filename: bytes, data: bytes, motion: str = "gait", **fields: str) -> tuple[bytes, str]:
    """A multipart/form-data body with raw bytes as the file name (what a hostile client can send), and
    ``fields`` as further form fields (upload options)."""
    b = uuid.uuid4().hex
    body = (
        f"--{b}\r\nContent-Disposition: form-data; name=\"motion\"\r\n\r\n{motion}\r\n".encode()
        + b"".join(f"--{b}\r\nContent-Disposition: form-data; name=\"{k}\"\r\n\r\n{v}\r\n".encode()
                   for k, v in fields.items())
        + f"--{b}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"".encode()
        + filename
        + b"\"\r\nContent-Type: application/octet-stream\r\n\r\n"
        + data
        + f"\r\n--{b}--\r\n".encode()
    )
    return body, f"multipart/form-data; boundary={b}"


def spool_files(spool: Path) -> list[Path]:
    """Every file under the spool folder but the lock files of live API processes."""
    return [p for p in spool.rglob("*") if p.is_file() and p.name != ".lock"]


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> bytes:
    """A real walkNorm trial as a capture system writes it before labelling (150 frames)."""
    path = tmp_path_factory.mktemp("capture") / "capture.c3d"
    src = data_path("gait-walknorm", "walkNorm_NP1022a05.c3d")
    return unlabelled_capture(src, path, n_frames=150).read_bytes()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    env = {"MOCAPLABEL_UPLOAD_TIMEOUT": str(UPLOAD_TIMEOUT)}
    with ApiStack(tmp_path_factory.mktemp("stack"), extra_env=env) as s:
        yield s


def _post(stack: ApiStack, body: bytes, ctype: str, key: str | None = None, chunk_pause: float = 0.0):
    headers = {"Authorization": f"Bearer {stack.key}", "Content-Type": ctype}
    if key:
        headers["Idempotency-Key"] = key

    def chunks():
        for i in range(0, len(body), 64 * 1024):
            yield body[i : i + 64 * 1024]
            time.sleep(chunk_pause)

    content = chunks() if chunk_pause else body
    return httpx.post(stack.base + "/v1/trials", content=content, headers=headers, timeout=60)


def test_hostile_file_names_are_stored_safely(stack, capture):
    names = {
        b"walk\x00ing.c3d": "walking.c3d",
        b"a\x01\x1b[31mred\x7f\t\x85.c3d": "a[31mred\ufffd.c3d",
        b"..\\..\\windows\\evil.c3d": "evil.c3d",
        b"../../etc/passwd": "passwd.c3d",
        "trial\u202egpj.c3d".encode(): "trialgpj.c3d",
        b"\xff\xfe\xc3(caf\xe9.c3d": "\ufffd\ufffd\ufffd(caf\ufffd.c3d",
        b"x" * 1000 + b".c3d": "x" * 196 + ".c3d",
        "Müller_Gang_été.c3d".encode(): "Müller_Gang_été.c3d",
    }
    for raw, stored in names.items():
        body, ctype = multipart(raw, capture)
        r = _post(stack, body, ctype)
        assert r.status_code == 202, (raw[:40], r.status_code, r.text[:300])
        trial = stack.client.get(r.json()["links"]["trial"]).json()
        assert trial["original_name"] == stored, raw[:40]
        job = stack.wait(r.headers["Location"])
        assert job["status"] == "succeeded", job
        report = stack.client.get(job["links"]["report_html"], headers={"Accept": "text/html"})
        assert report.status_code == 200 and "\x00" not in report.text and "\u202e" not in report.text
    # a name beyond the multipart parser's header limit is a client error with a problem document
    body, ctype = multipart(b"x" * 20000 + b".c3d", capture)
    r = _post(stack, body, ctype)
    assert r.status_code == 422 and r.headers["content-type"] == PROBLEM


def _raw_request(stack: ApiStack, body: bytes, ctype: str) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", stack.port), timeout=30)
    head = (
        f"POST /v1/trials HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {stack.key}\r\n"
        f"Content-Type: {ctype}\r\nContent-Length: {len(body)}\r\n\r\n"
    )
    sock.sendall(head.encode())
    return sock


def _answer(sock: socket.socket) -> tuple[int, str]:
    data = b""
    while True:
        try:
            part = sock.recv(65536)
        except (ConnectionResetError, TimeoutError):
            break
        if not part:
            break
        data += part
        if b"\r\n\r\n" in data and b'"status"' in data:
            break
    head, _, rest = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), head.decode(errors="replace") + rest.decode(errors="replace")


@pytest.mark.parametrize("how", ["stalled", "drip"])
def test_slow_or_half_sent_uploads_get_408_and_leave_no_partial_file(stack, capture, how):
    body, ctype = multipart(b"slow.c3d", capture)
    sock = _raw_request(stack, body, ctype)
    t0 = time.monotonic()
    sock.sendall(body[: len(body) // 3])  # the header block and a third of the file: a .part exists now
    time.sleep(1.0)
    assert any(p.suffix == ".part" for p in spool_files(stack.tmp / "spool"))
    if how == "drip":  # keeps sending, too slowly to ever finish in time
        sock.settimeout(0.3)
        for i in range(len(body) // 3, len(body), 64):
            try:
                sock.sendall(body[i : i + 64])
                if sock.recv(1, socket.MSG_PEEK):
                    break
            except TimeoutError:
                continue
            except OSError:
                break
            if time.monotonic() - t0 > 4 * UPLOAD_TIMEOUT:
                break
        sock.settimeout(30)
    status, text = _answer(sock)
    sock.close()
    took = time.monotonic() - t0
    assert status == 408, text
    assert PROBLEM in text and "upload-timeout" in text
    assert took < UPLOAD_TIMEOUT + 6, took
    time.sleep(0.3)
    assert spool_files(stack.tmp / "spool") == []
    assert stack.client.get("/healthz").status_code == 200  # and the server still answers


def test_idempotency_key_returns_the_first_answer_and_refuses_reuse(stack, capture):
    body, ctype = multipart(b"same.c3d", capture)
    key = uuid.uuid4().hex
    first, again = _post(stack, body, ctype, key), _post(stack, body, ctype, key)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["Idempotent-Replayed"] == "true" and "Idempotent-Replayed" not in first.headers
    other, octype = multipart(b"same.c3d", capture + b"\0")
    reused = _post(stack, other, octype, key)
    assert reused.status_code == 422 and reused.headers["content-type"] == PROBLEM
    assert reused.json()["type"].endswith("idempotency-key-reused")
    bad = _post(stack, body, ctype, "a key with spaces")
    assert bad.status_code == 422 and bad.headers["content-type"] == PROBLEM


def test_idempotency_key_reused_with_other_options_is_refused(stack, capture):
    """The same file with other options under a used key is a different request: 422 (the IETF httpapi
    Idempotency-Key draft), nothing stored; the same request again still gets the first job."""
    import sqlalchemy as sa

    from models_store.schema import trials

    key = uuid.uuid4().hex
    body, ctype = multipart(b"options.c3d", capture, temporal="true")
    first = _post(stack, body, ctype, key)
    assert first.status_code == 202, first.text
    for fields in ({}, {"temporal": "false"}, {"temporal": "true", "marker_model": "plug-in-gait-39"},
                   {"temporal": "true", "model_version": "1"}, {"temporal": "true", "adapt_subject": "false"},
                   {"temporal": "true", "session": "another session"}):
        other, octype = multipart(b"options.c3d", capture, **fields)
        reused = _post(stack, other, octype, key)
        assert reused.status_code == 422 and reused.headers["content-type"] == PROBLEM, (fields, reused.text)
        problem = reused.json()
        assert problem["type"].endswith("idempotency-key-reused"), problem
        assert "different request" in problem["detail"] and problem["status"] == 422
    again = _post(stack, *multipart(b"options.c3d", capture, temporal="true"), key)  # a fresh boundary
    assert again.status_code == 202 and again.json()["id"] == first.json()["id"]
    assert again.headers["Idempotent-Replayed"] == "true"
    with stack.store.engine.connect() as conn:
        n = conn.execute(sa.select(sa.func.count()).select_from(trials)
                         .where(trials.c.original_name == "options.c3d")).scalar()
    assert n == 1
    # a new key with those other options is a new upload
    fresh = _post(stack, *multipart(b"options.c3d", capture), uuid.uuid4().hex)
    assert fresh.status_code == 202 and fresh.json()["id"] != first.json()["id"]


def test_kill_9_of_the_api_during_uploads(stack, capture):
    """30 clients upload with keys; the API is killed mid-way; each client retries what got no answer."""
    import sqlalchemy as sa

    from models_store.schema import trials

    spool = stack.tmp / "spool"
    body, ctype = multipart(b"crash.c3d", capture)
    keys = [f"crash-{uuid.uuid4().hex}" for _ in range(30)]
    answered: dict[str, str] = {}

    def send(key: str):
        try:
            r = _post(stack, body, ctype, key, chunk_pause=0.05)
        except httpx.HTTPError:
            return key, None
        return key, r

    with cf.ThreadPoolExecutor(6) as pool:
        futures = [pool.submit(send, k) for k in keys]
        deadline = time.monotonic() + 120
        while sum(f.done() for f in futures) < 8 and time.monotonic() < deadline:
            time.sleep(0.05)
        stack.kill_api()
        results = [f.result() for f in futures]
    for key, r in results:
        if r is not None and r.status_code == 202:
            answered[key] = r.json()["id"]
    n_answered = len(answered)
    left_by_crash = spool_files(spool)
    with stack.store.engine.connect() as conn:
        stored_at_crash = conn.execute(
            sa.select(sa.func.count()).select_from(trials).where(trials.c.original_name == "crash.c3d")
        ).scalar()
    stack.start_api()
    assert spool_files(spool) == [], "the restarted API did not remove the dead one's spool files"
    replayed = 0
    for key in keys:
        if key in answered:
            continue
        r = _post(stack, body, ctype, key)
        assert r.status_code == 202, r.text
        replayed += r.headers.get("Idempotent-Replayed") == "true"
        answered[key] = r.json()["id"]
    # a retry of an answered upload gives the same job, too
    for key in keys[:3]:
        assert _post(stack, body, ctype, key).json()["id"] == answered[key]
    job_ids = set(answered.values())
    with stack.store.engine.connect() as conn:
        rows = conn.execute(sa.select(trials.c.job_id).where(trials.c.original_name == "crash.c3d"))
        stored = {r.job_id for r in rows}
    assert stored == job_ids and len(job_ids) == 30  # one trial per key, and every trial has its client
    print(
        f"\nkill -9 during 30 uploads: {len(left_by_crash)} spool files left by the crash, 0 after restart; "
        f"{n_answered} answered before the crash; {stored_at_crash} trials stored at the crash; "
        f"{replayed} retries answered with a trial stored before the crash; 30 trials in the end"
    )


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs as the upload folder (root and mount needed)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    mount = ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)]
    if subprocess.run(mount, capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_full_or_read_only_upload_folder_is_a_5xx_problem_and_not_ready(tmp_path, small_disk):
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    big = data_path("gait-walknorm", "walkNorm_NP1001a16.c3d").read_bytes()  # 3.7 MB > 2 MiB
    assert len(big) > 2 * 2**20
    env = {"MOCAPLABEL_SPOOL_DIR": str(small_disk), "MOCAPLABEL_MAX_UPLOAD_BYTES": str(1024 * 1024 * 8)}
    (tmp_path / "s").mkdir()
    with ApiStack(tmp_path / "s", extra_env=env) as stack:
        ready = stack.client.get("/readyz")
        assert ready.status_code == 503 and ready.json()["checks"]["storage"].startswith("error: ")
        assert str(small_disk) not in ready.text
        body, ctype = multipart(b"big.c3d", big)
        r = _post(stack, body, ctype)
        assert r.status_code == 507, r.text
        assert r.headers["content-type"] == PROBLEM and r.json()["type"].endswith("insufficient-storage")
        assert str(small_disk) not in r.text and "Errno" not in r.text
        assert spool_files(small_disk) == []
        subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
        small, sctype = multipart(b"small.c3d", big[: 200 * 1024])
        r = _post(stack, small, sctype)
        assert r.status_code == 503 and r.json()["type"].endswith("storage-unavailable"), r.text
        ready = stack.client.get("/readyz").json()
        assert "not writable" in ready["checks"]["storage"]
