"""FastAPI dependencies: settings, the backend (store + queue) and the API-key check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .backend import Backend
from .config import ApiSettings
from .problems import ApiProblem

_bearer = HTTPBearer(auto_error=False, description="an API key from `mocaplabel apikeys create NAME`")


def get_api_settings(request: Request) -> ApiSettings:
    return request.app.state.settings


def get_backend(request: Request) -> Backend:
    return request.app.state.backend


SettingsDep = Annotated[ApiSettings, Depends(get_api_settings)]
BackendDep = Annotated[Backend, Depends(get_backend)]


async def require_key(
    request: Request,
    backend: BackendDep,
    settings: SettingsDep,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> str:
    """Name of the caller's API key; 401 problem when it is missing, malformed or unknown."""
    if not settings.require_api_key:
        return "anonymous"
    challenge = {"WWW-Authenticate": 'Bearer realm="mocaplabel"'}
    if creds is None or creds.scheme.lower() != "bearer" or not creds.credentials:
        raise ApiProblem(
            401,
            "api-key-required",
            "this endpoint needs 'Authorization: Bearer <key>'; create a key with "
            "'mocaplabel apikeys create NAME'",
            headers=challenge,
        )
    name = backend.key_name(creds.credentials)
    if name is None:
        name = await run_in_threadpool(backend.check_key, creds.credentials)
    if name is None:
        raise ApiProblem(401, "api-key-invalid", "the API key is unknown or revoked", headers=challenge)
    return name


KeyDep = Annotated[str, Depends(require_key)]
