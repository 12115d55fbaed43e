"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from ..deps import BackendDep, SettingsDep
from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="The process answers")
def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Health,
    summary="Database, broker, a production model and the upload folder are usable",
    responses={503: {"model": Health, "description": "a dependency is not ready"}},
)
def readyz(request: Request, backend: BackendDep, settings: SettingsDep) -> JSONResponse:
    checks = backend.readiness()
    # an upload folder that is read-only or has less free space than one upload would fail every upload
    checks["storage"] = request.app.state.spool.check(min_free=settings.max_upload_bytes)
    ok = all(v == "ok" for v in checks.values())
    body = Health(status="ok" if ok else "unavailable", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)
