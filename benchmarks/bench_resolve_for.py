"""What the marker-model fallback's lookup (``ModelRegistry.resolve_for``) costs per call.

    python benchmarks/bench_resolve_for.py --versions 60 --calls 300 [--postgres]

A store (SQLite in a temporary folder, or a fresh schema on the local PostgreSQL) holds one production
Helen Hayes version and ``--versions`` Plug-in Gait versions: every third one a lab calibration, every
fifth one with a refused evaluation, every seventh with a passed one (the registry never loads the
artifacts here: small placeholder bytes). Timed, interleaved: the production hit (``helen-hayes-15``),
the fallback (``plug-in-gait-39``) and an explicit version. Which version comes out is tested in
tests/store/test_store_marker_model_fallback.py; this measures time only. A REST upload pays one call;
the gRPC server at most one per poll interval per (motion, marker model, version).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models_store import open_store  # noqa: E402
from models_store.db import utcnow  # noqa: E402
from models_store.schema import evaluations  # noqa: E402


def _fill(store, n: int) -> int:
    store.models.register("gait", b"hh", marker_model="helen-hayes-15", alias="production")
    explicit = 0
    for i in range(n):
        params = {"lab_calibration": {"clinic": f"c{i}", "trial_ids": ["t"]}} if i % 3 == 0 else {}
        mv = store.models.register("gait", f"pig-{i}".encode(), marker_model="plug-in-gait-39", params=params)
        if i % 5 == 0 or i % 7 == 0:
            with store.engine.begin() as conn:
                conn.execute(
                    evaluations.insert().values(
                        motion="gait",
                        version=mv.version,
                        production_version=1,
                        validation={},
                        candidate_metrics={},
                        production_metrics={},
                        passed=i % 5 != 0,
                        rule="bench",
                        forced=False,
                        by="bench",
                        created=utcnow(),
                    )
                )
        explicit = mv.version if not params else explicit
    return explicit


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--versions", type=int, default=60)
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--postgres", action="store_true")
    a = ap.parse_args()
    with contextlib.ExitStack() as stack:
        if a.postgres:
            from tests.support.store_schema import postgres_schema

            url = stack.enter_context(postgres_schema())
        else:
            url = f"sqlite:///{stack.enter_context(tempfile.TemporaryDirectory())}/store.db"
        store = open_store(url, install_default=False)
        explicit = _fill(store, a.versions)
        series = {
            "production hit": ("helen-hayes-15", "production"),
            "fallback": ("plug-in-gait-39", "production"),
            "explicit version": ("plug-in-gait-39", str(explicit)),
        }
        times: dict[str, list[float]] = {k: [] for k in series}
        picked = {k: store.models.resolve_for("gait", *v).version for k, v in series.items()}
        for _ in range(a.calls):
            for k, (mm, ref) in series.items():
                t = time.perf_counter()
                store.models.resolve_for("gait", mm, ref)
                times[k].append(time.perf_counter() - t)
        store.engine.dispose()
    print(
        f"backend {'postgres' if a.postgres else 'sqlite'}, {a.versions + 1} versions, {a.calls} calls "
        f"each; {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.2f}"
    )
    for k, ts in times.items():
        ms = sorted(t * 1e3 for t in ts)
        print(
            f"{k:17s} v{picked[k]:<3d} median {statistics.median(ms):.2f} ms  "
            f"p95 {ms[int(0.95 * len(ms))]:.2f} ms"
        )


if __name__ == "__main__":
    main()
