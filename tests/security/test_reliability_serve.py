"""``mocaplabel serve`` as systemd and docker stop it: SIGTERM (or Ctrl-C's SIGINT) and every child is gone
within 10 s (API, labelling worker, training worker, beat, gRPC server, pool processes), even while a
training job runs; and labelling does not wait behind that training."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import ROOT, TRAIN_TRIALS, data_path
from tests.support.api_stack import free_port


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (children of children too), from /proc."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            parents.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def with_home(home: Path) -> list[int]:
    """Processes whose command line or environment names ``home``: what `serve` started, wherever they
    were re-parented to."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if str(home).encode() in (entry / "environ").read_bytes() and alive(int(entry.name)):
                    out.append(int(entry.name))
            except OSError:
                continue
    return out


class Serve:
    def __init__(self, tmp: Path) -> None:
        self.home = tmp / "home"
        self.port, self.rpc_port = free_port(), free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("MOCAPLABEL_")}
        env.update(MOCAPLABEL_HOME=str(self.home), MOCAPLABEL_SPOOL_DIR=str(tmp / "spool"),
                   MOCAPLABEL_DATA=str(data_path()), PYTHONPATH=str(ROOT))  # fmt: skip
        self.env = env
        self.log = tmp / "serve.log"
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from apps.cli import main; main()", "serve", "--port", str(self.port),
             "--rpc-port", str(self.rpc_port)],
            cwd=tmp, env=env, stdout=self.log.open("wb"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        self.base = f"http://127.0.0.1:{self.port}"

    def wait_ready(self, timeout: float = 120) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, self.text()
            text = self.text()
            try:
                up = httpx.get(self.base + "/healthz", timeout=1).status_code == 200
            except httpx.HTTPError:
                up = False
            if up and text.count(" ready.") >= 2:
                return
            time.sleep(0.3)
        raise AssertionError("serve did not get ready:\n" + self.text())

    def text(self) -> str:
        return self.log.read_text(errors="replace")[-5000:]

    def key(self, admin: bool = False) -> str:
        """An admin key (model changes) or a clinic key (uploads)."""
        from models_store.settings import Settings
        from models_store.store import open_store

        old = dict(os.environ)
        os.environ.update({k: v for k, v in self.env.items() if k.startswith("MOCAPLABEL_")})
        try:
            store = open_store(settings=Settings())
        finally:
            os.environ.clear()
            os.environ.update(old)
        if admin:
            return store.api_keys.create("lifecycle-admin", admin=True)[1]
        return store.api_keys.create("lifecycle", clinic="lifecycle")[1]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for pid in with_home(self.home):
            os.kill(pid, signal.SIGKILL)


def _stop_and_measure(srv: Serve, sig: int) -> tuple[float, set[int]]:
    children = descendants(srv.proc.pid)
    assert len(children) >= 5, children  # 2 workers + their pools + beat + gRPC
    t0 = time.monotonic()
    srv.proc.send_signal(sig)
    while time.monotonic() - t0 < 20 and ({p for p in children if alive(p)} or srv.proc.poll() is None):
        time.sleep(0.05)
    left = {p for p in children if alive(p)} | set(with_home(srv.home))
    return time.monotonic() - t0, {p: _cmdline(p) for p in left}


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return "?"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_serve_stops_every_child_within_10_s(tmp_path, sig):
    srv = Serve(tmp_path)
    try:
        srv.wait_ready()
        seconds, left = _stop_and_measure(srv, sig)
        assert not left, f"left running after {seconds:.1f} s: {left}\n{srv.text()}"
        assert seconds < 10, srv.text()
        assert srv.proc.returncode is not None
        print(f"\n{signal.Signals(sig).name}: serve and every child gone in {seconds:.1f} s")
    finally:
        srv.kill()


def test_labelling_does_not_wait_behind_training_and_sigterm_still_stops_within_10_s(tmp_path):
    srv = Serve(tmp_path)
    try:
        srv.wait_ready()
        auth = {"Authorization": f"Bearer {srv.key(admin=True)}"}  # training is an admin's
        clinic = {"Authorization": f"Bearer {srv.key()}"}  # uploads are a clinic's
        files = [f"gait-walknorm/{n}" for n in TRAIN_TRIALS]
        r = httpx.post(srv.base + "/v1/models/gait/train", headers=auth, timeout=30,
                       json={"params": {"files": files, "config": "default"}})  # fmt: skip
        assert r.status_code == 202, r.text
        train_job = r.headers["Location"]
        deadline = time.monotonic() + 60
        while httpx.get(srv.base + train_job, headers=auth).json()["status"] != "running":
            assert time.monotonic() < deadline, srv.text()
            time.sleep(0.2)
        sample = data_path("gait-walknorm", "walkNorm_NP1022a05.c3d")
        t0 = time.monotonic()
        with sample.open("rb") as fh:
            r = httpx.post(srv.base + "/v1/trials", headers=clinic, timeout=60,
                           files={"file": (sample.name, fh)}, data={"motion": "gait"})  # fmt: skip
        assert r.status_code == 202, r.text
        while (job := httpx.get(srv.base + r.headers["Location"], headers=clinic).json())["status"] not in (
            "succeeded", "failed"
        ):
            assert time.monotonic() - t0 < 120, srv.text()
            time.sleep(0.2)
        label_seconds = time.monotonic() - t0
        assert job["status"] == "succeeded", job
        assert httpx.get(srv.base + train_job, headers=auth).json()["status"] == "running"  # still training
        print(f"labelled in {label_seconds:.1f} s while a training ran")
        seconds, left = _stop_and_measure(srv, signal.SIGTERM)
        assert not left, f"left running after {seconds:.1f} s: {left}\n{srv.text()}"
        assert seconds < 10, srv.text()
        print(f"SIGTERM during a training: serve and every child gone in {seconds:.1f} s")
    finally:
        srv.kill()
