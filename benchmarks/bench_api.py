"""End-to-end latency of the REST API on loopback, with a real gait trial and real frames.

    python benchmarks/bench_api.py                 # PostgreSQL + Redis of this machine
    python benchmarks/bench_api.py --embedded      # `mocaplabel serve` defaults: SQLite + SQLAlchemy broker

It starts the stack of ``tests.support.api_stack.ApiStack`` (uvicorn on a free port and one Celery worker
process, concurrency 1, on a fresh database and queues), then measures:

- trial round trip: the bundled 300-frame walkNorm trial (``services/api/samples/gait-sample.c3d``,
  150 Hz, Plug-in Gait, analogs + force plates) uploaded with ``POST /v1/trials``, its job polled every
  10 ms, the labelled C3D downloaded: wall time from the first byte sent to the last byte received, with
  the worker's own share (job started → finished, from the job record);
- ``POST /v1/label`` with one frame, one request at a time from one keep-alive client: p50/p99/max.
  Frames are walkNorm_NP1022a05's model markers with 4 hidden and 2 ghosts added per frame
  (``mocaplabel.corruption.corrupt``), shuffled: the thesis' test protocol.

One warm-up of each is not counted (model load, JIT compilation).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.api.demo import DEFAULT_SAMPLE  # noqa: E402
from tests.support.api_stack import ApiStack  # noqa: E402

# The subject the bundled sample comes from, held out of the project's training split.
FRAMES_FROM = ROOT.parent / "shared" / "data" / "gait-walknorm" / "walkNorm_NP1022a05.c3d"


def percentiles(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1000.0
    return {
        "n": len(xs),
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "min_ms": float(a.min()),
        "max_ms": float(a.max()),
    }


def trial_round_trip(stack: ApiStack, path: Path) -> tuple[float, float]:
    """(wall seconds upload→download, worker seconds started→finished)."""
    t0 = time.perf_counter()
    r = stack.upload(path)
    r.raise_for_status()
    loc = r.headers["Location"]
    while True:
        job = stack.client.get(loc).json()
        if job["status"] in ("succeeded", "failed"):
            break
        time.sleep(0.01)
    if job["status"] != "succeeded":
        raise RuntimeError(f"labelling failed: {job['error']}")
    data = stack.client.get(job["links"]["labelled_c3d"]).content
    wall = time.perf_counter() - t0
    assert data[1] == 0x50
    rec = stack.store.jobs.get(job["id"])
    return wall, (rec.finished - rec.started).total_seconds()


def test_frames(stack: ApiStack, path: Path, n: int) -> tuple[list[list[list[float]]], int]:
    from mocaplabel.corruption import corrupt
    from mocaplabel.io import read_trial

    _mv, model = stack.store.models.load("gait")
    pts, vertical = model.marker_model.extract(read_trial(path))
    full = pts[np.isfinite(pts).all(axis=(1, 2))]
    frames = np.concatenate([full] * int(np.ceil(n / max(1, len(full)))))[:n]
    clouds = corrupt(frames, np.random.default_rng(7), n_occluded=4, n_ghosts=2)
    return [clouds.frame(f).tolist() for f in range(clouds.n_frames)], int(vertical)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--embedded", action="store_true", help="SQLite store + SQLAlchemy broker instead")
    ap.add_argument("--trial", type=Path, default=DEFAULT_SAMPLE)
    ap.add_argument(
        "--frames-from",
        type=Path,
        default=FRAMES_FROM,
        help="labelled trial whose model markers make the POST /v1/label frames",
    )
    ap.add_argument("--runs", type=int, default=10, help="trial round trips")
    ap.add_argument("--label-requests", type=int, default=1000)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()

    with (
        tempfile.TemporaryDirectory(prefix="bench-api-") as tmp,
        ApiStack(Path(tmp), embedded=args.embedded) as st,
    ):
        trial_round_trip(st, args.trial)  # warm-up: model load in the worker
        walls, worker = [], []
        for _ in range(args.runs):
            w, k = trial_round_trip(st, args.trial)
            walls.append(w)
            worker.append(k)
        frames, vertical = test_frames(st, args.frames_from, args.label_requests + 20)
        lat = []
        for i, cloud in enumerate(frames):
            t0 = time.perf_counter()
            r = st.client.post(
                "/v1/label", json={"motion": "gait", "vertical_axis": vertical, "frames": [{"points": cloud}]}
            )
            dt = time.perf_counter() - t0
            r.raise_for_status()
            if i >= 20:
                lat.append(dt)
    results = {
        "when": datetime.now().isoformat(timespec="seconds"),
        "machine": f"{platform.machine()} {platform.processor() or ''} cores={__import__('os').cpu_count()}",
        "backend": "embedded SQLite + sqla broker" if args.embedded else "PostgreSQL + Redis",
        "trial": args.trial.name,
        "trial_round_trip": percentiles(walls),
        "worker_share": percentiles(worker),
        "label_single_frame": percentiles(lat),
    }
    rt, lf = results["trial_round_trip"], results["label_single_frame"]
    print(f"## REST API ({results['backend']}, {results['machine']})")
    print(
        f"- trial upload → labelled C3D downloaded ({args.trial.name}, {rt['n']} runs): "
        f"p50 {rt['p50_ms']:.0f} ms, min {rt['min_ms']:.0f}, max {rt['max_ms']:.0f} "
        f"(worker job {results['worker_share']['p50_ms']:.0f} ms p50)"
    )
    print(
        f"- POST /v1/label, 1 frame ({lf['n']} requests): p50 {lf['p50_ms']:.2f} ms, "
        f"p99 {lf['p99_ms']:.2f} ms, max {lf['max_ms']:.1f} ms"
    )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
