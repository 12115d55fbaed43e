"""``mocaplabel serve`` claims its home and its ports: a second serve on either is refused with one line
and exit code 2, before it starts a worker or touches the store. The demo without --exit-after-demo
prints its report URL and keeps serving it until asked to stop."""

from __future__ import annotations

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

from tests.conftest import ROOT
from tests.support.api_stack import free_port


def _env(home: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOCAPLABEL_")}
    env.update(MOCAPLABEL_HOME=str(home), PYTHONPATH=str(ROOT))
    return env


def _serve(*args: str) -> list[str]:
    return [sys.executable, "-c", "from apps.cli import main; main()", "serve", *args]


def _refused(home: Path, cwd: Path, *args: str) -> str:
    res = subprocess.run(_serve(*args), cwd=cwd, env=_env(home), capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and not res.stdout.strip(), res.stdout + res.stderr  # nothing was started
    return lines[0]


def test_demo_keeps_serving_its_report_and_a_second_serve_is_refused(tmp_path: Path) -> None:
    home = tmp_path / "home"
    port = free_port()
    proc = subprocess.Popen(_serve("--port", str(port), "--rpc-port", "0", "--demo"), cwd=tmp_path,
                            env=_env(home), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    try:
        seen: list[str] = []
        url = None
        deadline = time.monotonic() + 300
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                seen.append(lines.get(timeout=1))
            except queue.Empty:
                continue
            m = re.search(rf"demo: report: (http://127\.0\.0\.1:{port}/v1/trials/[0-9a-f-]{{36}}/report\.html)",
                          seen[-1])
            url = m.group(1) if m else None
        assert url, "".join(seen)[-4000:]
        time.sleep(1.0)
        assert proc.poll() is None  # still serving after the demo
        assert httpx.get(url, timeout=30).status_code == 401  # a patient's report: never without a key
        key = re.search(r"sign in with the demo key (\S+)\)", "".join(seen)).group(1)
        page = httpx.get(url, timeout=30, headers={"Authorization": f"Bearer {key}"})
        assert page.status_code == 200 and "coverage" in page.text.lower()
        assert (home / "demo" / "gait-sample.labelled.c3d").is_file()

        # the same home, another port: refused, naming the home and the holder
        line = _refused(home, tmp_path, "--port", str(free_port()), "--rpc-port", "0", "--workers", "0")
        assert f"pid {proc.pid}" in line and str(home) in line and "MOCAPLABEL_HOME" in line
        # another home, the same REST port: refused, naming the port and the option
        line = _refused(tmp_path / "other", tmp_path, "--port", str(port), "--rpc-port", "0")
        assert f"port {port}" in line and "REST API" in line and "--port" in line
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
    assert not (tmp_path / "other" / "store.db").exists()  # refused before the store was opened


def test_a_taken_grpc_port_is_refused_before_anything_starts(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        rpc = taken.getsockname()[1]
        line = _refused(tmp_path / "home", tmp_path, "--port", str(free_port()), "--rpc-port", str(rpc))
    assert line.startswith("mocaplabel: error: ") and f"port {rpc}" in line and "gRPC" in line
    assert "--rpc-port" in line


def _start_bare(home: Path, cwd: Path) -> subprocess.Popen:
    """A serve with no worker and no gRPC, once its REST API answers."""
    port = free_port()
    proc = subprocess.Popen(_serve("--port", str(port), "--rpc-port", "0", "--workers", "0"), cwd=cwd,
                            env=_env(home), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise AssertionError(f"serve did not answer on port {port} (exit {proc.poll()})")


def test_the_home_is_free_again_once_serve_has_stopped(tmp_path: Path) -> None:
    """The claim is an flock: a serve that was killed (no clean-up ran) does not lock the home out."""
    home = tmp_path / "home"
    first = _start_bare(home, tmp_path)
    first.kill()
    first.wait(30)
    second = _start_bare(home, tmp_path)  # starts: the killed one's claim went with it
    second.send_signal(signal.SIGINT)
    second.wait(60)
