"""Latency and throughput of the gRPC labeller on loopback, with real gait frames.

    python benchmarks/bench_rpc.py                     # every engine, results as markdown on stdout
    python benchmarks/bench_rpc.py --engines inline --unary 5000 --frames 6000 --run-queue

For each engine it starts ``mocaplabel rpc`` as a child process on a free port (``--target`` measures a
server that is already running instead), then measures:

- unary ``LabelFrame`` latency p50/p99/p99.9, one request at a time from one client;
- one ``StreamLabels`` stream, as fast as it goes: frames/s, and that every label equals the in-process
  labelling of the same frame by the same model (what ``mocaplabel label`` computes);
- 4 concurrent streams: frames/s per stream and in total, and the server's event-loop lag meanwhile;
- with ``--run-queue``, a second unary series that also reads how long the client thread, the server's
  event-loop thread and the workers sat runnable waiting for a core during each call (what the tail of
  a shared 2-core machine is made of); ``--pin`` puts the server on the last core and the client on the
  first, a separate configuration, not the default one.

Frames are a held-out walkNorm trial run through the thesis' test protocol: 4 markers hidden and 2 ghosts
added per frame (``mocaplabel.corruption.corrupt``), shuffled.

    python benchmarks/bench_rpc.py --full-body [--full-rate 250 --seconds 4 --full-trial NAME]

``--full-body`` (issue 15: a stream of a full-body capture at 250 Hz keeps up, no frame later than 20 ms)
measures something else: a model store with the shipped gait models (SQLite, temporary), ``mocaplabel rpc
--store`` serving it, and one ``StreamLabels`` stream per marker model (``plug-in-gait-39``, and
``helen-hayes-15`` for comparison) sending a walkNorm capture as the capture system hands it over (every
physical marker of each frame, anonymous and shuffled: 60-80 points) at the capture rate. Each frame's
latency runs from the moment the capture would have produced it (the stream's start + index / rate), not
from when the client got to send it, so a server that falls behind shows its whole backlog. Each marker
model is streamed adapted (the default: adapt_subject unset) and frame by frame (adapt_subject false).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import platform
import signal
import sys
import tempfile
import threading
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


def real_frames(
    trial_path: Path, model, n_frames: int, occluded: int = 4, ghosts: int = 2, seed: int = 7
) -> tuple[list[np.ndarray], int]:
    """Clouds of a real trial with ``occluded`` markers hidden and ``ghosts`` added per frame, file axes."""
    from mocaplabel.corruption import corrupt
    from mocaplabel.io import read_trial

    trial = read_trial(trial_path)
    pts, vertical = model.marker_model.extract(trial)
    full = pts[np.isfinite(pts).all(axis=(1, 2))]
    reps = int(np.ceil(n_frames / max(1, len(full))))
    frames = np.concatenate([full] * reps)[:n_frames]
    clouds = corrupt(frames, np.random.default_rng(seed), n_occluded=occluded, n_ghosts=ghosts)
    return [clouds.frame(f) for f in range(clouds.n_frames)], int(vertical)


TRAIN_TRIALS = ("walkNorm_NP1002a07.c3d", "walkNorm_NP1003a09.c3d")


def load_model(path: Path | None, data: Path):
    """The given model file, else the shipped gait model, else one trained now (TrainConfig.fast())."""
    from mocaplabel import model_io

    shipped = ROOT / "mocaplabel" / "data" / "gait-helen-hayes-15.model"
    if path is None and shipped.exists():
        path = shipped
    if path is not None:
        return model_io.load(path), path
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model
    from mocaplabel.training import TrainConfig, train

    trials = [read_trial(data / "gait-walknorm" / name) for name in TRAIN_TRIALS]
    model = train(trials, load_marker_model("helen-hayes-15"), TrainConfig.fast())
    path = Path(tempfile.mkdtemp(prefix="bench-rpc-")) / "fast.model"
    path.write_bytes(model_io.dumps(model))
    return model, path


def held_out_trial(model, data: Path) -> str:
    from mocaplabel.dataset import subject_id
    from mocaplabel.trial import Trial

    seen = set(model.meta.get("training", {}).get("subjects", []))
    for path in sorted((data / "gait-walknorm").glob("*.c3d")):
        stub = Trial((), np.zeros((0, 0, 3)), rate=1.0, source=str(path))
        if subject_id(stub) not in seen:
            return path.name
    raise SystemExit("every walkNorm subject was used to train this model; pass --trial")


# -- measurements ------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _warm_unary(target: str, clouds: list[np.ndarray], axis: int, n: int, warmup: int):
    """The stub's LabelFrame after ``warmup`` calls on one channel, and the ``n`` requests to time."""
    with Labeller(target) as labeller:
        labeller.wait_ready()
        reqs = [
            pb2.LabelFrameRequest(motion=MOTION, cloud=cloud_pb(clouds[i % len(clouds)], axis))
            for i in range(n + warmup)
        ]
        call = labeller.stub.LabelFrame
        for req in reqs[:warmup]:
            call(req)
        yield call, reqs[warmup:]


def measure_unary(target: str, clouds: list[np.ndarray], axis: int, n: int, warmup: int = 300) -> np.ndarray:
    with _warm_unary(target, clouds, axis, n, warmup) as (call, reqs):
        lat = np.empty(n)
        clock = time.perf_counter
        for i, req in enumerate(reqs):
            t0 = clock()
            call(req)
            lat[i] = clock() - t0
    return lat * 1e3


def _critical_threads(server_pid: int) -> list[Path]:
    """schedstat files of the threads every unary call needs in turn: this client thread, the server's
    event-loop thread and the main thread of each worker process (engine=process)."""
    workers = Path(f"/proc/{server_pid}/task/{server_pid}/children").read_text().split()
    return [
        Path(f"/proc/{os.getpid()}/task/{threading.get_native_id()}/schedstat"),
        Path(f"/proc/{server_pid}/task/{server_pid}/schedstat"),
        *(Path(f"/proc/{w}/task/{w}/schedstat") for w in workers),
    ]


def _run_delay_ns(files: list[Path]) -> int:
    total = 0
    for f in files:
        try:
            total += int(f.read_text().split()[1])  # on-cpu ns, run-queue wait ns, timeslices
        except (FileNotFoundError, ProcessLookupError):
            continue
    return total


def measure_unary_waits(
    target: str, server_pid: int, clouds: list[np.ndarray], axis: int, n: int, warmup: int = 300
) -> tuple[np.ndarray, np.ndarray]:
    """Unary latency and, per call, how long the threads that must run in turn for it sat runnable waiting
    for a core (Linux schedstat ``run_delay``). A lower bound of the call's scheduling delay: grpc's own
    I/O threads in both processes wait too and are left out, since they may wait at the same time.

    The counters are read just before and just after each timed call, outside the timed part."""
    with _warm_unary(target, clouds, axis, n, warmup) as (call, reqs):
        files = _critical_threads(server_pid)
        lat, wait = np.empty(n), np.empty(n)
        clock = time.perf_counter
        for i, req in enumerate(reqs):
            before = _run_delay_ns(files)
            t0 = clock()
            call(req)
            lat[i] = clock() - t0
            wait[i] = _run_delay_ns(files) - before
    return lat * 1e3, wait / 1e6


def wait_summary(lat: np.ndarray, wait: np.ndarray, budget_ms: float = 2.0) -> dict:
    """How many calls missed ``budget_ms``, and how many of those only because a thread waited for a core."""
    slow = lat > budget_ms
    return {
        "calls": int(lat.size),
        "over_budget": int(slow.sum()),
        # a slow call whose latency less its run-queue wait fits the budget was slow only for want of a core
        "slow_for_want_of_a_core": int((lat[slow] - wait[slow] <= budget_ms).sum()),
        "wait_ms": _pcts(wait),
        "latency_less_wait_ms": _pcts(np.maximum(lat - wait, 0.0)),
    }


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


def _key_metadata() -> tuple[tuple[str, str], ...]:
    """The API key of the server under test, as call metadata (raw aio stubs do not go through Labeller)."""
    return (("authorization", f"Bearer {os.environ['MOCAPLABEL_API_KEY']}"),)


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
            async for resp in stub.StreamLabels(iter(reqs), metadata=_key_metadata()):
                assert resp.frame_index == n, "stream out of order"
                n += 1
            return n / (time.perf_counter() - t0)

        return list(await asyncio.gather(*(one() for _ in range(k))))


def measure_concurrent(target: str, clouds: list[np.ndarray], axis: int, k: int) -> list[float]:
    return asyncio.run(_streams(target, clouds, axis, k))


async def _paced(target: str, clouds: list[np.ndarray], axis: int, k: int, rate: float) -> np.ndarray:
    """k streams each sending at ``rate`` frames/s (capture systems); each frame's latency, send to answer."""
    reqs = [
        pb2.StreamLabelsRequest(frame_index=i, cloud=cloud_pb(c, axis), motion=MOTION if i == 0 else "")
        for i, c in enumerate(clouds)
    ]
    lat: list[float] = []
    async with grpc.aio.insecure_channel(target) as channel:
        stub = pb2_grpc.LabellingServiceStub(channel)

        async def one(offset: float) -> None:
            sent = np.zeros(len(reqs))
            clock = time.perf_counter

            async def gen():
                t0 = clock() + offset
                for i, req in enumerate(reqs):
                    await asyncio.sleep(max(0.0, t0 + i / rate - clock()))
                    sent[i] = clock()
                    yield req

            async for resp in stub.StreamLabels(gen(), metadata=_key_metadata()):
                lat.append(clock() - sent[resp.frame_index])

        await asyncio.gather(*(one(j / (rate * k)) for j in range(k)))
    return np.asarray(lat) * 1e3


def measure_paced(target: str, clouds: list[np.ndarray], axis: int, k: int, rate: float) -> np.ndarray:
    return asyncio.run(_paced(target, clouds, axis, k, rate))


def server_cpu_s(pid: int) -> float:
    """CPU seconds used so far by the server process and its workers (Linux /proc)."""
    total = 0
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    for p in (pid, *map(int, children)):
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except FileNotFoundError:
            continue
        total += int(fields[11]) + int(fields[12])  # utime + stime
    return total / os.sysconf("SC_CLK_TCK")


def _pcts(values: np.ndarray) -> dict:
    p = np.percentile(values, [50, 99, 99.9]).round(3).tolist()
    return dict(zip(("p50", "p99", "p99.9"), p, strict=True))


def _lag_of_phase(srv: ServerProcess, lag_file: Path) -> dict:
    os.kill(srv.proc.pid, signal.SIGUSR1)
    time.sleep(0.3)
    lag = json.loads(lag_file.read_text())
    return {k: round(v, 3) for k, v in lag.items() if k.startswith("lag_ms")}


def local_labels(model, clouds: list[np.ndarray], axis: int) -> np.ndarray:
    """(T, n_markers) candidate of each marker, by ``Labeller.label_trial`` (what ``mocaplabel label`` runs)
    on a trial whose channels are the candidates of each frame, NaN-padded at the end."""
    from mocaplabel.labelling import Labeller as CoreLabeller
    from mocaplabel.labelling import LabellingOptions
    from mocaplabel.trial import Trial

    width = max(len(c) for c in clouds)
    points = np.full((len(clouds), width, 3), np.nan)
    for t, cloud in enumerate(clouds):
        points[t, : len(cloud)] = cloud
    trial = Trial(tuple(f"C{i}" for i in range(width)), points, rate=250.0, vertical_axis=axis)
    return CoreLabeller(model, LabellingOptions(adapt_subject=False)).label_trial(trial).assignment


# -- full-body stream at the capture rate (--full-body) ------------------------------------------------------


def full_capture_clouds(path: Path) -> tuple[list[np.ndarray], int]:
    """Each frame's physical markers (``markers.auto.physical_markers``: no model outputs, no computed
    points) that the capture saw, shuffled: what a capture system streams of a full-body trial."""
    from mocaplabel.io import read_trial
    from mocaplabel.markers.auto import physical_markers

    trial = read_trial(path)
    pts = trial.points[:, [trial.labels.index(m) for m in physical_markers(trial)]]
    rng = np.random.default_rng(0)
    clouds = []
    for frame in pts:
        seen = frame[np.isfinite(frame).all(axis=1)]
        if len(seen):
            clouds.append(seen[rng.permutation(len(seen))])
    return clouds, int(trial.vertical_axis)


async def _capture_stream(target: str, clouds: list[np.ndarray], axis: int, rate: float, marker_model: str,
                          adapt: bool | None) -> dict:
    """One stream sending ``clouds`` at ``rate`` frames/s; latency of each answer from its frame's capture
    time, and the model the server pinned."""
    first = {"motion": MOTION, "marker_model": marker_model}
    if adapt is not None:
        first["adapt_subject"] = adapt
    reqs = [pb2.StreamLabelsRequest(frame_index=i, cloud=cloud_pb(c, axis), **(first if i == 0 else {}))
            for i, c in enumerate(clouds)]
    lat = np.full(len(reqs), np.nan)
    labelled = 0
    adapted = 0
    info = None
    clock = time.perf_counter
    async with grpc.aio.insecure_channel(target) as channel:
        stub = pb2_grpc.LabellingServiceStub(channel)
        t0 = clock() + 0.05

        async def gen():
            for i, req in enumerate(reqs):
                await asyncio.sleep(max(0.0, t0 + i / rate - clock()))
                yield req

        async for resp in stub.StreamLabels(gen(), metadata=_key_metadata()):
            lat[resp.frame_index] = clock() - (t0 + resp.frame_index / rate)
            labelled += sum(c >= 0 for c in resp.labels.marker_candidate)
            adapted += resp.adapted
            if resp.HasField("model"):
                info = (resp.model.version, resp.model.marker_model, len(resp.labels.marker_candidate))
        span = clock() - t0
    ms = lat * 1e3
    return {
        "frames": len(reqs),
        "points_per_frame": float(np.mean([len(c) for c in clouds])),
        "version": info[0] if info else None,
        "marker_model": info[1] if info else None,
        "model_markers": info[2] if info else None,
        "labelled_per_frame": labelled / len(reqs),
        "adapted_frames": adapted,
        "median_ms": round(float(np.median(ms)), 2),
        "p95_ms": round(float(np.percentile(ms, 95)), 2),
        "p99_ms": round(float(np.percentile(ms, 99)), 2),
        "max_ms": round(float(np.max(ms)), 2),
        "later_than_20ms": int((ms > 20.0).sum()),
        "answered_fps": round(len(reqs) / span, 1),
    }


def full_body(args) -> None:
    """The ``--full-body`` measurement (module docstring): prints one markdown row per stream."""
    from models_store import open_store

    path = args.data / "gait-walknorm" / args.full_trial
    clouds, axis = full_capture_clouds(path)
    n = int(args.seconds * args.full_rate)
    frames = (clouds * int(np.ceil(n / len(clouds))))[:n]
    tmp = Path(tempfile.mkdtemp(prefix="bench-rpc-full-"))
    url = f"sqlite:///{tmp / 'store.db'}"
    open_store(url)  # installs the shipped gait models
    load0 = os.getloadavg()
    rows = []
    with ServerProcess(["--store", url]) as srv:
        os.environ["MOCAPLABEL_API_KEY"] = srv.key
        for marker_model in args.full_marker_models.split(","):
            for adapt in (None, False):
                # warm-up: the model loaded, the kernels compiled, the worker pool started (not timed)
                asyncio.run(_capture_stream(srv.target, frames[:50], axis, 1e6, marker_model, adapt))
                cpu0 = server_cpu_s(srv.proc.pid)
                r = asyncio.run(_capture_stream(srv.target, frames, axis, args.full_rate, marker_model,
                                                adapt))
                r["server_cpu_s"] = round(server_cpu_s(srv.proc.pid) - cpu0, 2)
                r["adapt_subject"] = "unset (adapts)" if adapt is None else "false"
                rows.append(r)
                print(json.dumps(r), file=sys.stderr)
    load1 = os.getloadavg()
    print(f"trial {path.name}: {len(clouds)} frames, {np.mean([len(c) for c in clouds]):.1f} points a frame "
          f"(min {min(len(c) for c in clouds)}, max {max(len(c) for c in clouds)}), sent at "
          f"{args.full_rate:g} Hz for {n} frames; {os.cpu_count()} cores, 1-min load {load0[0]:.1f} before, "
          f"{load1[0]:.1f} after; Python {platform.python_version()}, grpcio {grpc.__version__}\n")
    print("| marker model (version) | adapt_subject | points a frame | labelled a frame | median / p95 / "
          "p99 / max latency, ms | frames later than 20 ms | answered frames/s | server CPU, s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['marker_model']} (v{r['version']}) | {r['adapt_subject']} | "
              f"{r['points_per_frame']:.1f} | {r['labelled_per_frame']:.1f} of {r['model_markers']} | "
              f"{r['median_ms']} / {r['p95_ms']} / {r['p99_ms']} / {r['max_ms']} | "
              f"{r['later_than_20ms']} of {r['frames']} | "
              f"{r['answered_fps']} | {r['server_cpu_s']} |")


# -- driver ------------------------------------------------------------------------------------------------


def pin(server_pid: int) -> None:
    """Server (every thread, and its workers) on the last core, this client on the first (``--pin``)."""
    last = {os.cpu_count() - 1}
    workers = Path(f"/proc/{server_pid}/task/{server_pid}/children").read_text().split()
    for pid in [server_pid, *map(int, workers)]:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
                os.sched_setaffinity(int(tid), last)
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(ProcessLookupError):
            os.sched_setaffinity(int(tid), {0})


def run_engine(args, engine: str, model_dir: Path, clouds, axis, expected) -> dict:
    lag_file = Path(tempfile.mkdtemp(prefix="bench-rpc-")) / "lag.json"
    server_args = ["--models-dir", str(model_dir), "--engine", engine]
    if args.workers:
        server_args += ["--workers", str(args.workers)]
    with ServerProcess(server_args) as srv:  # no lag monitor here: its 1 ms wake-ups would cost latency
        os.environ["MOCAPLABEL_API_KEY"] = srv.key  # what Labeller and _key_metadata send
        if args.pin:
            pin(srv.proc.pid)
        cpu0 = server_cpu_s(srv.proc.pid)
        unary = measure_unary(srv.target, clouds, axis, args.unary)
        cpu1 = server_cpu_s(srv.proc.pid)
        fps, out = measure_stream(srv.target, clouds, axis)
        cpu2 = server_cpu_s(srv.proc.pid)
        # warm-up calls are counted too: they are few, and the server did work for them
        unary_cpu_us = 1e6 * (cpu1 - cpu0) / (args.unary + 300)
        stream_cpu_us = 1e6 * (cpu2 - cpu1) / (len(out) + 200)
        same = sum(
            np.array_equal(np.asarray(r.labels.marker_candidate), e)
            for r, e in zip(out, expected, strict=True)
        )
        in_order = all(r.frame_index == i for i, r in enumerate(out))
        waits = None
        if args.run_queue:
            waits = wait_summary(*measure_unary_waits(srv.target, srv.proc.pid, clouds, axis, args.unary))
    with ServerProcess([*server_args, "--lag-report", str(lag_file)]) as srv:
        os.environ["MOCAPLABEL_API_KEY"] = srv.key
        if args.pin:
            pin(srv.proc.pid)
        _lag_of_phase(srv, lag_file)  # discard the lag of start-up
        per_stream = measure_concurrent(srv.target, clouds[: args.frames // 2], axis, args.streams)
        lag_flat_out = _lag_of_phase(srv, lag_file)
        n_paced = int(args.paced_seconds * args.rate)
        paced = measure_paced(srv.target, clouds[:n_paced], axis, args.streams, args.rate)
        lag_paced = _lag_of_phase(srv, lag_file)
    counters = json.loads(lag_file.read_text())
    result = {
        "engine": engine,
        "unary_ms": _pcts(unary),
        "unary_server_cpu_us": round(unary_cpu_us),
        "stream_fps": round(fps),
        "stream_server_cpu_us": round(stream_cpu_us),
        "stream_identical": same,
        "stream_frames": len(out),
        "stream_in_order": in_order,
        "concurrent_fps_per_stream": [round(x) for x in per_stream],
        "concurrent_fps_total": round(sum(per_stream)),
        "lag_ms_flat_out": lag_flat_out,
        "paced_latency_ms": _pcts(paced),
        "lag_ms_paced": lag_paced,
        "load": os.getloadavg()[0],
    }
    if waits is not None:
        result["unary_run_queue"] = waits
    if "inline_frames" in counters:  # engine=inline: where the frames of the streaming phases went
        result["frames_on_loop"] = counters["inline_frames"]
        result["frames_to_workers"] = counters["fallback_frames"]
    return result


def _median(values) -> float | int:
    m = float(np.median(values))
    return round(m) if all(isinstance(v, int) for v in values) else round(m, 3)


def median_of_runs(runs: list[dict]) -> dict:
    """Median of every number over repeated runs (element-wise for lists); counts of identical frames add."""
    first = runs[0]
    out: dict = {}
    for key, value in first.items():
        values = [r[key] for r in runs]
        if key in ("stream_identical", "stream_frames"):
            out[key] = sum(values)
        elif key == "stream_in_order":
            out[key] = all(values)
        elif key == "load":
            out[key] = (min(values), max(values))
        elif isinstance(value, dict):
            out[key] = median_of_runs(values)
        elif isinstance(value, list):
            out[key] = [_median(col) for col in zip(*values, strict=True)]
        elif isinstance(value, int | float) and not isinstance(value, bool):
            out[key] = _median(values)
        else:
            out[key] = value
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--model",
        type=Path,
        default=None,
        help="model file [default: the shipped gait model, "
        "or one trained now with TrainConfig.fast() when none is shipped]",
    )
    ap.add_argument(
        "--data", type=Path, default=Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data"))
    )
    ap.add_argument(
        "--trial", default=None, help="walkNorm file [default: the first of a subject the model never saw]"
    )
    ap.add_argument("--occluded", type=int, default=4, help="markers hidden per frame")
    ap.add_argument("--ghosts", type=int, default=2, help="ghosts added per frame")
    ap.add_argument("--engines", default="inline,process,thread")
    ap.add_argument(
        "--pin", action="store_true", help="server on the last core, client on the first (taskset-like)"
    )
    ap.add_argument(
        "--run-queue",
        action="store_true",
        help="also measure, per unary call, the time client and server threads waited for a core",
    )
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--unary", type=int, default=5000, help="unary calls measured")
    ap.add_argument("--frames", type=int, default=6000, help="frames sent over one stream")
    ap.add_argument("--streams", type=int, default=4)
    ap.add_argument("--rate", type=float, default=100.0, help="frames/s of each paced stream")
    ap.add_argument("--paced-seconds", type=float, default=6.0)
    ap.add_argument("--repeat", type=int, default=3, help="runs per engine; the table shows medians")
    ap.add_argument("--json", type=Path, default=None, help="also write every run as JSON to this file")
    ap.add_argument("--full-body", action="store_true",
                    help="instead: stream a full-body capture at --full-rate through the shipped models")
    ap.add_argument("--full-trial", default="walkNorm_NP1005a05.c3d",
                    help="with --full-body: the walkNorm capture (default: a test subject's, held out of the "
                    "shipped models; timing only)")
    ap.add_argument("--full-rate", type=float, default=250.0, help="with --full-body: frames/s sent")
    ap.add_argument("--seconds", type=float, default=4.0, help="with --full-body: seconds of capture sent")
    ap.add_argument("--full-marker-models", default="plug-in-gait-39,helen-hayes-15",
                    help="with --full-body: the marker models streamed, one stream each")
    args = ap.parse_args()
    if args.full_body:
        full_body(args)
        return

    load_at_start = os.getloadavg()[0]
    model, model_path = load_model(args.model, args.data)
    trial = args.data / "gait-walknorm" / (args.trial or held_out_trial(model, args.data))
    clouds, axis = real_frames(trial, model, args.frames, args.occluded, args.ghosts)
    expected = local_labels(model, clouds, axis)
    from mocaplabel.labelling import Labeller as CoreLabeller

    labeller = CoreLabeller(model)
    t0 = time.perf_counter()
    for cloud in clouds[:1000]:
        labeller.label_frame(cloud, vertical_axis=axis)
    solver_ms = (time.perf_counter() - t0) / min(1000, len(clouds)) * 1e3
    labelled = float((expected >= 0).mean())

    model_dir = Path(tempfile.mkdtemp(prefix="bench-rpc-models-"))
    (model_dir / MOTION).mkdir()
    (model_dir / MOTION / "1.model").write_bytes(model_path.read_bytes())
    (model_dir / MOTION / "production").write_text("1")

    engines = args.engines.split(",")
    runs: dict[str, list[dict]] = {e: [] for e in engines}
    for _ in range(args.repeat):  # engines interleaved, so a burst of load elsewhere hits both alike
        for engine in engines:
            runs[engine].append(run_engine(args, engine, model_dir, clouds, axis, expected))
    results = [median_of_runs(runs[e]) for e in engines]
    meta = {
        "model": str(model_path.relative_to(ROOT) if model_path.is_relative_to(ROOT) else model_path),
        "trial": trial.name,
        "frames": len(clouds),
        "candidates_per_frame": float(np.mean([len(c) for c in clouds])),
        "solver_ms_in_process": round(solver_ms, 3),
        "markers_labelled": round(labelled, 3),
        "cpus": os.cpu_count(),
        "pinned": args.pin,
        "load_at_start": round(load_at_start, 2),
        "python": platform.python_version(),
        "grpc": grpc.__version__,
    }
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "medians": results, "runs": runs}, indent=2))
    print(
        f"model {meta['model']}, trial {meta['trial']} ({meta['frames']} frames, "
        f"{meta['candidates_per_frame']:.1f} candidates/frame: {args.occluded} occluded + "
        f"{args.ghosts} ghosts), "
        f"solver alone {meta['solver_ms_in_process']} ms/frame in-process labelling "
        f"{100 * meta['markers_labelled']:.0f}% of marker slots, {meta['cpus']} cores, "
        f"Python {meta['python']}, grpcio {meta['grpc']}\n"
    )
    k, hz = args.streams, f"{args.rate:g}"

    def trio(d: dict, a: str = "p50", b: str = "p99", c: str = "p99.9") -> str:
        return f"{d.get(a)} / {d.get(b)} / {d.get(c)}"

    rows = [
        ("unary LabelFrame latency p50 / p99 / p99.9, ms", lambda r: trio(r["unary_ms"])),
        ("  server CPU per request (main + workers), µs", lambda r: str(r["unary_server_cpu_us"])),
        (
            "  run-queue wait of client, event-loop and worker threads per call p50 / p99 / p99.9, ms",
            lambda r: trio(r["unary_run_queue"]["wait_ms"]) if "unary_run_queue" in r else "-",
        ),
        (
            "  latency less that wait p50 / p99 / p99.9, ms",
            lambda r: trio(r["unary_run_queue"]["latency_less_wait_ms"]) if "unary_run_queue" in r else "-",
        ),
        (
            "  calls over 2 ms (of which under 2 ms less that wait)",
            lambda r: (
                f"{r['unary_run_queue']['over_budget']} / {r['unary_run_queue']['calls']} "
                f"({r['unary_run_queue'].get('slow_for_want_of_a_core', 0)})"
                if "unary_run_queue" in r
                else "-"
            ),
        ),
        ("1 stream flat out, frames/s", lambda r: str(r["stream_fps"])),
        ("  server CPU per frame (main + workers), µs", lambda r: str(r["stream_server_cpu_us"])),
        (
            "1 stream: frames labelled identically to `mocaplabel.pipeline` (all runs)",
            lambda r: (
                f"{r['stream_identical']}/{r['stream_frames']}"
                + ("" if r["stream_in_order"] else " (ORDER!)")
            ),
        ),
        (
            f"{k} streams flat out, frames/s each (total)",
            lambda r: f"{', '.join(map(str, r['concurrent_fps_per_stream']))} ({r['concurrent_fps_total']})",
        ),
        (
            "  event-loop lag meanwhile p50 / p99 / max, ms",
            lambda r: trio(r["lag_ms_flat_out"], "lag_ms_p50", "lag_ms_p99", "lag_ms_max"),
        ),
        (
            f"{k} streams at {hz} Hz each: frame latency p50 / p99 / p99.9, ms",
            lambda r: trio(r["paced_latency_ms"]),
        ),
        (
            "  event-loop lag meanwhile p50 / p99 / max, ms",
            lambda r: trio(r["lag_ms_paced"], "lag_ms_p50", "lag_ms_p99", "lag_ms_max"),
        ),
        (
            "streaming phases: frames labelled on the event loop / by workers",
            lambda r: f"{r['frames_on_loop']} / {r['frames_to_workers']}" if "frames_on_loop" in r else "-",
        ),
        ("1-min load average after each run (min-max)", lambda r: f"{r['load'][0]:.1f}-{r['load'][1]:.1f}"),
    ]
    print(f"medians of {args.repeat} runs per engine\n")
    print("| | " + " | ".join(f"engine={r['engine']}" for r in results) + " |")
    print("|---|" + "---|" * len(results))
    for title, cell in rows:
        print(f"| {title} | " + " | ".join(cell(r) for r in results) + " |")


if __name__ == "__main__":
    main()
