"""Where the solver runs, so the server's event loop never does.

The solver is CPU bound and holds the GIL for most of a frame, so running it on the event loop's thread
(or in a thread beside it) stalls every other RPC of the process for that long. ``ProcessEngine`` runs it in
worker processes, each holding its own copy of the models, and talks to them over pipes with a few bytes
of header and the raw float64 cloud (no pickling per frame). ``ThreadEngine`` keeps everything in one
process; it exists for comparison (see BENCHMARKS.md) and for debugging. ``InlineEngine`` labels small frames
on the event loop itself, where a ~20 µs search costs less than the hop to a thread or process, and hands
every other frame to one of the other two.

Both engines share one contract: ``prepare(motion, version)`` loads a model wherever frames will be
labelled and returns its marker names; ``submit(key, cloud, axis)`` returns an awaitable of
``(assignment, confidence)``; ``release(key)`` frees the model.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import gc
import json
import logging
import multiprocessing as mp
import os
import signal
import struct
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from mocaplabel.errors import InvalidFrameError, MocapError, ModelFormatError

from .sources import ModelSource, UnknownMotionError, UnknownVersionError

log = logging.getLogger(__name__)

Result = tuple[np.ndarray, np.ndarray]  # assignment (n_markers,) int32, confidence (n_markers,) float32

# Requests to a worker: 1 byte op, then op-specific payload. Every request gets exactly one reply, in order.
_OP_LABEL, _OP_LOAD, _OP_RELEASE = 1, 2, 3
_LABEL_HEAD = struct.Struct("<BIIB")  # op, model key, number of candidates, vertical axis
# Replies: 1 byte status, then payload.
_OK, _BAD_FRAME, _FAILED, _NO_VERSION, _NO_MOTION, _BAD_MODEL = 0, 1, 2, 3, 4, 5


class WorkerLost(RuntimeError):
    """A labelling worker process died; its pending frames are failed and it is restarted."""


class LabelFailed(RuntimeError):
    """The solver raised something that is not the client's fault."""


class Engine(Protocol):
    async def start(self) -> None: ...
    async def prepare(self, key: int, motion: str, version: str) -> tuple[str, ...]: ...
    def submit(self, key: int, cloud: np.ndarray, vertical_axis: int) -> asyncio.Future[Result]: ...
    async def release(self, key: int) -> None: ...
    async def close(self) -> None: ...


def _warm(model) -> None:
    """Label one made-up cloud so compiled kernels are built before the first real frame arrives."""
    rng = np.random.default_rng(0)
    n = len(model.marker_model.markers)
    cloud = rng.normal(scale=(150.0, 150.0, 400.0), size=(n + 2, 3)) + np.array([0.0, 0.0, 900.0])
    with contextlib.suppress(Exception):  # a made-up cloud may be refused; compiling was the point
        model.label(cloud, vertical_axis=2)


def load_warm(source: ModelSource, motion: str, version: str):
    """A version's model with its kernels compiled, so its first frames do not wait for numba."""
    model = source.load(motion, version)
    _warm(model)
    return model


def _label(model, cloud: np.ndarray, vertical_axis: int) -> Result:
    labels = model.label(cloud, vertical_axis=vertical_axis)
    return (
        np.asarray(labels.assignment, dtype=np.int32),
        np.asarray(labels.confidence, dtype=np.float32),
    )


# -- in-process ------------------------------------------------------------------------------------


class ThreadEngine:
    """The solver in a thread pool of this process (shares the GIL with the event loop)."""

    def __init__(self, source: ModelSource, threads: int = 1) -> None:
        self._source = source
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="label")
        self._models: dict[int, object] = {}

    async def start(self) -> None:
        return None

    async def prepare(self, key: int, motion: str, version: str) -> tuple[str, ...]:
        model = await asyncio.to_thread(load_warm, self._source, motion, version)
        self._models[key] = model
        return tuple(model.marker_model.markers)

    def submit(self, key: int, cloud: np.ndarray, vertical_axis: int) -> asyncio.Future[Result]:
        return asyncio.get_running_loop().run_in_executor(
            self._pool, _label, self._models[key], cloud, vertical_axis
        )

    async def release(self, key: int) -> None:
        self._models.pop(key, None)

    async def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


# -- on the event loop, for small frames ------------------------------------------------------------


@dataclass(eq=False)
class _InlineModel:
    model: object
    max_candidates: int  # larger clouds go to the fallback engine; lowered when a size proves slow
    slow: collections.Counter = field(default_factory=collections.Counter)  # cloud size -> slow frames


class InlineEngine:
    """Small frames labelled on the event loop, the others by ``fallback`` (which loads every model too).

    Why: the solver needs ~20 µs for a typical frame, while handing it to a thread or a worker costs the
    loop more than that (futures, wake-ups, a pipe) and, on a busy machine, a wait for a core per hop.
    The loop is trusted only with frames whose search is small: at most ``extra_candidates`` more
    candidates than the model has markers. The node budget bounds the search of any cloud; should
    ``strikes`` frames of one size within the limit take more than ``max_ms`` of CPU each, clouds of that
    size and larger go to the fallback from then on, so a slow case blocks the loop a few times, not for
    every frame. A frame counts as slow only if labelling it again is slow too: a garbage collection, or
    interrupt handling charged to the loop's thread, makes one frame slow now and then.
    """

    def __init__(
        self,
        source: ModelSource,
        fallback: Engine,
        extra_candidates: int = 2,
        max_ms: float = 0.5,
        strikes: int = 3,
    ) -> None:
        self._source = source
        self._fallback = fallback
        self._extra = extra_candidates
        self._max_s = max_ms / 1e3
        self._strikes = strikes
        self._models: dict[int, _InlineModel] = {}
        self.inline_frames = 0
        self.fallback_frames = 0

    async def start(self) -> None:
        await self._fallback.start()

    async def prepare(self, key: int, motion: str, version: str) -> tuple[str, ...]:
        markers = await self._fallback.prepare(key, motion, version)
        try:
            model = await asyncio.to_thread(load_warm, self._source, motion, version)
        except BaseException:
            await self._fallback.release(key)
            raise
        self._models[key] = _InlineModel(model, len(markers) + self._extra)
        return markers

    def counters(self) -> dict[str, int]:
        """Frames labelled on the loop and handed to the fallback so far (for the lag report)."""
        return {"inline_frames": self.inline_frames, "fallback_frames": self.fallback_frames}

    def submit(self, key: int, cloud: np.ndarray, vertical_axis: int) -> asyncio.Future[Result]:
        entry = self._models.get(key)
        m = cloud.shape[0]
        if entry is None or m > entry.max_candidates:
            self.fallback_frames += 1
            return self._fallback.submit(key, cloud, vertical_axis)
        self.inline_frames += 1
        fut = asyncio.get_running_loop().create_future()
        t0 = time.thread_time()  # CPU time: a preemption on a busy machine is not the frame's cost
        try:
            fut.set_result(_label(entry.model, cloud, vertical_axis))
        except MocapError as exc:  # the user's input: its own status and message
            fut.set_exception(exc)
        except Exception:  # ours: the log gets the traceback, the client one line (as from a worker)
            log.exception("labelling on the event loop failed")
            fut.set_exception(LabelFailed("internal error in the labeller"))
        spent = time.thread_time() - t0
        if spent > self._max_s:
            # the search is deterministic: a slow cloud is as slow again, while a collection or network
            # interrupt handling charged to this thread (seen under load with 4 streams) is not
            t0 = time.thread_time()
            with contextlib.suppress(Exception):
                _label(entry.model, cloud, vertical_axis)
            spent = time.thread_time() - t0
        if spent > self._max_s:
            entry.slow[m] += 1
            if entry.slow[m] >= self._strikes:
                entry.max_candidates = m - 1
                log.warning(
                    "%d frames of %d candidates took over %.2f ms of solver time on the event loop (the "
                    "last %.2f ms); clouds of %d or more candidates of this model now go to the %s",
                    entry.slow[m],
                    m,
                    self._max_s * 1e3,
                    spent * 1e3,
                    m,
                    type(self._fallback).__name__,
                )
        return fut

    async def release(self, key: int) -> None:
        self._models.pop(key, None)
        await self._fallback.release(key)

    async def close(self) -> None:
        await self._fallback.close()


# -- worker processes ------------------------------------------------------------------------------


def _worker_main(conn, source: ModelSource) -> None:
    """Loop of one worker process: requests in, replies out, strictly in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's to handle; it closes our pipe
    models: dict[int, object] = {}
    while True:
        try:
            msg = conn.recv_bytes()
        except (EOFError, OSError):
            return
        op = msg[0]
        try:
            if op == _OP_LABEL:
                _, key, m, axis = _LABEL_HEAD.unpack_from(msg)
                cloud = np.frombuffer(msg, dtype="<f8", count=3 * m, offset=_LABEL_HEAD.size).reshape(m, 3)
                assignment, confidence = _label(models[key], cloud, axis)
                conn.send_bytes(
                    bytes((_OK,)) + assignment.astype("<i4").tobytes() + confidence.astype("<f4").tobytes()
                )
            elif op == _OP_LOAD:
                key, motion, version = json.loads(msg[1:])
                model = load_warm(source, motion, version)
                models[key] = model
                gc.unfreeze()  # so that models released since the last load can be collected
                gc.collect()
                gc.freeze()  # a model lives long: keep full collections (pauses) from walking it
                conn.send_bytes(bytes((_OK,)) + json.dumps(list(model.marker_model.markers)).encode())
            elif op == _OP_RELEASE:
                models.pop(struct.unpack_from("<I", msg, 1)[0], None)
                conn.send_bytes(bytes((_OK,)))
        except InvalidFrameError as exc:
            conn.send_bytes(bytes((_BAD_FRAME,)) + str(exc).encode())
        except UnknownVersionError as exc:
            conn.send_bytes(bytes((_NO_VERSION,)) + str(exc).encode())
        except UnknownMotionError as exc:
            conn.send_bytes(bytes((_NO_MOTION,)) + str(exc).encode())
        except ModelFormatError as exc:
            conn.send_bytes(bytes((_BAD_MODEL,)) + str(exc).encode())
        except Exception as exc:
            # the traceback goes to the worker's log, never over the wire to a client
            log.error("labelling worker failed:\n%s", traceback.format_exc())
            detail = str(exc) if isinstance(exc, MocapError) else "internal error in the labelling worker"
            conn.send_bytes(bytes((_FAILED,)) + f"{type(exc).__name__}: {detail}".encode())


@dataclass(eq=False)
class _Worker:
    process: mp.process.BaseProcess
    conn: object
    pending: collections.deque = field(default_factory=collections.deque)  # (future, decode)
    models: set = field(default_factory=set)
    loading: int = 0  # models being loaded; frames go elsewhere meanwhile when they can
    dead: bool = False


def _decode_label(msg: bytes) -> Result:
    n = (len(msg) - 1) // 8
    return (
        np.frombuffer(msg, dtype="<i4", count=n, offset=1),
        np.frombuffer(msg, dtype="<f4", count=n, offset=1 + 4 * n),
    )


class ProcessEngine:
    """The solver in ``workers`` processes started with ``spawn`` (never fork a process running gRPC).

    Frames go to the worker with the fewest pending requests, so one stream is pipelined across workers
    and its responses are put back in order by the caller. The event loop only packs and unpacks bytes.
    """

    def __init__(self, source: ModelSource, workers: int | None = None) -> None:
        self._source = source
        self._n = workers or max(1, (os.cpu_count() or 2) - 1)
        self._ctx = mp.get_context("spawn")
        self._workers: list[_Worker] = []
        self._specs: dict[int, tuple[str, str]] = {}  # key -> (motion, version), replayed on a restart
        self._loop: asyncio.AbstractEventLoop | None = None
        self._restarts: list[float] = []

    @property
    def n_workers(self) -> int:
        return self._n

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._workers = [self._spawn() for _ in range(self._n)]

    def _spawn(self) -> _Worker:
        ours, theirs = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=_worker_main, args=(theirs, self._source), daemon=True, name="label-worker"
        )
        proc.start()
        theirs.close()
        worker = _Worker(proc, ours)
        self._loop.add_reader(ours.fileno(), self._on_readable, worker)
        return worker

    def _on_readable(self, worker: _Worker) -> None:
        try:
            while worker.conn.poll():
                msg = worker.conn.recv_bytes()
                fut, decode = worker.pending.popleft()
                if fut.done():
                    continue
                status = msg[0]
                if status == _OK:
                    fut.set_result(decode(msg))
                elif status == _BAD_FRAME:
                    fut.set_exception(InvalidFrameError(msg[1:].decode()))
                elif status == _NO_VERSION:
                    fut.set_exception(UnknownVersionError(msg[1:].decode()))
                elif status == _NO_MOTION:
                    fut.set_exception(UnknownMotionError(msg[1:].decode()))
                elif status == _BAD_MODEL:
                    fut.set_exception(ModelFormatError(msg[1:].decode()))
                else:
                    fut.set_exception(LabelFailed(msg[1:].decode()))
        except (EOFError, OSError):
            self._lost(worker)

    def _lost(self, worker: _Worker) -> None:
        if worker.dead:
            return
        worker.dead = True
        worker.models.clear()
        self._loop.remove_reader(worker.conn.fileno())
        worker.conn.close()
        log.error(
            "labelling worker pid %s died (exit %s); restarting it",
            worker.process.pid,
            worker.process.exitcode,
        )
        while worker.pending:
            fut, _ = worker.pending.popleft()
            if not fut.done():
                fut.set_exception(WorkerLost("a labelling worker died while labelling this frame; retry"))
        now = time.monotonic()
        self._restarts = [t for t in self._restarts if now - t < 60.0] + [now]
        # a worker that dies at once again and again (broken install, poisoned model) is not respawned in
        # a tight loop: after 5 deaths in a minute each restart waits 5 s (clients get UNAVAILABLE meanwhile)
        delay = 5.0 if len(self._restarts) > 5 else 0.0
        self._loop.call_later(delay, self._replace, worker)

    def _replace(self, worker: _Worker) -> None:
        if worker not in self._workers:  # closed meanwhile
            return
        fresh = self._spawn()
        self._workers[self._workers.index(worker)] = fresh
        for key, (motion, version) in self._specs.items():
            self._loop.create_task(self._reload(fresh, key, motion, version))

    async def _reload(self, worker: _Worker, key: int, motion: str, version: str) -> None:
        try:
            await self._load_on(worker, key, motion, version)
        except Exception as exc:
            log.error("a restarted worker could not load %s version %s: %s", motion, version, exc)

    def _request(self, worker: _Worker, payload: bytes, decode) -> asyncio.Future:
        fut = self._loop.create_future()
        if worker.dead:
            fut.set_exception(WorkerLost("a labelling worker is restarting; retry"))
            return fut
        worker.pending.append((fut, decode))
        try:
            worker.conn.send_bytes(payload)
        except (BrokenPipeError, OSError):
            self._lost(worker)
        return fut

    async def _load_on(self, worker: _Worker, key: int, motion: str, version: str) -> tuple[str, ...]:
        worker.loading += 1
        try:
            markers = await self._request(
                worker,
                bytes((_OP_LOAD,)) + json.dumps([key, motion, version]).encode(),
                lambda m: tuple(json.loads(m[1:])),
            )
        finally:
            worker.loading -= 1
        worker.models.add(key)
        return markers

    async def prepare(self, key: int, motion: str, version: str) -> tuple[str, ...]:
        live = [w for w in self._workers if not w.dead]  # a restarting worker gets the model on its restart
        if not live:
            raise WorkerLost("every labelling worker is restarting; retry")
        try:
            results = await asyncio.gather(*(self._load_on(w, key, motion, version) for w in live))
        except BaseException:
            await self.release(key)
            raise
        self._specs[key] = (motion, version)
        return results[0]

    def submit(self, key: int, cloud: np.ndarray, vertical_axis: int) -> asyncio.Future[Result]:
        ready = [w for w in self._workers if key in w.models and not w.loading] or [
            w for w in self._workers if key in w.models
        ]
        if not ready:
            fut = self._loop.create_future()
            fut.set_exception(WorkerLost("no labelling worker has this model loaded (restarting); retry"))
            return fut
        worker = min(ready, key=lambda w: len(w.pending))
        head = _LABEL_HEAD.pack(_OP_LABEL, key, cloud.shape[0], vertical_axis)
        return self._request(worker, head + np.ascontiguousarray(cloud, dtype="<f8").tobytes(), _decode_label)

    async def release(self, key: int) -> None:
        self._specs.pop(key, None)
        payload = bytes((_OP_RELEASE,)) + struct.pack("<I", key)
        waits = []
        for w in self._workers:
            if key in w.models:
                w.models.discard(key)
                waits.append(self._request(w, payload, lambda m: None))
        await asyncio.gather(*waits, return_exceptions=True)

    async def close(self) -> None:
        for w in self._workers:
            try:
                self._loop.remove_reader(w.conn.fileno())
                w.conn.close()
            except OSError:
                pass
        for w in self._workers:
            w.process.join(timeout=2)
            if w.process.is_alive():
                w.process.kill()
        self._workers = []
