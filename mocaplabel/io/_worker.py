"""Run one request in the ezc3d child (``_c3d_child.py``) so that a file that kills ezc3d cannot kill us.

A fresh interpreter per file costs ~0.1 s of imports, about as much as parsing a walkNorm trial, so a
child that answered cleanly is kept and reused (at most ``MAX_IDLE`` of them). A child that timed out,
died, or reported an error is killed and never reused: after a C++ exception its state is not trusted.
Children inherited through ``fork`` (Celery prefork) are ignored, each process starts its own.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Any

CHILD_SCRIPT = Path(__file__).with_name("_c3d_child.py")
MAX_IDLE = 2
# Address space a request may add to what its child already maps: ezc3d peaks at ~12x the file size
# (walkNorm: 4 MB file, 110 MB resident, 60 MB of it the interpreter), so this is generous for real files
# and still stops the 12.6 GB that a malformed header can ask for.
BASE_MEMORY = 1 << 30
MEMORY_PER_FILE_BYTE = 64


def memory_budget(*paths: str | os.PathLike[str] | None) -> int:
    """Bytes of address space for a request touching ``paths``."""
    size = 0
    for p in paths:
        if p is not None:
            with contextlib.suppress(OSError):
                size += os.path.getsize(p)
    return BASE_MEMORY + MEMORY_PER_FILE_BYTE * size


class ChildFailure(Exception):
    """The child did not answer: it died, timed out, or could not start. The message is one line."""


class ChildRefused(Exception):
    """The child answered with an error; ``kind`` is 'format' (bad file) or 'value' (bad request)."""

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind


def _signal_name(returncode: int) -> str:
    try:
        return signal.Signals(-returncode).name
    except ValueError:
        return f"signal {-returncode}"


class _Child:
    def __init__(self) -> None:
        self.pid_owner = os.getpid()
        # the child's stderr, read only to explain a death; closed in close()
        self.stderr: IO[bytes] = tempfile.TemporaryFile()  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-P", str(CHILD_SCRIPT)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.stderr,
            close_fds=True,
        )
        self._buf = b""

    def request(self, req: dict[str, Any], timeout: float) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        deadline = time.monotonic() + timeout
        try:
            self.proc.stdin.write((json.dumps(req) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            raise ChildFailure(self._death()) from None
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buf:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ChildFailure(f"the C3D parser did not finish within {timeout:g} s")
            ready, _, _ = select.select([fd], [], [], remaining)
            if not ready:
                continue
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                raise ChildFailure(self._death())
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        try:
            return json.loads(line)
        except ValueError:
            raise ChildFailure("the C3D parser sent a garbled reply") from None

    def _death(self) -> str:
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            return "the C3D parser stopped answering"
        if code < 0:
            return f"the C3D parser crashed ({_signal_name(code)}) on this file"
        tail = self._stderr_tail()
        return f"the C3D parser exited with code {code}" + (f" ({tail})" if tail else "")

    def _stderr_tail(self) -> str:
        try:
            self.stderr.seek(0)
            lines = [ln.strip() for ln in self.stderr.read().decode(errors="replace").splitlines()]
        except OSError:
            return ""
        lines = [ln for ln in lines if ln]
        return lines[-1][:200] if lines else ""

    def alive(self) -> bool:
        return self.proc.poll() is None and self.pid_owner == os.getpid()

    def close(self) -> None:
        if self.pid_owner != os.getpid():
            return  # a forked copy: the parent process owns this child
        if self.proc.poll() is None:
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5)
        for stream in (self.proc.stdin, self.proc.stdout, self.stderr):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass


_lock = threading.Lock()
_idle: list[_Child] = []


def _take() -> _Child:
    with _lock:
        while _idle:
            child = _idle.pop()
            if child.alive():
                return child
            child.close()
    try:
        return _Child()
    except OSError as exc:
        raise ChildFailure(f"could not start the C3D parser: {exc}") from None


def _give_back(child: _Child) -> None:
    with _lock:
        if child.alive() and len(_idle) < MAX_IDLE:
            _idle.append(child)
            return
    child.close()


def shutdown() -> None:
    """Stop the idle children (also done at exit)."""
    with _lock:
        children, _idle[:] = list(_idle), []
    for child in children:
        child.close()


atexit.register(shutdown)


def run(req: dict[str, Any], timeout: float) -> dict[str, Any]:
    """Send one request to a child and return its successful reply.

    Raises ChildFailure when the child died, timed out or could not start, ChildRefused when it replied
    with an error.
    """
    if not timeout > 0:
        raise ValueError(f"timeout must be positive, got {timeout}")
    child = _take()
    try:
        reply = child.request(req, timeout)
    except BaseException:
        child.close()
        raise
    if not reply.get("ok"):
        child.close()
        raise ChildRefused(str(reply.get("error", "unknown error")), str(reply.get("kind", "format")))
    _give_back(child)
    return reply
