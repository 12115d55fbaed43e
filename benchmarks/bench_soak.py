"""Soak: N uploads at a steady rate against a real stack (uvicorn + one Celery worker process on this
machine's PostgreSQL and Redis, ``tests.support.api_stack.ApiStack``), each polled until labelled and its
labelled C3D downloaded.

    python benchmarks/bench_soak.py --n 20 --rate 0.33      # 20 uploads, one every 3 s

Reports p50/p95/max upload-to-download latency (first byte sent -> last byte of the labelled C3D
received), and how disk and database grow: the database's size (``pg_database_size``), the trials table
(``pg_total_relation_size``), the spool folder, and Redis's memory, at the start and every 10 uploads.
Uploads are unlabelled captures cut from walkNorm_NP1022a05 (150 frames, held-out subject), each with an
Idempotency-Key. Retention (purging old trials) is not on this branch: with it, the trials table should
stop growing once the retention period is reached; without it, this shows the growth per upload.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import platform
import sys
import tempfile
import time
import uuid
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.api_stack import ApiStack, unlabelled_capture  # noqa: E402

SOURCE = ROOT.parent / "shared" / "data" / "gait-walknorm" / "walkNorm_NP1022a05.c3d"


def sizes(stack: ApiStack) -> dict:
    """Database, trials table, spool folder (bytes) and Redis memory, now."""
    import redis
    import sqlalchemy as sa

    with stack.store.engine.connect() as conn:
        db = conn.execute(sa.text("SELECT pg_database_size(current_database())")).scalar()
        table = conn.execute(sa.text("SELECT pg_total_relation_size('trials')")).scalar()
        n = conn.execute(sa.text("SELECT count(*) FROM trials")).scalar()
    spool = sum(p.stat().st_size for p in (stack.tmp / "spool").rglob("*") if p.is_file())
    mem = redis.Redis.from_url(stack.env["MOCAPLABEL_BROKER_URL"]).info("memory")["used_memory"]
    return {"trials": int(n), "database_bytes": int(db), "trials_table_bytes": int(table),
            "spool_bytes": int(spool), "redis_bytes": int(mem)}  # fmt: skip


def one(stack: ApiStack, data: bytes, t_send: float) -> float:
    """Upload, poll, download; seconds from the upload's start to the download's end."""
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
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="mocaplabel-soak-") as tmp:
        data = unlabelled_capture(SOURCE, Path(tmp) / "capture.c3d", n_frames=150).read_bytes()
        stack_dir = Path(tmp) / "stack"
        stack_dir.mkdir()
        with ApiStack(stack_dir) as stack:
            growth = [{"after": 0, **sizes(stack)}]
            latencies: list[float] = []
            t0 = time.monotonic()
            with cf.ThreadPoolExecutor(16) as pool:
                futures = []
                for i in range(args.n):
                    time.sleep(max(0.0, t0 + i / args.rate - time.monotonic()))
                    futures.append(pool.submit(one, stack, data, time.monotonic()))
                for i, f in enumerate(futures, 1):
                    latencies.append(f.result())
                    if i % 10 == 0 or i == args.n:
                        growth.append({"after": i, **sizes(stack)})
            lat = np.asarray(latencies)
            result = {
                "when": datetime.now().isoformat(timespec="seconds"),
                "machine": f"{platform.node()} ({os.cpu_count()} cores, shared with other jobs), "
                f"load {os.getloadavg()[0]:.1f}",
                "n": args.n, "rate_per_s": args.rate, "bytes_per_upload": len(data),
                "latency_s": {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
                              "max": float(lat.max())},
                "growth": growth,
            }  # fmt: skip
    print(json.dumps(result, indent=2))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
