"""``mocaplabel serve``: the REST API, a labelling worker and (when built) the gRPC server, in one command.

With no configuration everything is embedded: the store is SQLite and the job queue is Celery over
kombu's SQLAlchemy transport on SQLite, both under ``MOCAPLABEL_HOME`` (default
``~/.local/share/mocaplabel``); the shipped gait model is installed into a fresh store on first start.
Set ``MOCAPLABEL_DATABASE_URL`` (PostgreSQL) and ``MOCAPLABEL_BROKER_URL`` (Redis) for production, or use
docker-compose.yml, which runs each part as its own container.

``--demo`` then labels the bundled sample trial over HTTP, exactly as a client would, and prints a short
summary (no access log) and the report's URL; the server keeps running so the report can be opened (with
``--exit-after-demo`` the report is saved beside the labelled C3D instead). Its files go to
``MOCAPLABEL_HOME/demo``. Serve refuses to start on a home or a port another process holds.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import click

from . import main

_CLI = "from apps.cli import main; main()"


# SIGTERM/SIGINT to the last child killed; with reaping and exit it stays under the 10 s systemd and docker
# allow, even at a load of 20 on 2 cores (where an idle Celery worker's own warm stop took longer than 7 s)
STOP_SECONDS = 6.0


def _die_with_parent() -> None:
    """In the child before exec: its own process group (so a stop reaches its pool and beat too), and
    SIGTERM from the kernel when `serve` dies, even by SIGKILL, so no child outlives it (Linux)."""
    os.setpgid(0, 0)
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)


def _child(argv: list[str], name: str, log_dir: Path | None = None) -> subprocess.Popen:
    """Start a child in its own process group that dies with `serve`; with ``log_dir`` (the demo) its
    output goes to ``log_dir/<name>.log``, not the terminal, so the demo's summary is not lost among a
    worker's banner and log lines."""
    shown = ["mocaplabel", *argv[2:]] if argv[:2] == ["-c", _CLI] else argv[1:]
    if log_dir is None:
        click.echo(f"mocaplabel: starting {name}: {' '.join(shown)}", err=True)
        return subprocess.Popen([sys.executable, *argv], preexec_fn=_die_with_parent)
    log = log_dir / f"{name.replace(' ', '-')}.log"
    click.echo(f"mocaplabel: starting {name} (log: {log})", err=True)
    with log.open("ab") as fh:
        return subprocess.Popen([sys.executable, *argv], stdout=fh, stderr=subprocess.STDOUT,
                                preexec_fn=_die_with_parent)


def worker_argv(settings, concurrency: int, role: str = "label") -> list[str]:
    """A Celery worker of the embedded setup. ``label``: the label queue with ``concurrency`` processes
    and the beat inside it (``-B``; the schedule file lives in the store's home folder). ``train``: the
    train queue, one process, so a training never holds a labelling job back."""
    from workers.command import worker_argv as celery_worker_argv

    label = role == "label"
    argv = celery_worker_argv(
        [settings.label_queue if label else settings.train_queue],
        concurrency=concurrency if label else 1,
        hostname=f"mocaplabel-serve-{role}-{os.getpid()}@%h",
        beat_schedule=settings.home / "celerybeat-schedule" if label else None,
    )
    return argv[1:]  # without the interpreter: `_child` runs it with sys.executable


def rpc_available() -> bool:
    """True when this build has the gRPC server (services/rpc)."""
    try:
        import services.rpc.server  # noqa: F401
    except ImportError:
        return False
    return True


def _signal_groups(children: list[subprocess.Popen], sig: int) -> None:
    """Send ``sig`` to each child's process group (the child, its pool processes and its beat)."""
    for proc in children:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)


def _stop(children: list[subprocess.Popen], deadline: float) -> None:
    """Ask every child to stop (a Celery worker warm-stops on SIGTERM), then SIGKILL whatever of their
    process groups is left at ``deadline``: a running training must not hold the shutdown."""
    for proc in children:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
    for proc in children:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(max(0.05, deadline - time.monotonic()))
    _signal_groups(children, signal.SIGKILL)  # stragglers: pool processes, a beat, a stuck child
    for proc in children:
        proc.wait()


def _server_class():
    import uvicorn

    class Server(uvicorn.Server):
        """uvicorn's server, which on SIGTERM/SIGINT also starts stopping the children at once, so the
        API's graceful shutdown and theirs run together and all end within ``STOP_SECONDS``."""

        def __init__(self, config: uvicorn.Config, children: list[subprocess.Popen]) -> None:
            super().__init__(config)
            self.children = children
            self.stop_deadline: float | None = None

        def run(self, sockets: list | None = None) -> None:
            # uvicorn restores the handlers it found and raises the signal again once it has stopped;
            # with these handlers that re-raise lands here instead of killing `serve` before it has
            # stopped its children.
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self.handle_exit)
            super().run(sockets)

        def handle_exit(self, sig: int, frame: object) -> None:
            if self.stop_deadline is None:
                self.stop_deadline = time.monotonic() + STOP_SECONDS
                for proc in self.children:
                    if proc.poll() is None:
                        with contextlib.suppress(ProcessLookupError):
                            proc.send_signal(signal.SIGTERM)
            super().handle_exit(sig, frame)

    return Server


@main.command("serve")
@click.option("--host", default="127.0.0.1", show_default=True, help="address of the REST API")
@click.option("--port", type=int, default=8000, show_default=True, help="port of the REST API")
@click.option(
    "--workers",
    "n_workers",
    type=int,
    default=1,
    show_default=True,
    help="labelling worker processes; training gets one process of its own (0: start no worker, use "
    "external ones)",
)
@click.option(
    "--rpc-port",
    type=int,
    default=50051,
    show_default=True,
    help="port of the gRPC server (0: do not start it)",
)
@click.option(
    "--demo", is_flag=True, help="label the bundled sample trial over HTTP and print the report URL"
)
@click.option(
    "--exit-after-demo", is_flag=True, help="stop the server once the demo has run (exit 1 if it failed)"
)
@click.option(
    "--sample",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="trial the demo uploads [default: the bundled gait sample]",
)
def serve(
    host: str,
    port: int,
    n_workers: int,
    rpc_port: int,
    demo: bool,
    exit_after_demo: bool,
    sample: Path | None,
) -> None:
    """Serve the REST API (and a worker, and gRPC) until Ctrl-C."""
    import uvicorn

    from models_store.settings import get_settings as store_settings
    from models_store.store import open_store
    from services.api import create_app
    from services.api.config import get_settings

    from .serve_guard import check_port, claim_home

    check_port(host, port, "REST API", "--port")
    start_rpc = bool(rpc_port) and rpc_available()
    if start_rpc:
        check_port(host, rpc_port, "gRPC server", "--rpc-port (0: none)")
    home_lock = claim_home(store_settings().home)  # held until this process ends
    store = open_store()  # migrate + install the shipped gait model before anything else uses the store
    click.echo(f"mocaplabel: store {store.url}", err=True)
    click.echo(f"mocaplabel: broker {_redact(store.settings.broker_url)}", err=True)
    children: list[subprocess.Popen] = []
    server_class = _server_class()
    server: uvicorn.Server | None = None
    logs = store.settings.home / "demo" if demo else None
    if logs is not None:
        logs.mkdir(parents=True, exist_ok=True)
    try:
        if n_workers > 0:
            store.settings.home.mkdir(parents=True, exist_ok=True)
            children.append(_child(worker_argv(store.settings, n_workers, "label"), "labelling worker", logs))
            children.append(_child(worker_argv(store.settings, 1, "train"), "training worker", logs))
        if start_rpc:
            # Hook for services/rpc: the gRPC server runs as its own process on the same store.
            rpc_argv = ["-c", _CLI, "rpc", "--host", host, "--port", str(rpc_port)]
            children.append(_child(rpc_argv, "gRPC server", logs))
        app = create_app(get_settings())
        # the demo's polling would print hundreds of access-log lines around its summary
        config = uvicorn.Config(app, host=host, port=port, log_level="warning" if demo else "info",
                                access_log=not demo, timeout_graceful_shutdown=5)
        server = server_class(config, children)
        outcome: dict[str, object] = {}
        if demo:
            base = f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}"
            threading.Thread(
                target=_demo_thread, args=(server, base, sample, store, exit_after_demo, outcome), daemon=True
            ).start()
        server.run()
    finally:
        deadline = server.stop_deadline if server is not None else None
        _stop(children, deadline or time.monotonic() + STOP_SECONDS)
        if deadline is not None:
            # Stopped by a signal, and everything is stopped: leave now. The interpreter's own teardown
            # (gRPC, database pools, library threads) took 4 s on a loaded machine, past what
            # systemd and docker wait before their SIGKILL.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(0)
        home_lock.close()
    if demo and exit_after_demo and not outcome.get("ok"):
        raise click.ClickException(f"the demo did not complete: {outcome.get('error', 'server stopped')}")


def _redact(url: str) -> str:
    import sqlalchemy as sa

    with contextlib.suppress(Exception):
        return sa.make_url(url.removeprefix("sqla+")).render_as_string(hide_password=True)
    return url.split("@")[-1]


def _demo_thread(server, base: str, sample: Path | None, store, exit_after: bool, outcome: dict) -> None:
    from services.api.demo import run_demo

    while not server.started:
        if server.should_exit:
            return
        time.sleep(0.05)
    try:
        _record, key = store.api_keys.create("demo", clinic="demo")
        # outside the checkout (and whatever folder serve was started in): the server's own home
        out_dir = store.settings.home / "demo"
        out_dir.mkdir(parents=True, exist_ok=True)
        run_demo(base, key, sample, echo=click.echo, out_dir=out_dir, link_report=not exit_after)
        outcome["ok"] = True
        if not exit_after:
            click.echo("mocaplabel: the server keeps running; press Ctrl-C to stop it.")
    except Exception as exc:  # a failed demo must not take the server down: say why and keep serving
        outcome["error"] = str(exc)
        click.echo(f"mocaplabel: demo failed: {exc}", err=True)
    if exit_after:
        server.should_exit = True
