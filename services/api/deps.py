"""FastAPI dependencies: settings, the backend (store + queue) and the caller's identity.

``require_principal`` is the one authentication dependency: every route but ``/healthz``, ``/readyz``
and the docs depends on it (the routers declare it), and it yields a :class:`Principal` with ``clinic``
and ``is_admin``. ``require_admin`` adds the admin role on top (403 for a clinic key).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from models_store.audit import Principal

from .backend import Backend
from .config import ApiSettings
from .problems import ApiProblem

__all__ = [
    "AdminDep",
    "BackendDep",
    "Principal",
    "PrincipalDep",
    "SettingsDep",
    "require_admin",
    "require_principal",
]

_bearer = HTTPBearer(
    auto_error=False,
    description="an API key from `mocaplabel apikeys create NAME --clinic CLINIC` (or `--admin`)",
)


def get_api_settings(request: Request) -> ApiSettings:
    return request.app.state.settings


def get_backend(request: Request) -> Backend:
    return request.app.state.backend


SettingsDep = Annotated[ApiSettings, Depends(get_api_settings)]
BackendDep = Annotated[Backend, Depends(get_backend)]


async def require_principal(
    request: Request,
    backend: BackendDep,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    """The caller (key name, clinic, admin role); 401 problem when the key is missing, malformed,
    unknown or revoked. Cached on the request, so a route and its router share one lookup."""
    cached = getattr(request.state, "principal", None)
    if cached is not None:
        return cached
    challenge = {"WWW-Authenticate": 'Bearer realm="mocaplabel"'}
    if creds is None or creds.scheme.lower() != "bearer" or not creds.credentials:
        raise ApiProblem(
            401,
            "api-key-required",
            "this endpoint needs 'Authorization: Bearer <key>'; an admin creates one with "
            "'mocaplabel apikeys create NAME --clinic CLINIC'",
            headers=challenge,
        )
    who = backend.cached_principal(creds.credentials)
    if who is None:
        who = await run_in_threadpool(backend.check_key, creds.credentials)
    if who is None:
        raise ApiProblem(401, "api-key-invalid", "the API key is unknown or revoked", headers=challenge)
    request.state.principal = who
    return who


PrincipalDep = Annotated[Principal, Depends(require_principal)]


async def require_admin(who: PrincipalDep) -> Principal:
    """The caller, who must hold an admin key: models change for every clinic (403 otherwise)."""
    if not who.is_admin:
        raise ApiProblem(
            403,
            "admin-required",
            "this action changes the models every clinic uses: it needs an admin key "
            "('mocaplabel apikeys create NAME --admin')",
        )
    return who


AdminDep = Annotated[Principal, Depends(require_admin)]
