"""The web app's files are all served by the API itself (a clinic network may have no internet): every
asset the page and its scripts name is answered locally, none names another host."""

from __future__ import annotations

import json
import re

import pytest
from fastapi.testclient import TestClient

from services.api import create_app
from services.api.config import ApiSettings
from services.api.routes.webapp import STATIC


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    home = tmp_path_factory.mktemp("home")
    mp.setenv("MOCAPLABEL_HOME", str(home))
    mp.setenv("MOCAPLABEL_INSTALL_DEFAULT_MODEL", "false")
    try:
        with TestClient(create_app(ApiSettings(spool_dir=home / "spool"))) as c:
            yield c
    finally:
        mp.undo()


def _assets(page: str) -> set[str]:
    """Every path the page loads: src/href attributes and the import map's modules."""
    paths = set(re.findall(r'(?:src|href)="(/[^"]*)"', page))
    imports = json.loads(re.search(r'<script type="importmap">(.*?)</script>', page, re.S).group(1))
    return paths | set(imports["imports"].values())


def test_every_asset_is_served_locally(client):
    r = client.get("/app", follow_redirects=False)
    assert r.status_code == 308 and r.headers["location"] == "/app/"
    page = client.get("/app/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assets = _assets(page.text)
    scripts = {m for f in STATIC.glob("*.js") for m in re.findall(r'from "(/app/[^"]+)"', f.read_text())}
    scripts |= {m for f in STATIC.glob("*.js") for m in re.findall(r'"(/app/vendor/[^"]+)"', f.read_text())}
    assert "/app/vendor/plotly.min.js" in scripts  # loaded once the 3D view is drawn
    for path in assets | scripts:
        r = client.get(path)
        assert r.status_code == 200, (path, r.text[:200])
        if path.endswith(".js"):
            assert r.headers["content-type"].startswith("text/javascript"), path
            assert len(r.content) > 1000 or "static" in path


def test_no_file_of_the_app_names_another_host():
    for f in STATIC.iterdir():
        text = f.read_text()
        # an SVG's xmlns is a name, not a request
        urls = [u for u in re.findall(r"https?://[^\s\"')]+", text) if u != "http://www.w3.org/2000/svg"]
        assert not urls, (f.name, urls)


def test_unknown_files_are_problems(client):
    for path in ("/app/static/secret.py", "/app/vendor/three/../../package.json", "/app/vendor/three/x.js"):
        r = client.get(path)
        assert r.status_code == 404, path
        if r.headers["content-type"].startswith("application/problem+json"):
            assert r.json()["status"] == 404
