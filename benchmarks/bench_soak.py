"""Soak: N uploads at a steady rate against a real stack (uvicorn + one Celery worker process on this
machine's PostgreSQL and Redis, ``tests.support.api_stack.ApiStack``), each polled until labelled and its
labelled C3D downloaded.

    python benchmarks/bench_soak.py --n 20 --rate 0.33      # 20 uploads, one every 3 s
    python benchmarks/bench_soak.py --n 1000 --rate 2 --retention-seconds 60   # with retention on

Reports p50/p95/max upload-to-download latency (first byte sent -> last byte of the labelled C3D
received), and how disk and database grow: the database's size (``pg_database_size``), the trials table
(``pg_total_relation_size``), the spool folder, and Redis's memory, at the start, every 10 uploads sent
and at the end.
Uploads are unlabelled captures cut from walkNorm_NP1022a05 (150 frames, held-out subject), each with an
Idempotency-Key.

``--retention-seconds S`` turns retention on for every process of the stack (MOCAPLABEL_RETENTION_DAYS =
S / 86400, MOCAPLABEL_RETENTION_INTERVAL = ``--retention-interval``) and runs a real Celery beat beside the
worker (``celery beat``, as ``mocaplabel worker --beat`` runs it inside the worker), so the sweep is
scheduled, queued and run exactly as in production. Each trial is then erased S seconds after its upload
(plus up to one interval), so once S has passed the number of stored trials, the trials table and the
database should plateau instead of growing with every upload. Without it, this shows the growth per upload.
Sizes are also sampled on a clock (``--sample-every`` seconds), so the plateau shows over time.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import platform
import sys
import tempfile
import threading
import time
import uuid
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.api_stack import ApiStack, unlabelled_capture  # noqa: E402

SOURCE = ROOT.parent / "shared" / "data" / "gait-walknorm" / "walkNorm_NP1022a05.c3d"


class SoakStack(ApiStack):
    """The test stack, plus a beat process when retention is on."""

    def start_beat(self) -> None:
        """Run the schedule (``workers.app.retrain_schedule``: the retention sweep, the recovery sweep)."""
        self._start("beat", [sys.executable, "-m", "celery", "-A", "workers.app:app", "beat", "-l", "WARNING",
                             "--schedule", str(self.tmp / "celerybeat-schedule")])  # fmt: skip


def sizes(stack: ApiStack) -> dict:
    """Stored trials, database, trials/jobs/audit tables, spool folder (bytes) and Redis memory, now."""
    import redis
    import sqlalchemy as sa

    with stack.store.engine.connect() as conn:
        db = conn.execute(sa.text("SELECT pg_database_size(current_database())")).scalar()
        table = conn.execute(sa.text("SELECT pg_total_relation_size('trials')")).scalar()
        jobs = conn.execute(sa.text("SELECT pg_total_relation_size('jobs')")).scalar()
        audit = conn.execute(sa.text("SELECT pg_total_relation_size('audit_log')")).scalar()
        n = conn.execute(sa.text("SELECT count(*) FROM trials")).scalar()
    spool = sum(p.stat().st_size for p in (stack.tmp / "spool").rglob("*") if p.is_file())
    mem = redis.Redis.from_url(stack.env["MOCAPLABEL_BROKER_URL"]).info("memory")["used_memory"]
    return {"trials": int(n), "database_bytes": int(db), "trials_table_bytes": int(table),
            "jobs_table_bytes": int(jobs), "audit_table_bytes": int(audit), "spool_bytes": int(spool),
            "redis_bytes": int(mem)}  # fmt: skip


def one(stack: ApiStack, data: bytes, t_send: float) -> float | str:
    """Upload, poll, download; seconds from the upload's start to the download's end, or what failed
    (counted, not raised: one failure must not lose a long soak's figures)."""
    try:
        return _one(stack, data, t_send)
    except Exception as exc:  # any failure is a result of the soak
        return f"{type(exc).__name__}: {exc}"[:300]


def _one(stack: ApiStack, data: bytes, t_send: float) -> float:
    r = stack.client.post("/v1/trials", files={"file": ("soak.c3d", data)}, data={"motion": "gait"},
                          headers={"Idempotency-Key": uuid.uuid4().hex})  # fmt: skip
    r.raise_for_status()
    job = stack.wait(r.headers["Location"], timeout=1200, poll=0.05)
    if job["status"] != "succeeded":
        raise RuntimeError(f"job failed: {job.get('error')}")
    stack.client.get(job["links"]["labelled_c3d"]).raise_for_status()
    return time.monotonic() - t_send


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--rate", type=float, default=0.33, help="uploads per second")
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    ap.add_argument(
        "--retention-seconds",
        type=float,
        default=0.0,
        help="erase trials this many seconds after upload (0: retention off)",
    )
    ap.add_argument(
        "--retention-interval",
        type=float,
        default=10.0,
        help="seconds between two retention sweeps of the beat",
    )
    ap.add_argument("--sample-every", type=float, default=30.0, help="also sample sizes every N seconds")
    ap.add_argument("--worker-concurrency", type=int, default=1)
    ap.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="stop sending new uploads after this long (the report says how many were sent)",
    )
    args = ap.parse_args()
    env = {}
    if args.retention_seconds > 0:
        env = {"MOCAPLABEL_RETENTION_DAYS": repr(args.retention_seconds / 86400),
               "MOCAPLABEL_RETENTION_INTERVAL": repr(args.retention_interval)}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="mocaplabel-soak-") as tmp:
        data = unlabelled_capture(SOURCE, Path(tmp) / "capture.c3d", n_frames=150).read_bytes()
        stack_dir = Path(tmp) / "stack"
        stack_dir.mkdir()
        with SoakStack(stack_dir, extra_env=env, worker_concurrency=args.worker_concurrency) as stack:
            if env:
                stack.start_beat()
            t0 = time.monotonic()
            growth = [{"after": 0, "t_s": 0.0, **sizes(stack)}]
            clock: list[dict] = []
            latencies: list[float] = []
            failures: list[str] = []
            done = threading.Event()

            def sample_clock() -> None:
                while not done.wait(args.sample_every):
                    clock.append({"t_s": round(time.monotonic() - t0, 1), **sizes(stack)})

            sampler = threading.Thread(target=sample_clock, daemon=True)
            sampler.start()
            with cf.ThreadPoolExecutor(32) as pool:
                futures = []
                for i in range(args.n):
                    if args.max_seconds and i / args.rate > args.max_seconds:
                        break
                    time.sleep(max(0.0, t0 + i / args.rate - time.monotonic()))
                    futures.append(pool.submit(one, stack, data, time.monotonic()))
                    if len(futures) % 10 == 0:  # sampled while the run goes on, not after it
                        growth.append({"after": len(futures), "t_s": round(time.monotonic() - t0, 1),
                                       **sizes(stack)})  # fmt: skip
                for f in futures:
                    res = f.result()
                    (latencies if isinstance(res, float) else failures).append(res)
                growth.append({"after": len(futures), "t_s": round(time.monotonic() - t0, 1), **sizes(stack)})
            done.set()
            sampler.join()
            wall = time.monotonic() - t0
            lat = np.asarray(latencies or [float("nan")])
            result = {
                "when": datetime.now().isoformat(timespec="seconds"),
                "machine": f"{platform.node()} ({os.cpu_count()} cores, shared with other jobs), "
                f"load {os.getloadavg()[0]:.1f}",
                "n": len(futures), "n_asked": args.n, "rate_per_s": args.rate, "bytes_per_upload": len(data),
                "wall_s": round(wall, 1), "achieved_rate_per_s": round(len(futures) / wall, 3),
                "retention_seconds": args.retention_seconds or None,
                "retention_interval_s": args.retention_interval if env else None,
                "worker_concurrency": args.worker_concurrency,
                "latency_s": {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
                              "max": float(lat.max())},
                "failures": len(failures), "failure_examples": sorted(set(failures))[:5],
                "growth": growth,
                "clock": clock,
            }  # fmt: skip
    print(json.dumps(result, indent=2))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
