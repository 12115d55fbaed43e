"""The browser app at ``/app``: its own page, script and style, and the two libraries it runs on, all
served from this machine (a clinic network may have no internet).

plotly.js comes with the ``plotly`` Python package (its bundled ``plotly.min.js``); three.js from the npm
registry, installed next to the app by ``npm ci --prefix services/api/webapp``.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse

from ..problems import ApiProblem

router = APIRouter(include_in_schema=False)

APP_DIR = Path(__file__).resolve().parents[1] / "webapp"
STATIC = APP_DIR / "static"
THREE = APP_DIR / "node_modules" / "three"
_VENDOR_CACHE = {"Cache-Control": "public, max-age=86400"}
_APP_CACHE = {"Cache-Control": "no-cache"}
_STATIC_FILES = {"app.js": "text/javascript", "view3d.js": "text/javascript", "app.css": "text/css",
                 "favicon.svg": "image/svg+xml"}
_THREE_FILES = {
    # the core holds all the app uses (camera, projection, vectors, the Controls base of OrbitControls)
    "three.core.min.js": THREE / "build" / "three.core.min.js",
    "OrbitControls.js": THREE / "examples" / "jsm" / "controls" / "OrbitControls.js",
}


def plotly_js() -> Path:
    """plotly.min.js inside the installed ``plotly`` package."""
    import plotly

    return Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


def _missing(what: str, fix: str) -> ApiProblem:
    return ApiProblem(503, "webapp-asset-missing", f"{what} is not installed on the server: {fix}")


@router.get("/app")
def app_root() -> RedirectResponse:
    return RedirectResponse("/app/", status_code=308)


@router.get("/app/")
def app_page() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html", headers=_APP_CACHE)


@router.get("/app/static/{name}")
def app_static(name: str) -> FileResponse:
    if name not in _STATIC_FILES:
        raise ApiProblem(404, "not-found", f"the web app has no file {name!r}")
    return FileResponse(STATIC / name, media_type=_STATIC_FILES[name], headers=_APP_CACHE)


@router.get("/app/vendor/plotly.min.js")
def vendor_plotly() -> FileResponse:
    path = plotly_js()
    if not path.is_file():
        raise _missing("plotly.js", "pip install plotly")
    return FileResponse(path, media_type="text/javascript", headers=_VENDOR_CACHE)


@router.get("/app/vendor/three/{name}")
def vendor_three(name: str) -> FileResponse:
    path = _THREE_FILES.get(name)
    if path is None:
        raise ApiProblem(404, "not-found", f"the web app has no library file {name!r}")
    if not path.is_file():
        raise _missing("three.js", "run `npm ci --prefix services/api/webapp` in the checkout")
    return FileResponse(path, media_type="text/javascript", headers=_VENDOR_CACHE)
