"""Run ``mocaplabel rpc`` as a child process on a free port (used by the tests and the benchmark).

The server is started with ``--port 0`` and reports the port the kernel gave it, so two runs never race
for a port picked in advance.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

ROOT = Path(__file__).resolve().parents[2]
_READY = re.compile(r"listening on (\S+):(\d+)")


class ServerProcess:
    """``with ServerProcess(["--models-dir", d]) as srv: srv.target`` -> ``"127.0.0.1:PORT"``.

    ``srv.key`` is an admin API key of the server's key store: the ``--store`` given, else
    ``MOCAPLABEL_RPC_KEYS_URL`` from ``env``, else a fresh SQLite file of its own (``srv.keys_url``)."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None, start_timeout: float = 60.0):
        self.args = ["--host", "127.0.0.1", "--port", "0", *args]
        self.env = {**os.environ, **(env or {})}
        self.start_timeout = start_timeout
        self.proc: subprocess.Popen | None = None
        self.port: int | None = None
        self.output: deque[str] = deque(maxlen=400)
        self._ready = threading.Event()
        self.key: str | None = None
        self.keys_url: str | None = None
        self._keys_dir: tempfile.TemporaryDirectory | None = None

    def _prepare_keys(self) -> None:
        from models_store.store import open_store

        if "--store" in self.args:
            url = self.args[self.args.index("--store") + 1]
        elif self.env.get("MOCAPLABEL_RPC_KEYS_URL"):
            url = self.env["MOCAPLABEL_RPC_KEYS_URL"]
        else:
            self._keys_dir = tempfile.TemporaryDirectory(prefix="mocaplabel-rpc-keys-")
            url = f"sqlite:///{self._keys_dir.name}/keys.db"
            self.env["MOCAPLABEL_RPC_KEYS_URL"] = url
        self.keys_url = url
        _rec, self.key = open_store(url, install_default=False).api_keys.create("rpc-process", admin=True)

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line.rstrip())
            m = _READY.search(line)
            if m and self.port is None:
                self.port = int(m.group(2))
                self._ready.set()
        self._ready.set()

    def start(self) -> ServerProcess:
        self._prepare_keys()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.rpc", *self.args],
            cwd=ROOT,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        threading.Thread(target=self._pump, daemon=True).start()
        if not self._ready.wait(self.start_timeout) or self.port is None:
            self.stop()
            raise RuntimeError("rpc server did not start:\n" + "\n".join(self.output))
        self._wait_serving()
        return self

    def _wait_serving(self) -> None:
        deadline = time.monotonic() + self.start_timeout
        with self.channel() as channel:
            stub = health_pb2_grpc.HealthStub(channel)
            while True:
                try:
                    stub.Check(health_pb2.HealthCheckRequest(service=""), timeout=2)
                    return
                except grpc.RpcError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)

    def channel(self) -> grpc.Channel:
        """A channel to the server: TLS trusting its own certificate when it serves TLS."""
        cert = self.env.get("MOCAPLABEL_RPC_TLS_CERT")
        if cert:
            creds = grpc.ssl_channel_credentials(root_certificates=Path(cert).read_bytes())
            return grpc.secure_channel(self.target, creds)
        return grpc.insecure_channel(self.target)

    def stop(self, timeout: float = 20.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._keys_dir is not None:
            self._keys_dir.cleanup()
            self._keys_dir = None
        return self.proc.returncode

    def log(self) -> str:
        return "\n".join(self.output)

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
