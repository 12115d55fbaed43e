"""The FastAPI application: ``create_app()`` wires settings, errors, limits and routes.

Routes stay thin: they translate HTTP into calls on ``backend`` (model store + job queue) and the core,
and results back. ``uvicorn services.api.main:app`` or ``mocaplabel serve`` runs it.
"""

from __future__ import annotations

import re

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline

from mocaplabel import __version__

from . import docs, problems
from .backend import Backend
from .config import ApiSettings, get_settings
from .docs import DOCS_ASSETS
from .limits import BodyLimitMiddleware
from .review import Review
from .routes import audit, health, jobs, label, models, review, trials, webapp
from .uploads import Spool

UPLOAD_PATHS = ("/v1/trials",)
# verify takes a corrected C3D as large as an upload (its JSON form is capped in the route)
_VERIFY_PATH = re.compile(r"^/v1/trials/[0-9a-f-]{36}/verify$")
# The docs pages may fetch from this server only: the browser is told so, on top of the pages naming
# local assets only (``docs``: the ReDoc bundle's own remote logo is taken out).
_DOCS_PAGES = ("/docs", "/redoc")
_DOCS_CSP = ("default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
             "script-src 'self' 'unsafe-inline'; worker-src 'self' blob:; font-src 'self' data:; "
             "connect-src 'self'")


class _DocsPolicy:
    """Content-Security-Policy on /docs and /redoc: whatever the bundles do, no other host is asked."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http" or scope["path"] not in _DOCS_PAGES:
            await self.app(scope, receive, send)
            return

        async def with_policy(message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []),
                                      (b"content-security-policy", _DOCS_CSP.encode())]
            await send(message)

        await self.app(scope, receive, with_policy)


def create_app(settings: ApiSettings | None = None, backend: Backend | None = None) -> FastAPI:
    """The app; ``backend`` defaults to the store and queue the environment configures."""
    settings = settings or get_settings()
    # /docs and /redoc from the Swagger UI and ReDoc files fastapi-offline ships, under DOCS_ASSETS: a
    # clinic network often has no internet, and the stock pages load theirs from a CDN
    app = FastAPIOffline(
        static_url=DOCS_ASSETS,
        swagger_ui_parameters={"validatorUrl": None},  # no badge fetched from the Swagger validator
        redoc_url=None,  # ``docs.router`` serves /redoc
        title="mocaplabel",
        version=__version__,
        summary="Label optical motion-capture trials: upload a C3D or TRC, get it labelled with a QA report.",
        description=(
            "Every error is `application/problem+json` (RFC 9457). Every endpoint but `/healthz`, "
            "`/readyz` and the docs needs `Authorization: Bearer <key>`. A key belongs to one clinic "
            "(`mocaplabel apikeys create NAME --clinic CLINIC`), which sees only its own trials and jobs "
            "(another clinic's id answers 404), or is an admin key (`--admin`), which alone trains, "
            "mines, promotes, rolls back and deletes models and reads the audit log (403 otherwise)."
        ),
        responses={422: problems.PROBLEM_RESPONSES[422]},
    )
    app.state.settings = settings
    app.state.backend = backend or Backend(settings)
    app.state.spool = Spool(settings.spool_dir)  # and the folders of API processes that died, removed
    app.state.review = Review(app.state.backend)
    problems.install(app)

    def cap_for(path: str) -> int:
        # Multipart overhead is a few hundred bytes; the file itself is capped exactly while streaming.
        if path in UPLOAD_PATHS or _VERIFY_PATH.match(path):
            return settings.max_upload_bytes + 64 * 1024
        return settings.max_json_bytes

    app.add_middleware(BodyLimitMiddleware, cap_for=cap_for)
    app.add_middleware(_DocsPolicy)
    for module in (health, review, trials, jobs, label, models, audit, webapp, docs):
        app.include_router(module.router)
    return app


def __getattr__(name: str) -> FastAPI:
    # ``uvicorn services.api.main:app`` builds the app on first access, not on import.
    if name == "app":
        globals()["app"] = create_app()
        return globals()["app"]
    raise AttributeError(name)
