"""What the security layer costs, on a real stack (uvicorn + a Celery worker on PostgreSQL and Redis).

    python benchmarks/bench_security.py [--n 300] [--trials 20]

Measures, each from one keep-alive client on loopback:

- the key check: ``GET /healthz`` (no key) against ``GET /v1/models`` with a clinic key (the key is
  checked once per 5 s, then from the API's cache) and with a fresh key each call (a database lookup);
- whether a 404 tells ids apart: ``GET /v1/trials/{id}`` by clinic B for clinic A's trial against a
  random id (a timing difference would leak which ids exist);
- the evaluation gate: ``POST /v1/models/gait/promote`` of the production version (one model evaluated)
  and of a second version (candidate and production evaluated), 60 validation frames;
- retention: ``--trials`` labelled uploads (``services/api/samples/gait-sample.c3d``) backdated and
  erased by ``models_store.retention.purge``, with the tables' size (pg_total_relation_size) before
  and after, over two cycles.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
import uuid
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.api.demo import DEFAULT_SAMPLE  # noqa: E402
from tests.support.api_stack import ApiStack  # noqa: E402


def _ms(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1000
    return {"p50_ms": round(float(np.percentile(a, 50)), 2), "p95_ms": round(float(np.percentile(a, 95)), 2),
            "n": len(a)}


def _time(call, n: int) -> list[float]:
    call()  # warm
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        r = call()
        out.append(time.perf_counter() - t0)
        assert r.status_code < 500, r.text
    return out


def _sizes(stack) -> int:
    import sqlalchemy as sa

    with stack.store.engine.connect() as conn:
        return sum(conn.execute(sa.text(f"SELECT pg_total_relation_size('{t}')")).scalar()
                   for t in ("trials", "jobs", "audit_log"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--parts", default="keys,ids,gate,retention", help="comma-separated subset to run")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    import sqlalchemy as sa

    from models_store import retention
    from models_store.db import utcnow
    from models_store.default import default_model_files
    from models_store.schema import trials

    out: dict = {"machine": f"{platform.node()} {os.cpu_count()} cores (shared with other jobs, loaded)",
                 "date": datetime.now().isoformat(timespec="seconds"), "python": platform.python_version()}
    with tempfile.TemporaryDirectory() as tmp, ApiStack(Path(tmp)) as stack:
        a = stack.clinic_client("clinic-a")
        b = stack.clinic_client("clinic-b")
        anon = stack.client_for(None)
        if "keys" in parts:
            out["healthz_no_key"] = _ms(_time(lambda: anon.get("/healthz"), args.n))
            out["models_clinic_key_cached"] = _ms(_time(lambda: a.get("/v1/models"), args.n))

            def fresh_key():
                _r, key = stack.store.api_keys.create("bench", clinic="clinic-a")
                return anon.get("/v1/models", headers={"Authorization": f"Bearer {key}"})

            out["models_new_key_each_call"] = _ms(_time(fresh_key, max(20, args.n // 10)))
        if "ids" in parts:
            r = stack.upload(DEFAULT_SAMPLE, client=a)
            tid = stack.wait(r.headers["Location"], client=a)["result"]["trial_id"]
            # interleaved, so a change in the machine's load hits both alike
            other, random_id = [], []
            for _ in range(args.n):
                other += _time(lambda: b.get(f"/v1/trials/{tid}"), 1)
                random_id += _time(lambda: b.get(f"/v1/trials/{uuid.uuid4()}"), 1)
            out["trial_other_clinic_404"] = _ms(other)
            out["trial_random_id_404"] = _ms(random_id)
            out["trial_owner_200"] = _ms(_time(lambda: a.get(f"/v1/trials/{tid}"), args.n))

        if "gate" in parts:
            prod = stack.store.models.resolve("gait", "production").version
            second = stack.store.models.register("gait", default_model_files("gait")[0].read_bytes(),
                                                 marker_model="helen-hayes-15").version
            gate_same, gate_two = [], []
            for _ in range(3):
                t0 = time.perf_counter()
                stack.admin.post("/v1/models/gait/promote", json={"version": str(prod)}).raise_for_status()
                gate_same.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                stack.admin.post("/v1/models/gait/promote", json={"version": str(second)}).raise_for_status()
                gate_two.append(time.perf_counter() - t0)
                stack.admin.post("/v1/models/gait/promote", json={"version": str(prod)}).raise_for_status()
            out["gate_promote_one_model_s"] = [round(x, 2) for x in gate_same]
            out["gate_promote_two_models_s"] = [round(x, 2) for x in gate_two]

        if "retention" in parts:
            cycles = []
            for _cycle in range(2):
                before = _sizes(stack)
                ids = []
                for _ in range(args.trials):
                    r = stack.upload(DEFAULT_SAMPLE, client=a)
                    ids.append(stack.wait(r.headers["Location"], client=a)["result"]["trial_id"])
                loaded = _sizes(stack)
                with stack.store.engine.begin() as conn:
                    conn.execute(trials.update().where(trials.c.id.in_(ids))
                                 .values(created=utcnow() - timedelta(days=40)))
                t0 = time.perf_counter()
                res = retention.purge(stack.store, 30)
                took = time.perf_counter() - t0
                cycles.append({"erased": res["erased"], "purge_s": round(took, 2), "bytes_before": before,
                               "bytes_loaded": loaded, "bytes_after_purge": _sizes(stack)})
            out["retention_cycles"] = cycles
            with stack.store.engine.connect() as conn:
                out["trials_left"] = conn.execute(sa.select(sa.func.count()).select_from(trials)).scalar()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
