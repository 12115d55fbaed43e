"""What picking a model by marker model costs a gRPC ``LabelFrame`` call, on loopback, with real frames.

    python benchmarks/bench_marker_model.py --unary 2000

A model store (SQLite, in a temporary folder) holds the shipped gait model (Helen Hayes, production,
version 1) and a fast Plug-in Gait lower-body model (version 2) trained on two walkNorm training subjects.
``mocaplabel rpc --store`` serves it; one client then times, one request at a time, interleaved round-robin
so that a burst of load on the shared machine hits every series alike:

- ``production``: no ``marker_model`` (the path every client took before);
- ``helen-hayes-15``: ``marker_model`` naming production's marker model (the lookup, then production);
- ``plug-in-gait-lower-16``: the unpromoted version 2 (the lookup, then a pinned version).

Frames: complete frames of each marker model's markers from NP1002a12 (a training subject's other trial),
shuffled. Which labels come out is tested in tests/rpc/test_rpc_marker_model.py; this measures time only.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.rpc.client import Labeller, cloud_pb  # noqa: E402
from services.rpc.process import ServerProcess  # noqa: E402
from services.rpc.stubs import pb2  # noqa: E402

MOTION = "gait"
LOWER = "plug-in-gait-lower-16"
TRAIN = ("walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d")
FRAMES_OF = "walkNorm_NP1002a12.c3d"


def _clouds(data: Path, marker_model: str, n: int = 200) -> tuple[list[np.ndarray], int]:
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    pts, vertical = load_marker_model(marker_model).extract(read_trial(data / "gait-walknorm" / FRAMES_OF))
    full = pts[np.isfinite(pts).all(axis=(1, 2))][:n]
    rng = np.random.default_rng(0)
    return [f[rng.permutation(len(f))] for f in full], int(vertical)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--unary", type=int, default=2000, help="timed calls per series")
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = ap.parse_args()

    from mocaplabel import model_io
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model
    from mocaplabel.training import TrainConfig, train
    from models_store import open_store

    tmp = Path(tempfile.mkdtemp(prefix="bench-marker-model-"))
    url = f"sqlite:///{tmp / 'store.db'}"
    store = open_store(url)  # installs the shipped gait model as production
    lower = train([read_trial(args.data / "gait-walknorm" / n) for n in TRAIN], load_marker_model(LOWER),
                  TrainConfig.fast())
    store.models.register(MOTION, model_io.dumps(lower), marker_model=LOWER)
    hh_clouds, axis = _clouds(args.data, "helen-hayes-15")
    low_clouds, _ = _clouds(args.data, LOWER)
    series = {"production": ("", hh_clouds), "helen-hayes-15": ("helen-hayes-15", hh_clouds),
              LOWER: (LOWER, low_clouds)}
    with ServerProcess(["--store", url]) as srv, Labeller(srv.target, api_key=srv.key) as client:
        call = client.stub.LabelFrame
        reqs = {name: [pb2.LabelFrameRequest(motion=MOTION, marker_model=mm, cloud=cloud_pb(c, axis))
                       for c in clouds] for name, (mm, clouds) in series.items()}
        versions = {name: call(r[0]).model.version for name, r in reqs.items()}
        for i in range(args.warmup):
            for r in reqs.values():
                call(r[i % len(r)])
        lat = {name: np.empty(args.unary) for name in series}
        clock = time.perf_counter
        for i in range(args.unary):
            for name, r in reqs.items():
                t0 = clock()
                call(r[i % len(r)])
                lat[name][i] = clock() - t0
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{platform.node()}, {os.cpu_count()} cores, load average {load} after the run; {args.unary} calls "
          "per series, interleaved\n")
    print("| marker_model | version | p50 ms | p99 ms | p99.9 ms |")
    print("|---|---|---|---|---|")
    for name, v in lat.items():
        ms = v * 1e3
        p50, p99, p999 = np.percentile(ms, [50, 99, 99.9])
        print(f"| {name if series[name][0] else '(none)'} | {versions[name]} | {p50:.3f} | {p99:.3f} | "
              f"{p999:.3f} |")


if __name__ == "__main__":
    main()
