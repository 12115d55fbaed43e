"""RFC 9457 problem details for every error the API returns, FastAPI's own 404/405/422 included.

A client only ever has to parse one error shape: ``{"type", "title", "status", "detail", "instance"}``
with media type ``application/problem+json``; validation errors add ``errors`` (field path + message).
"""

from __future__ import annotations

import re
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from mocaplabel import errors
from mocaplabel.labelling import OptionsError, UnsupportedOptionError
from models_store import errors as store_errors

PROBLEM_MEDIA_TYPE = "application/problem+json"
# Problem types are URNs: stable identifiers a client can switch on, not links to pages that do not exist.
TYPE_BASE = "urn:mocaplabel:problem:"


# An absolute file path of the server (two or more segments), except the API's own /v1/ links.
_SERVER_PATH = re.compile(r"(?<![\w.:/])(?!/v1/)(?:/[\w.+@-]+){2,}/?")


def scrub_paths(text: str) -> str:
    """The text a client may see: any server file path replaced by a neutral word, so an error message
    tells nothing about the server's folders, users or layout."""
    return _SERVER_PATH.sub("<server file>", text)


class Problem(BaseModel):
    """Problem details (RFC 9457)."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None


class ApiProblem(Exception):
    """Raise from a route to answer with a problem: ``ApiProblem(409, "no-production-model", "...")``."""

    def __init__(
        self,
        status: int,
        slug: str,
        detail: str,
        title: str | None = None,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.slug = slug
        self.detail = detail
        self.title = title or HTTPStatus(status).phrase
        self.headers = headers
        self.extra = extra


# Core errors a user can act on. Anything under MocapError that is not listed is a 422: the request was
# understood but its content cannot be processed.
_MOCAP_STATUS: dict[type[errors.MocapError], tuple[int, str, str]] = {
    errors.TrialFormatError: (422, "trial-format", "Trial file cannot be read"),
    errors.MarkerModelError: (422, "marker-model", "Marker model does not fit"),
    errors.ModelFormatError: (409, "model-format", "Stored labelling model is unusable"),
    errors.CalibrationError: (422, "calibration", "Camera calibration is malformed"),
    errors.InvalidFrameError: (422, "invalid-frame", "Candidate cloud is malformed"),
    OptionsError: (422, "labelling-options", "Labelling options are not valid"),
    UnsupportedOptionError: (409, "option-unsupported", "The model cannot honour these options"),
    errors.NotFoundError: (404, "not-found", "Not found"),
    store_errors.AliasNotSetError: (409, "no-model", "No model version under that alias"),
    store_errors.VersionInUseError: (409, "version-in-use", "Version is in use"),
    store_errors.RollbackError: (409, "no-rollback", "Nothing to roll back to"),
    store_errors.LockHeldError: (409, "busy", "Another job holds the lock"),
    store_errors.TrialBusyError: (409, "trial-labelling", "The trial is being labelled or has changed"),
    store_errors.InvalidNameError: (422, "invalid-name", "Name is not allowed"),
    store_errors.ArtifactCorruptError: (409, "artifact-corrupt", "Stored model failed its checksum"),
}

# Responses every route may produce; listed in OpenAPI so clients (and schemathesis) know the shape.
PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": Problem, "content": {PROBLEM_MEDIA_TYPE: {}}, "description": HTTPStatus(code).phrase}
    for code in (401, 403, 404, 408, 409, 413, 415, 422, 503, 507)
}


def problem_response(
    request: Request | None,
    status: int,
    title: str,
    detail: str | None,
    slug: str | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    body: dict[str, Any] = {
        "type": TYPE_BASE + slug if slug else "about:blank",
        "title": title,
        "status": status,
        "detail": detail,
    }
    if request is not None:
        body["instance"] = request.url.path
    body.update(extra)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def mocap_status(exc: errors.MocapError) -> tuple[int, str, str]:
    for cls in type(exc).__mro__:
        if cls in _MOCAP_STATUS:
            return _MOCAP_STATUS[cls]
    return 422, "mocap-error", "Request cannot be processed"


def install(app: FastAPI) -> None:
    """Route every error through problem_response."""

    @app.exception_handler(ApiProblem)
    async def _api_problem(request: Request, exc: ApiProblem) -> JSONResponse:
        return problem_response(
            request, exc.status, exc.title, exc.detail, exc.slug, exc.headers, **exc.extra
        )

    @app.exception_handler(errors.MocapError)
    async def _mocap(request: Request, exc: errors.MocapError) -> JSONResponse:
        status, slug, title = mocap_status(exc)
        return problem_response(request, status, title, scrub_paths(str(exc)), slug)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        phrase = HTTPStatus(exc.status_code).phrase
        detail = exc.detail if isinstance(exc.detail, str) and exc.detail != phrase else None
        if exc.status_code == 404 and detail is None:
            detail = f"no resource at {request.url.path}; see /docs for the API"
        elif exc.status_code == 405 and detail is None:
            detail = f"{request.method} is not allowed on {request.url.path}"
        elif exc.status_code == 413 and detail in (None, "Content Too Large"):
            detail = "the request body is larger than this server accepts"
        return problem_response(
            request, exc.status_code, phrase, detail, None, dict(exc.headers) if exc.headers else None
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        found = [
            {
                "loc": [str(p) for p in e.get("loc", ())],
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
            for e in exc.errors()
        ]
        summary = "; ".join(f"{'.'.join(e['loc'])}: {e['msg']}" for e in found[:5])
        return problem_response(
            request, 422, "Request is invalid", summary or "request is invalid", "validation", errors=found
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        # Logged by uvicorn; the client gets a problem, never a traceback.
        import logging

        logging.getLogger("mocaplabel.api").exception("unhandled error on %s", request.url.path)
        return problem_response(
            request,
            500,
            "Internal Server Error",
            "the server failed on this request; it has been logged",
            "internal",
        )
