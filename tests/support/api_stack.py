"""A real API stack for tests and benchmarks: uvicorn on a free port + a Celery worker process, on a
fresh PostgreSQL database and Redis queues of their own (or the embedded SQLite defaults).

    with ApiStack(tmp_dir) as stack:          # PostgreSQL 127.0.0.1:5432 + Redis 127.0.0.1:6379
        r = stack.upload(path); job = stack.wait(r.headers["Location"])
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import httpx

from workers.command import worker_argv

ROOT = Path(__file__).resolve().parents[2]
PG_ADMIN = os.environ.get("MOCAPLABEL_TEST_PG", "host=127.0.0.1 port=5432 user=postgres dbname=test")
PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/{db}"
REDIS_URL = os.environ.get("MOCAPLABEL_TEST_REDIS", "redis://127.0.0.1:6379") + "/6"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _admin(sql: str) -> None:
    import psycopg

    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(sql)


def unlabelled_capture(
    src: Path, dst: Path, marker_model: str = "helen-hayes-15", n_frames: int | None = None, seed: int = 0
) -> Path:
    """Write what a capture of ``marker_model``'s marker set looks like before labelling: the model's
    markers of a labelled trial (derived ones such as SACR computed), as anonymous trajectories ``*0``,
    ``*1`` … in a shuffled order, with the source's analogs, force plates and events kept, optionally cut
    to the first ``n_frames`` frames. ``src`` must be a trusted file (it is read in this process)."""
    import re

    import ezc3d
    import numpy as np

    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    model = load_marker_model(marker_model)
    pts, _vertical = model.extract(read_trial(src))  # (T, n, 3) mm
    c = ezc3d.c3d(str(src))
    total = c["data"]["points"].shape[2]
    t_count = min(n_frames or total, total)
    order = np.random.default_rng(seed).permutation(model.n)
    chosen = pts[:t_count, order]
    ok = np.isfinite(chosen).all(axis=2)
    data = np.ones((4, model.n, t_count))
    data[:3] = np.where(ok[..., None], chosen, 0.0).transpose(2, 1, 0)
    point = c["parameters"]["POINT"]
    for key in [k for k in point if re.fullmatch(r"(LABELS|DESCRIPTIONS)\d+", k)]:
        del point[key]
    point["LABELS"]["value"] = [f"*{k}" for k in range(model.n)]
    point["DESCRIPTIONS"]["value"] = [""] * model.n
    point["UNITS"]["value"] = ["mm"]
    for group in ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS"):
        if group in point:
            point[group]["value"] = [""]
    per_frame = c["data"]["analogs"].shape[2] // total
    c["data"]["points"] = data
    c["data"]["meta_points"]["residuals"] = np.where(ok.T[None], 0.0, -1.0)
    c["data"]["meta_points"]["camera_masks"] = np.zeros((7, model.n, t_count), dtype=bool)
    c["data"]["analogs"] = c["data"]["analogs"][:, :, : t_count * per_frame]
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    c.write(str(dst))
    return dst


class ApiStack:
    """Store + worker + API server. ``embedded=True`` uses SQLite and kombu's SQLAlchemy transport in
    ``tmp`` instead of PostgreSQL and Redis. ``extra_env`` adds MOCAPLABEL_* settings for every process."""

    CLINIC = "clinic-test"

    def __init__(
        self,
        tmp: Path,
        *,
        embedded: bool = False,
        worker_concurrency: int = 1,
        extra_env: dict[str, str] | None = None,
        api_workers: int = 1,
        worker_queues: tuple[str, ...] = ("label",),
    ) -> None:
        tag = uuid.uuid4().hex[:10]
        self.tmp = Path(tmp)
        self.embedded = embedded
        self.db = None if embedded else f"mlapi_{tag}"
        home = self.tmp / "home"
        env = {k: v for k, v in os.environ.items() if not k.startswith("MOCAPLABEL_")}
        env.update(
            {
                "MOCAPLABEL_HOME": str(home),
                "MOCAPLABEL_LABEL_QUEUE": f"apitest-{tag}-label",
                "MOCAPLABEL_TRAIN_QUEUE": f"apitest-{tag}-train",
                "MOCAPLABEL_SPOOL_DIR": str(self.tmp / "spool"),
                "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
            }
        )
        if not embedded:
            _admin(f'CREATE DATABASE "{self.db}"')
            env.update(
                {
                    "MOCAPLABEL_DATABASE_URL": PG_URL.format(db=self.db),
                    "MOCAPLABEL_BROKER_URL": REDIS_URL,
                    "MOCAPLABEL_RESULT_BACKEND": REDIS_URL,
                }
            )
        env.update(extra_env or {})
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.worker_concurrency = worker_concurrency
        self.worker_queues = worker_queues
        try:
            self.store = self._open_store()
            self.start_worker()
            self.port = free_port()
            self.base = f"http://127.0.0.1:{self.port}"
            self.api_workers = api_workers
            self.start_api()
            # ``client`` holds a key of clinic ``CLINIC`` (uploads, its own trials and jobs); ``admin``
            # an admin key (training, mining, promotion, rollback, the audit log); ``clinic_client``
            # makes another clinic's.
            self._clients: list[httpx.Client] = []
            _rec, self.key = self.store.api_keys.create("test-clinic", clinic=self.CLINIC)
            _rec, self.admin_key = self.store.api_keys.create("test-admin", admin=True)
            self.client = self.client_for(self.key)
            self.admin = self.client_for(self.admin_key)
        except BaseException:
            self.close()
            raise

    def start_api(self) -> None:
        """(Re)start the API server on this stack's port and wait until it answers."""
        self._start(
            "api",
            [sys.executable, "-m", "uvicorn", "services.api.main:app", "--host", "127.0.0.1",
             "--port", str(self.port), "--log-level", "warning", "--workers", str(self.api_workers)],
        )  # fmt: skip
        self._wait_healthy()

    def kill_api(self) -> None:
        """SIGKILL the API server's whole process group, as a crash or an OOM kill would."""
        import signal

        proc = self.procs["api"]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)

    def _open_store(self):
        from models_store.settings import Settings
        from models_store.store import open_store

        old = dict(os.environ)
        os.environ.update({k: v for k, v in self.env.items() if k.startswith("MOCAPLABEL_")})
        try:
            settings = Settings()
        finally:
            os.environ.clear()
            os.environ.update(old)
        self.settings = settings
        return open_store(settings=settings)  # migrate, and install the shipped gait model

    def _wait_healthy(self, timeout: float = 90) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.procs["api"].poll() is not None:
                break
            try:
                if httpx.get(self.base + "/healthz", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError("API did not start:\n" + self.log("api"))

    def start_worker(self) -> None:
        queues = [self.env[f"MOCAPLABEL_{q.upper()}_QUEUE"] for q in self.worker_queues]
        argv = worker_argv(queues, concurrency=self.worker_concurrency, loglevel="WARNING",
                           hostname=f"apitest-{uuid.uuid4().hex[:6]}@%h", standalone=True)  # fmt: skip
        self._start("worker", argv)

    def _start(self, name: str, argv: list[str]) -> None:
        log = self.tmp / f"{name}.log"
        self.logs[name] = log
        self.procs[name] = subprocess.Popen(
            argv,
            env=self.env,
            cwd=ROOT,
            stdout=log.open("ab"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def log(self, name: str) -> str:
        path = self.logs.get(name)
        return path.read_text(errors="replace")[-6000:] if path and path.exists() else ""

    def client_for(self, key: str | None) -> httpx.Client:
        """A client of this server sending ``key`` (None: no Authorization header at all)."""
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        client = httpx.Client(base_url=self.base, timeout=120, headers=headers)
        getattr(self, "_clients", []).append(client)
        return client

    def clinic_client(self, clinic: str, name: str | None = None) -> httpx.Client:
        """A client holding a new key of ``clinic``."""
        _rec, key = self.store.api_keys.create(name or f"{clinic}-key", clinic=clinic)
        return self.client_for(key)

    def close(self) -> None:
        for client in getattr(self, "_clients", []):
            client.close()
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs.values():
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.procs.clear()
        from models_store import db

        db.dispose_all()
        if self.db:
            _admin(f'DROP DATABASE IF EXISTS "{self.db}" WITH (FORCE)')
            self.db = None

    def __enter__(self) -> ApiStack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- client helpers ---------------------------------------------------------------------------
    def upload(
        self, path: Path, motion: str = "gait", client: httpx.Client | None = None, **kw
    ) -> httpx.Response:
        with Path(path).open("rb") as fh:
            return (client or self.client).post(
                "/v1/trials", files={"file": (Path(path).name, fh)}, data={"motion": motion}, **kw
            )

    def wait(
        self, location: str, timeout: float = 240, poll: float = 0.05, client: httpx.Client | None = None
    ) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = (client or self.client).get(location).json()
            if job["status"] in ("succeeded", "failed"):
                return job
            time.sleep(poll)
        raise TimeoutError(
            f"job {location} not finished after {timeout} s; worker log:\n{self.log('worker')}"
        )


def post_trial(stack, capture: Path, **fields: str) -> httpx.Response:
    """Upload ``capture`` as a gait trial through the stack's client, with extra form ``fields``."""
    with capture.open("rb") as fh:
        return stack.client.post("/v1/trials", files={"file": (capture.name, fh)},
                                 data={"motion": "gait", **fields})


def stored_rows(stack) -> tuple[int, int]:
    """(trials, jobs) stored: a refused request must leave both unchanged."""
    import sqlalchemy as sa

    from models_store.schema import jobs, trials

    with stack.store.engine.connect() as conn:
        return tuple(conn.execute(sa.select(sa.func.count()).select_from(t)).scalar() for t in (trials, jobs))
