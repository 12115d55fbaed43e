"""What ``mocaplabel serve`` claims before it starts anything: its home folder and its ports.

Two servers under one ``MOCAPLABEL_HOME`` share its embedded broker and beat schedule, and each worker
takes the other's jobs; a port another process holds makes uvicorn or the gRPC child fail after the
rest has started (a taken gRPC port used to leave serve running without gRPC). Both are refused up
front, with one line that says what is in use and what to change.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import socket
from pathlib import Path
from typing import IO

from mocaplabel.errors import MocapError

LOCK_NAME = "serve.lock"


def claim_home(home: Path) -> IO[str]:
    """Hold ``home/serve.lock`` for the life of this process (an flock, freed by the kernel when the
    process ends, however it ends); MocapError when another serve holds it. Keep the returned file open."""
    home.mkdir(parents=True, exist_ok=True)
    fh = (home / LOCK_NAME).open("a+", encoding="utf-8")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "unknown"
        fh.close()
        raise MocapError(
            f"another mocaplabel serve (pid {holder}) is using MOCAPLABEL_HOME {home}; stop it, or give "
            "this one its own folder (MOCAPLABEL_HOME=...)"
        ) from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    return fh


def check_port(host: str, port: int, what: str, option: str) -> None:
    """MocapError when ``host:port`` cannot be bound now (another server listens there)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise MocapError(f"cannot serve the {what} on {host}: {exc.strerror}") from None
    family, kind, proto, _name, address = infos[0]
    with contextlib.closing(socket.socket(family, kind, proto)) as s:
        # as uvicorn does: a port left in TIME_WAIT by a server that just stopped is free
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as exc:
            taken = exc.errno == errno.EADDRINUSE
            why = "is already in use (another server?)" if taken else f"cannot be bound: {exc.strerror}"
            raise MocapError(
                f"port {port} on {host} for the {what} {why}; choose another with {option}"
            ) from None
