"""API keys on gRPC, and refusal of undecodable requests, in one server interceptor.

Every LabellingService call carries ``authorization: Bearer <key>`` (or ``x-api-key: <key>``) in its
metadata: the same keys, clinics and roles as the REST API (``mocaplabel apikeys create NAME --clinic
CLINIC``). Without a valid key the call ends UNAUTHENTICATED before any handler runs. Health and
reflection stay open (load balancers and ``grpcurl`` probe them).

Request bytes that do not decode as the method's message (a garbage frame in the middle of a stream, for
instance) end the call INVALID_ARGUMENT instead of gRPC's INTERNAL: the deserializer is wrapped and the
handler sees a marker it turns into the status.
"""

from __future__ import annotations

import asyncio
import contextvars
import hashlib
import logging
import time
from collections.abc import AsyncIterator, Callable

import grpc
from google.protobuf.message import DecodeError

from mocaplabel.errors import MocapError
from models_store.audit import Principal

log = logging.getLogger(__name__)

_KEY_TTL = 5.0  # seconds a checked key is trusted without a lookup (a revocation takes this long)
CALLER: contextvars.ContextVar[Principal | None] = contextvars.ContextVar("rpc_caller", default=None)


class UndecodableRequest(MocapError):
    """A request in a stream did not decode: raised into the handler, which ends the call
    INVALID_ARGUMENT itself (aborting from the task that reads the stream would race the handler)."""


class Garbage:
    """What a request that failed to decode is replaced with."""

    def __init__(self, error: Exception) -> None:
        self.error = error


def _bad_request(exc: Exception) -> str:
    return f"the request is not a valid protobuf message for this method ({type(exc).__name__})"


class KeyChecker:
    """Keys checked against the store (only their sha256 is kept), cached for ``_KEY_TTL`` seconds."""

    def __init__(self, url: str | None) -> None:
        self._url = url
        self._repo = None
        self._cache: dict[str, tuple[Principal | None, float]] = {}

    def _lookup(self, key: str) -> Principal | None:
        if self._repo is None:
            from models_store.store import open_store

            self._repo = open_store(self._url, install_default=False).api_keys
        record = self._repo.verify(key)
        return None if record is None else Principal(record.name, record.clinic, record.is_admin)

    async def principal(self, metadata) -> Principal | None:
        key = _key_of(metadata)
        if not key:
            return None
        digest = hashlib.sha256(key.encode()).hexdigest()
        hit = self._cache.get(digest)
        if hit is not None and time.monotonic() - hit[1] < _KEY_TTL:
            return hit[0]
        who = await asyncio.to_thread(self._lookup, key)
        if len(self._cache) > 10_000:
            self._cache.clear()
        self._cache[digest] = (who, time.monotonic())
        return who


def _key_of(metadata) -> str | None:
    for name, value in metadata or ():
        if isinstance(value, bytes):
            continue
        if name == "authorization" and value[:7].lower() == "bearer ":
            return value[7:].strip()
        if name == "x-api-key":
            return value.strip()
    return None


def _safe(deserializer: Callable | None) -> Callable | None:
    if deserializer is None:
        return None

    def decode(data: bytes):
        try:
            return deserializer(data)
        except (DecodeError, ValueError, TypeError) as exc:
            return Garbage(exc)

    return decode


async def _checked(requests: AsyncIterator) -> AsyncIterator:
    async for req in requests:
        if isinstance(req, Garbage):
            raise UndecodableRequest(_bad_request(req.error))
        yield req


def _guard(handler: grpc.RpcMethodHandler, who: Principal) -> grpc.RpcMethodHandler:
    """The handler with a safe deserializer, the caller in ``CALLER``, garbage refused."""
    if handler.request_streaming and handler.response_streaming:
        inner = handler.stream_stream

        async def stream_stream(requests, context):
            CALLER.set(who)
            async for resp in inner(_checked(requests), context):
                yield resp

        return grpc.stream_stream_rpc_method_handler(
            stream_stream, _safe(handler.request_deserializer), handler.response_serializer
        )
    if not handler.request_streaming and not handler.response_streaming:
        inner = handler.unary_unary

        async def unary_unary(request, context):
            if isinstance(request, Garbage):
                await context.abort(grpc.StatusCode.INVALID_ARGUMENT, _bad_request(request.error))
            CALLER.set(who)
            return await inner(request, context)

        return grpc.unary_unary_rpc_method_handler(
            unary_unary, _safe(handler.request_deserializer), handler.response_serializer
        )
    return handler  # the service has no other shapes; anything new keeps gRPC's own handling


def _deny(handler: grpc.RpcMethodHandler, message: str) -> grpc.RpcMethodHandler:
    async def deny_unary(_request, context):
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, message)

    async def deny_stream(_requests, context):
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, message)
        yield  # pragma: no cover - abort raises

    if handler.request_streaming and handler.response_streaming:
        return grpc.stream_stream_rpc_method_handler(deny_stream)
    if handler.request_streaming:
        return grpc.stream_unary_rpc_method_handler(deny_unary)
    if handler.response_streaming:
        return grpc.unary_stream_rpc_method_handler(deny_stream)
    return grpc.unary_unary_rpc_method_handler(deny_unary)


class AuthInterceptor(grpc.aio.ServerInterceptor):
    """Authenticate every call of ``service`` (``/package.Service/``); leave the others alone."""

    def __init__(self, service: str, keys: KeyChecker) -> None:
        self._prefix = f"/{service}/"
        self._keys = keys

    async def intercept_service(self, continuation, details: grpc.HandlerCallDetails):
        handler = await continuation(details)
        if handler is None or not details.method.startswith(self._prefix):
            return handler
        who = await self._keys.principal(details.invocation_metadata)
        if who is None:
            return _deny(
                handler,
                "this call needs an API key: metadata 'authorization: Bearer <key>' (an admin creates one "
                "with 'mocaplabel apikeys create NAME --clinic CLINIC'); the key given is missing, "
                "unknown or revoked",
            )
        return _guard(handler, who)
