"""Latency and throughput of the gRPC labeller on loopback, with real gait frames.

    python benchmarks/bench_rpc.py                     # both engines, results as markdown on stdout
    python benchmarks/bench_rpc.py --engines process --unary 5000 --frames 6000

For each engine it starts ``mocaplabel rpc`` as a child process on a free port (``--target`` measures a
server that is already running instead), then measures:

- unary ``LabelFrame`` latency p50/p99/p99.9, one request at a time from one client;
- one ``StreamLabels`` stream, as fast as it goes: frames/s, and that every label equals the in-process
  labelling of the same frame by the same model (what ``mocaplabel label`` computes);
- 4 concurrent streams: frames/s per stream and in total, and the server's event-loop lag meanwhile.

Frames are a held-out walkNorm trial run through the thesis' test protocol: 4 markers hidden and 2 ghosts
added per frame (``mocaplabel.corruption.corrupt``), shuffled.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import grpc  # noqa: E402

from services.rpc.client import Labeller, cloud_pb  # noqa: E402
from services.rpc.process import ServerProcess  # noqa: E402
from services.rpc.stubs import pb2, pb2_grpc  # noqa: E402

MOTION = "gait"


# -- frames and model ------------------------------------------------------------------------------------


def real_frames(trial_path: Path, model, n_frames: int, seed: int = 7) -> tuple[list[np.ndarray], int]:
    """Clouds of a real trial with 4 occlusions + 2 ghosts per frame, in the file's own axes."""
    from mocaplabel.corruption import corrupt
    from mocaplabel.io import read_trial

    trial = read_trial(trial_path)
    pts, vertical = model.marker_model.extract(trial)
    full = pts[np.isfinite(pts).all(axis=(1, 2))]
    reps = int(np.ceil(n_frames / max(1, len(full))))
    frames = np.concatenate([full] * reps)[:n_frames]
    clouds = corrupt(frames, np.random.default_rng(seed), n_occluded=4, n_ghosts=2)
    return [clouds.frame(f) for f in range(clouds.n_frames)], int(vertical)


def load_model(path: Path | None):
    from mocaplabel import model_io

    if path is None:
        path = ROOT / "mocaplabel" / "data" / "gait-default.model"
    return model_io.load(path), path


# -- measurements ------------------------------------------------------------------------------------------


def measure_unary(target: str, clouds: list[np.ndarray], axis: int, n: int, warmup: int = 300) -> np.ndarray:
    with Labeller(target) as labeller:
        labeller.wait_ready()
        reqs = [
            pb2.LabelFrameRequest(motion=MOTION, cloud=cloud_pb(clouds[i % len(clouds)], axis))
            for i in range(n + warmup)
        ]
        call = labeller.stub.LabelFrame
        for req in reqs[:warmup]:
            call(req)
        lat = np.empty(n)
        clock = time.perf_counter
        for i, req in enumerate(reqs[warmup:]):
            t0 = clock()
            call(req)
            lat[i] = clock() - t0
    return lat * 1e3


def measure_stream(target: str, clouds: list[np.ndarray], axis: int) -> tuple[float, list]:
    reqs = [
        pb2.StreamLabelsRequest(frame_index=i, cloud=cloud_pb(c, axis), motion=MOTION if i == 0 else "")
        for i, c in enumerate(clouds)
    ]
    with Labeller(target) as labeller:
        labeller.wait_ready()
        list(labeller.stub.StreamLabels(iter(reqs[:200])))  # warm the connection and the workers
        t0 = time.perf_counter()
        out = list(labeller.stub.StreamLabels(iter(reqs)))
        elapsed = time.perf_counter() - t0
    return len(out) / elapsed, out


async def _streams(target: str, clouds: list[np.ndarray], axis: int, k: int) -> list[float]:
    reqs = [
        pb2.StreamLabelsRequest(frame_index=i, cloud=cloud_pb(c, axis), motion=MOTION if i == 0 else "")
        for i, c in enumerate(clouds)
    ]
    async with grpc.aio.insecure_channel(target) as channel:
        stub = pb2_grpc.LabellingServiceStub(channel)

        async def one() -> float:
            t0 = time.perf_counter()
            n = 0
            async for resp in stub.StreamLabels(iter(reqs)):
                assert resp.frame_index == n, "stream out of order"
                n += 1
            return n / (time.perf_counter() - t0)

        return list(await asyncio.gather(*(one() for _ in range(k))))


def measure_concurrent(target: str, clouds: list[np.ndarray], axis: int, k: int) -> list[float]:
    return asyncio.run(_streams(target, clouds, axis, k))


def local_labels(model, clouds: list[np.ndarray], axis: int) -> list[np.ndarray]:
    """(m,) marker index per candidate, computed in this process by the same model."""
    return [model.label(c, vertical_axis=axis).marker_of_candidates(len(c)) for c in clouds]


# -- driver ------------------------------------------------------------------------------------------------


def run_engine(args, engine: str, model_dir: Path, clouds, axis, expected) -> dict:
    lag_file = Path(tempfile.mkdtemp(prefix="bench-rpc-")) / "lag.json"
    server_args = ["--models-dir", str(model_dir), "--engine", engine, "--lag-report", str(lag_file)]
    if args.workers:
        server_args += ["--workers", str(args.workers)]
    with ServerProcess(server_args) as srv:
        unary = measure_unary(srv.target, clouds, axis, args.unary)
        fps, out = measure_stream(srv.target, clouds, axis)
        same = sum(
            np.array_equal(np.asarray(r.labels.candidate_marker), e)
            for r, e in zip(out, expected, strict=True)
        )
        in_order = all(r.frame_index == i for i, r in enumerate(out))
        os.kill(srv.proc.pid, signal.SIGUSR1)  # lag so far is discarded: measure the concurrent phase only
        time.sleep(0.3)
        per_stream = measure_concurrent(srv.target, clouds[: args.frames // 2], axis, args.streams)
        os.kill(srv.proc.pid, signal.SIGUSR1)
        time.sleep(0.3)
        lag = json.loads(lag_file.read_text())
    return {
        "engine": engine,
        "unary_ms": dict(
            zip(("p50", "p99", "p99.9"), np.percentile(unary, [50, 99, 99.9]).round(3).tolist(), strict=True)
        ),
        "stream_fps": round(fps),
        "stream_identical": f"{same}/{len(out)}",
        "stream_in_order": in_order,
        "concurrent_fps_per_stream": [round(x) for x in per_stream],
        "concurrent_fps_total": round(sum(per_stream)),
        "lag_ms": {k: round(v, 3) for k, v in lag.items() if k.startswith("lag_ms")},
        "load_before": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=None, help="model file [default: the shipped gait model]")
    ap.add_argument(
        "--trial",
        type=Path,
        default=ROOT.parent / "shared" / "data" / "gait-walknorm" / "walkNorm_NP1027a18.c3d",
        help="a gait trial not used to train the model",
    )
    ap.add_argument("--engines", default="process,thread")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--unary", type=int, default=5000, help="unary calls measured")
    ap.add_argument("--frames", type=int, default=6000, help="frames sent over one stream")
    ap.add_argument("--streams", type=int, default=4)
    ap.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    args = ap.parse_args()

    model, model_path = load_model(args.model)
    clouds, axis = real_frames(args.trial, model, args.frames)
    expected = local_labels(model, clouds, axis)
    t0 = time.perf_counter()
    local_labels(model, clouds[:1000], axis)
    solver_ms = (time.perf_counter() - t0) / 1000 * 1e3

    model_dir = Path(tempfile.mkdtemp(prefix="bench-rpc-models-"))
    (model_dir / MOTION).mkdir()
    (model_dir / MOTION / "1.model").write_bytes(model_path.read_bytes())
    (model_dir / MOTION / "production").write_text("1")

    results = []
    for engine in args.engines.split(","):
        results.append(run_engine(args, engine, model_dir, clouds, axis, expected))
    meta = {
        "model": str(model_path.relative_to(ROOT) if model_path.is_relative_to(ROOT) else model_path),
        "trial": args.trial.name,
        "frames": len(clouds),
        "candidates_per_frame": float(np.mean([len(c) for c in clouds])),
        "solver_ms_in_process": round(solver_ms, 3),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "grpc": grpc.__version__,
    }
    if args.json:
        print(json.dumps({"meta": meta, "results": results}, indent=2))
        return
    print(
        f"model {meta['model']}, trial {meta['trial']} ({meta['frames']} frames, "
        f"{meta['candidates_per_frame']:.1f} candidates/frame: 4 occluded + 2 ghosts), "
        f"solver alone {meta['solver_ms_in_process']} ms/frame in-process, {meta['cpus']} cores, "
        f"Python {meta['python']}, grpcio {meta['grpc']}\n"
    )
    print(
        "| engine | unary p50 / p99 / p99.9 ms | 1 stream frames/s | identical to local | "
        f"{args.streams} streams frames/s each (total) | loop lag p50 / p99 / max ms | load avg |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in results:
        u, lag = r["unary_ms"], r["lag_ms"]
        print(
            f"| {r['engine']} | {u['p50']} / {u['p99']} / {u['p99.9']} | {r['stream_fps']} | "
            f"{r['stream_identical']} | {', '.join(map(str, r['concurrent_fps_per_stream']))} "
            f"({r['concurrent_fps_total']}) | {lag.get('lag_ms_p50')} / {lag.get('lag_ms_p99')} / "
            f"{lag.get('lag_ms_max')} | {r['load_before']:.1f} |"
        )


if __name__ == "__main__":
    main()
