"""The gRPC labelling server (``grpc.aio``): translation between protobuf and core calls, nothing more.

The event loop parses requests, checks clouds, hands them to the engine and packs the answers; labelling
itself runs in the engine (worker processes by default). Errors map to status codes one way everywhere:
a bad frame is INVALID_ARGUMENT, an unknown motion or version NOT_FOUND, a motion with nothing promoted
FAILED_PRECONDITION, a deadline that passed before labelling DEADLINE_EXCEEDED.
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import signal
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1.health import aio as health_aio
from grpc_reflection.v1alpha import reflection

from mocaplabel.errors import (
    CalibrationError,
    InvalidFrameError,
    MocapError,
    ModelFormatError,
    NotFoundError,
    TrialFormatError,
)
from mocaplabel.labelling import (
    Labeller,
    LabellingOptions,
    LabellingStream,
    OptionsError,
    UnsupportedOptionError,
)
from mocaplabel.trial import FrameLabels, as_cloud

from .auth import CALLER, AuthInterceptor, KeyChecker, UndecodableRequest
from .engine import Engine, InlineEngine, LabelFailed, ProcessEngine, ThreadEngine, WorkerLost
from .lag import LagMonitor
from .registry import NothingPromoted, Registry, Served, SourceUnavailable
from .settings import RpcSettings
from .sources import PRODUCTION, FolderSource, ModelSource, StoreSource
from .stubs import SERVICE_NAME, pb2, pb2_grpc

log = logging.getLogger(__name__)

_AXIS = {pb2.AXIS_UNSPECIFIED: 2, pb2.AXIS_X: 0, pb2.AXIS_Y: 1, pb2.AXIS_Z: 2}
_AXIS_PB = {0: pb2.AXIS_X, 1: pb2.AXIS_Y, 2: pb2.AXIS_Z}

_STATUS: tuple[tuple[type[BaseException], grpc.StatusCode], ...] = (
    (UndecodableRequest, grpc.StatusCode.INVALID_ARGUMENT),
    (InvalidFrameError, grpc.StatusCode.INVALID_ARGUMENT),
    (CalibrationError, grpc.StatusCode.INVALID_ARGUMENT),
    (TrialFormatError, grpc.StatusCode.INVALID_ARGUMENT),
    (NotFoundError, grpc.StatusCode.NOT_FOUND),
    (NothingPromoted, grpc.StatusCode.FAILED_PRECONDITION),
    (SourceUnavailable, grpc.StatusCode.UNAVAILABLE),
    (WorkerLost, grpc.StatusCode.UNAVAILABLE),
    (ModelFormatError, grpc.StatusCode.FAILED_PRECONDITION),
    (UnsupportedOptionError, grpc.StatusCode.FAILED_PRECONDITION),
    (OptionsError, grpc.StatusCode.INVALID_ARGUMENT),
    (LabelFailed, grpc.StatusCode.INTERNAL),
    (MocapError, grpc.StatusCode.INVALID_ARGUMENT),
)


class _Abort(Exception):
    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(message)
        self.code = code


def _status_of(exc: BaseException) -> tuple[grpc.StatusCode, str] | None:
    if isinstance(exc, _Abort):
        return exc.code, str(exc)
    for kind, code in _STATUS:
        if isinstance(exc, kind):
            return code, str(exc)
    return None


def _axis(value: int) -> int:
    try:
        return _AXIS[value]
    except KeyError:
        raise InvalidFrameError(f"vertical_axis {value} is not an Axis value") from None


def _cloud(msg) -> tuple[np.ndarray, int]:
    xyz = msg.xyz
    if len(xyz) % 3:
        raise InvalidFrameError(
            f"cloud.xyz has {len(xyz)} numbers, not a multiple of 3 (x, y, z per candidate)"
        )
    return as_cloud(np.fromiter(xyz, dtype=np.float64, count=len(xyz)).reshape(-1, 3)), _axis(
        msg.vertical_axis
    )


def _labels(assignment: np.ndarray, confidence: np.ndarray, n_candidates: int):
    labels = FrameLabels(assignment, confidence)
    try:
        candidate_marker = labels.marker_of_candidates(n_candidates)
    except ValueError:
        raise LabelFailed("solver returned a candidate index outside the cloud") from None
    on = assignment >= 0
    return pb2.Labels(
        candidate_marker=candidate_marker.tolist(),
        marker_candidate=assignment.tolist(),
        confidence=np.where(on, confidence, 0.0).tolist(),
        occluded_markers=np.flatnonzero(~on).tolist(),
    )


def _stream_label(stream: LabellingStream, cloud: np.ndarray, axis: int,
                  ) -> tuple[np.ndarray, np.ndarray, bool]:
    labels, adapted = stream.label(cloud, axis)
    return labels.assignment, labels.confidence, adapted


def _check_deadline(context: grpc.aio.ServicerContext) -> None:
    remaining = context.time_remaining()
    if remaining is not None and remaining <= 0:
        raise _Abort(grpc.StatusCode.DEADLINE_EXCEEDED, "deadline passed before the frame was labelled")


class LabellingService(pb2_grpc.LabellingServiceServicer):
    def __init__(self, registry: Registry, engine: Engine, settings: RpcSettings) -> None:
        self._registry = registry
        self._engine = engine
        self._settings = settings
        self._infos: dict[tuple[int, bool], object] = {}

    def _info(self, served: Served):
        production = self._registry.is_production(served)
        info = self._infos.get((served.key, production))
        if info is None:
            if len(self._infos) > 64:
                self._infos.clear()
            info = pb2.ModelInfo(
                motion=served.motion,
                version=served.version,
                markers=served.markers,
                aliases=[PRODUCTION] if production else [],
                marker_model=served.marker_model,
            )
            self._infos[(served.key, production)] = info
        return info

    async def _fail(self, context: grpc.aio.ServicerContext, exc: BaseException):
        status = _status_of(exc)
        if status is None:
            # the text may name server paths or hosts: it goes to the log, never to the client
            log.exception("unexpected error in an RPC", exc_info=exc)
            status = (grpc.StatusCode.INTERNAL, "the server failed on this request; it has been logged")
        await context.abort(*status)

    # -- unary ------------------------------------------------------------------------------------------

    async def _version(self, request) -> str:
        """The version a request names: its ``model_version`` (empty: production), or with
        ``marker_model`` the motion's model for that marker model (NOT_FOUND when it has none)."""
        if not request.marker_model:
            return request.model_version
        return await self._registry.resolve_marker_model(request.motion, request.marker_model,
                                                         request.model_version)

    async def LabelFrame(self, request, context):
        served = None
        pinned = False
        try:
            cloud, axis = _cloud(request.cloud)
            _check_deadline(context)
            version = await self._version(request)
            if version:
                served = await self._registry.acquire(request.motion, version)
                pinned = True
            else:
                served = self._registry.production(request.motion)
            assignment, confidence = await self._engine.submit(served.key, cloud, axis)
            return pb2.LabelFrameResponse(
                model=self._info(served), labels=_labels(assignment, confidence, cloud.shape[0])
            )
        except Exception as exc:
            await self._fail(context, exc)
        finally:
            if pinned:
                self._registry.release(served)

    # -- stream -----------------------------------------------------------------------------------------

    async def _adapter(self, served: Served) -> LabellingStream:
        """An adapting stream on this process's copy of the model (from the process's model cache): the
        stream keeps its person's profile, so its frames cannot be spread over the engine's workers."""
        # a vanished version or motion is the one not-found family: NOT_FOUND at this boundary
        model = await asyncio.to_thread(self._registry.source.load, served.motion, served.version)
        try:
            return Labeller(model, LabellingOptions(adapt_subject=True)).stream()
        except UnsupportedOptionError as exc:
            raise UnsupportedOptionError(f"{served.motion} version {served.version} cannot adapt to the "
                                         f"subject: {exc}") from None

    async def StreamLabels(self, request_iterator, context) -> AsyncIterator:
        # A reader task keeps up to stream_depth frames in the engine while this generator writes the
        # answers back in arrival order; a bounded queue is the back-pressure on a client that outpaces us.
        # With adapt_subject, the stream's frames go in order through its own adapter on one thread.
        queue: asyncio.Queue = asyncio.Queue(maxsize=self._settings.stream_depth)
        held: list[Served] = []
        adapting: list = []  # (adapter, its one-thread pool) when the stream adapts to its subject

        async def read() -> None:
            served = None
            try:
                async for req in request_iterator:
                    if served is None:
                        served = await self._registry.acquire(req.motion, await self._version(req))
                        held.append(served)
                        # unset: the Labeller's default (adapt whenever the model can); false: off
                        asked = req.adapt_subject if req.HasField("adapt_subject") else None
                        if asked or (asked is None and served.adapts):
                            adapting.append((await self._adapter(served),
                                             ThreadPoolExecutor(1, thread_name_prefix="adapt")))
                    elif (req.motion and req.motion != served.motion) or (
                        req.model_version and req.model_version != served.version
                    ) or (req.marker_model and req.marker_model != served.marker_model):
                        raise _Abort(
                            grpc.StatusCode.INVALID_ARGUMENT,
                            f"frame {req.frame_index}: a stream labels one motion with one model; "
                            f"it was opened for {served.motion} version {served.version}",
                        )
                    try:
                        cloud, axis = _cloud(req.cloud)
                    except InvalidFrameError as exc:
                        raise InvalidFrameError(f"frame {req.frame_index}: {exc}") from None
                    if adapting:
                        adapter, pool = adapting[0]
                        fut = asyncio.get_running_loop().run_in_executor(pool, _stream_label, adapter, cloud,
                                                                         axis)
                    else:
                        fut = self._engine.submit(served.key, cloud, axis)
                    await queue.put((req.frame_index, cloud.shape[0], fut))
                await queue.put(None)
            except Exception as exc:
                await queue.put(exc)

        reader = asyncio.create_task(read())
        try:
            first = True
            while True:
                item = await queue.get()
                if item is None:
                    return
                if isinstance(item, Exception):
                    raise item
                frame_index, m, fut = item
                assignment, confidence, *adapted = await fut
                resp = pb2.StreamLabelsResponse(
                    frame_index=frame_index, labels=_labels(assignment, confidence, m),
                    adapted=bool(adapted and adapted[0]),
                )
                if first:
                    resp.model.CopyFrom(self._info(held[0]))
                    first = False
                yield resp
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            await self._fail(context, exc)
        finally:
            reader.cancel()
            await asyncio.gather(reader, return_exceptions=True)
            for _adapter, pool in adapting:
                pool.shutdown(wait=False, cancel_futures=True)
            for served in held:
                self._registry.release(served)

    # -- 2D -----------------------------------------------------------------------------------------------

    async def LabelFrame2D(self, request, context):
        try:  # imported on first use: the cameras stack costs a second at start-up
            from . import twod
        except ImportError as exc:
            await context.abort(grpc.StatusCode.UNIMPLEMENTED, f"this build has no 2D input ({exc})")
        served = None
        try:
            served = await self._registry.acquire(request.motion, await self._version(request))
            cloud = await asyncio.to_thread(
                twod.reconstruct_request, request, self._settings.calibrations_dir, CALLER.get()
            )
            axis = _axis(request.vertical_axis)
            _check_deadline(context)
            assignment, confidence = await self._engine.submit(served.key, cloud, axis)
            return pb2.LabelFrame2DResponse(
                model=self._info(served),
                cloud=pb2.Cloud(xyz=cloud.ravel().tolist(), vertical_axis=_AXIS_PB[axis]),
                labels=_labels(assignment, confidence, cloud.shape[0]),
            )
        except Exception as exc:
            await self._fail(context, exc)
        finally:
            if served is not None:
                self._registry.release(served)

    # -- listing --------------------------------------------------------------------------------------------

    async def ListModels(self, request, context):
        try:
            versions = await self._registry.versions(request.motion)
        except Exception as exc:
            await self._fail(context, exc)
        out = pb2.ListModelsResponse()
        for v in versions:
            out.models.add(
                motion=v.motion,
                version=v.version,
                aliases=v.aliases,
                markers=self._registry.markers_of(v.motion, v.version) or (),
                marker_model=v.marker_model or self._registry.marker_model_of(v.motion, v.version),
            )
        return out


# -- process ---------------------------------------------------------------------------------------------


def make_source(settings: RpcSettings) -> ModelSource:
    if settings.models_dir is not None:
        return FolderSource(settings.models_dir)
    return StoreSource(settings.store_url)


def make_engine(settings: RpcSettings, source: ModelSource) -> Engine:
    if settings.engine == "thread":
        return ThreadEngine(source)
    if settings.engine == "inline":
        return InlineEngine(
            source,
            ProcessEngine(source, settings.workers or None),
            settings.inline_extra_candidates,
            settings.inline_max_ms,
        )
    return ProcessEngine(source, settings.workers or None)


class ListenError(MocapError):
    """The address cannot be listened on (port taken, bad host)."""


async def serve(
    settings: RpcSettings,
    on_ready: Callable[[int], None] | None = None,
    stop: asyncio.Event | None = None,
    source: ModelSource | None = None,
) -> None:
    """Run the server until ``stop`` is set (or SIGINT/SIGTERM when ``stop`` is None)."""
    source = source or make_source(settings)
    engine = make_engine(settings, source)
    registry = Registry(source, engine, poll_interval=settings.poll_interval)
    if (settings.tls_cert is None) != (settings.tls_key is None):
        raise ListenError("TLS needs both MOCAPLABEL_RPC_TLS_CERT and MOCAPLABEL_RPC_TLS_KEY")
    keys = KeyChecker(settings.keys_url or settings.store_url)
    server = grpc.aio.server(
        interceptors=[AuthInterceptor(SERVICE_NAME, keys)],
        options=[
            ("grpc.max_receive_message_length", settings.max_receive_message_bytes),
            ("grpc.max_send_message_length", settings.max_receive_message_bytes),
            ("grpc.so_reuseport", 0),  # a port already taken must fail loudly, not be shared
        ]
    )
    address = f"{settings.host}:{settings.port}"
    try:  # bind first: a taken port fails in milliseconds, before any worker is spawned
        if settings.tls_cert is not None:
            creds = grpc.ssl_server_credentials(
                [(settings.tls_key.read_bytes(), settings.tls_cert.read_bytes())]
            )
            port = server.add_secure_port(address, creds)
        else:
            port = server.add_insecure_port(address)
    except OSError as exc:
        raise ListenError(f"cannot read the TLS certificate or key: {exc.strerror}") from None
    except RuntimeError:
        port = 0
    if port == 0:
        raise ListenError(f"cannot listen on {address}: port in use or host not local; pick another --port")
    pb2_grpc.add_LabellingServiceServicer_to_server(LabellingService(registry, engine, settings), server)
    health = health_aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health, server)
    reflection.enable_server_reflection(
        (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME),
        server,
    )
    lag = LagMonitor() if settings.lag_report else None
    if stop is None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
    try:
        await engine.start()
        await registry.start()
        await server.start()
        await health.set(SERVICE_NAME, health_pb2.HealthCheckResponse.SERVING)
        if settings.gc_freeze:
            # start-up leaves ~5*10^4 long-lived objects (modules, descriptors, numpy); a full collection
            # walking them took ~10 ms here, a pause landing in some request; take them out of its reach
            gc.collect()
            gc.freeze()
        if lag:
            lag.start()

            def dump_lag() -> None:  # SIGUSR1: write the lag since the last dump, then start afresh
                _write_lag(settings, lag, engine, registry)
                lag.reset()

            asyncio.get_running_loop().add_signal_handler(signal.SIGUSR1, dump_lag)
        log.info(
            "serving %s on %s with %s from %s",
            SERVICE_NAME,
            f"{settings.host}:{port}",
            type(engine).__name__,
            source.describe(),
        )
        if on_ready:
            on_ready(port)
        await stop.wait()
    finally:
        await health.enter_graceful_shutdown()
        await server.stop(settings.grace_s)
        await registry.close()
        await engine.close()
        if lag:
            await lag.stop()
            _write_lag(settings, lag, engine, registry)


def _write_lag(settings: RpcSettings, lag: LagMonitor, engine: Engine, registry: Registry) -> None:
    report = lag.report() | {"engine": type(engine).__name__, "swaps": registry.swaps}
    if isinstance(engine, InlineEngine):
        report |= engine.counters()
    tmp = settings.lag_report.with_suffix(".tmp")
    tmp.write_text(json.dumps(report, indent=2))
    tmp.replace(settings.lag_report)


def run(settings: RpcSettings) -> None:
    """Blocking entry point of ``mocaplabel rpc``: prints ``listening on HOST:PORT`` once ready."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")

    def ready(port: int) -> None:
        print(f"mocaplabel rpc: listening on {settings.host}:{port}", flush=True)

    asyncio.run(serve(settings, on_ready=ready))
