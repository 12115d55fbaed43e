"""/redoc from the ReDoc bundle fastapi-offline ships, with its one remote fetch taken out.

The bundle's menu footer shows a logo it loads from cdn.redoc.ly, unconditionally (no ReDoc option
turns it off). A clinic network may have no internet, and the docs must ask nothing of another host,
so the bundle is served with that image's address emptied: the browser then fetches nothing and the
footer keeps its text link. (/docs is fastapi-offline's own page; both carry the CSP of ``main``.)
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html
from fastapi.responses import HTMLResponse, Response

router = APIRouter(include_in_schema=False)

DOCS_ASSETS = "/docs-assets"  # fastapi-offline's Swagger UI and ReDoc files, mounted by ``main``
REDOC_JS = "/docs-local/redoc.standalone.js"
_REMOTE_LOGO = b'src:"https://cdn.redoc.ly/redoc/logo-mini.svg"'


@lru_cache(maxsize=1)
def redoc_bundle() -> bytes:
    """fastapi-offline's redoc.standalone.js without the remote logo (an empty src fetches nothing)."""
    import fastapi_offline

    data = (Path(fastapi_offline.__file__).parent / "static" / "redoc.standalone.js").read_bytes()
    return data.replace(_REMOTE_LOGO, b'src:""')


@router.get(REDOC_JS)
def redoc_js() -> Response:
    return Response(redoc_bundle(), media_type="text/javascript",
                    headers={"Cache-Control": "public, max-age=86400"})


@router.get("/redoc")
def redoc_page(request: Request) -> HTMLResponse:
    root = request.scope.get("root_path", "")
    return get_redoc_html(
        openapi_url=f"{root}{request.app.openapi_url}",
        title=f"{request.app.title} - ReDoc",
        redoc_js_url=f"{root}{REDOC_JS}",
        with_google_fonts=False,
        redoc_favicon_url=f"{root}{DOCS_ASSETS}/favicon.png",
    )
